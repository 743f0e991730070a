"""Train a matching network (``ycnn`` or ``xcorr``) on pairs from ``rdt_jax.pairs``.

The numerical core is one jitted ``train_step(state, batch) -> (state, metrics)``:
sigmoid cross-entropy per map cell against the Gaussian target, Adam (SPEC.md: 1e-4,
batch 64), dropout keep 0.8. Around it, at the edges: a prefetch thread that makes the
batches (a pure function of ``(seed, step)``, so a resumed run is bit-identical to an
uninterrupted one), Orbax checkpoints (periodic, and on SIGINT/SIGTERM), a tqdm bar,
a JSONL metrics log, held-out pair validation (peak error), tracking AUC on the
validation sequences (``api.Tracker`` + ``evaluation.run_sequence`` + ``metrics``), a
curve PNG and the exported weight files (``weights.save``).

Run directory layout (``workdir``)::

    checkpoints/<step>/     Orbax checkpoints (latest few)
    metrics.jsonl           one JSON object per line: kind = train | val | track | info
    curve.png               loss, validation peak error and tracking AUC against steps
    <matcher>.npz           weights with the best validation tracking AUC (the last
                            weights when the run tracks no validation sequence)
    <matcher>_last.npz      weights at the end of the last run that finished
    state.json              best AUC so far, NCC baseline (once validation tracking ran)
    config.json             the run's settings; a resume with others is refused
"""
from __future__ import annotations

import collections
import dataclasses
import functools
import json
import math
import os
import queue
import signal
import sys
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training import train_state

from rdt_jax import datasets, matchers, pairs, parallel, runs, weights
from rdt_jax.errors import InputError, TrainingDiverged

Array = jax.Array


# --------------------------------------------------------------------------- setup

def make_matcher(cfg):
    """The matcher named by ``cfg.matcher`` with ``cfg.matcher_kwargs``."""
    kw = dict(cfg.get("matcher_kwargs", {}) or {})
    if "channels" in kw:
        kw["channels"] = tuple(kw["channels"])
    try:
        m = matchers.get(cfg.matcher, **kw)
    except TypeError as e:   # kwargs of another matcher, e.g. a preset's, after --config.matcher=
        if not kw:
            raise
        raise InputError(f"matcher {cfg.matcher!r} does not take matcher_kwargs {sorted(kw)} ({e}); "
                         f"choose the matcher with the config's argument instead "
                         f"(--config=CONFIG.py:{cfg.matcher})") from None
    if not m.learned:
        raise InputError(f"matcher {cfg.matcher!r} has no trainable weights: nothing to train")
    # the pairs (pairs.Geometry) rebuild the base class's crop windows and map cells; a
    # matcher with its own (nanotrack's) would train on another geometry than it tracks with
    own = [n for n in PAIR_GEOMETRY if m._overrides(matchers.Matcher, n)]
    if own:
        raise InputError(f"matcher {cfg.matcher!r} has its own {', '.join(own)}, which the training "
                         f"pairs do not model: it cannot be trained here")
    return m


# the Matcher methods whose geometry the training pairs reproduce
PAIR_GEOMETRY = ("template_window", "search_window", "peak_offset", "crop_template", "crop_search")


def matcher_kwargs(m) -> dict:
    """Constructor arguments of a matcher (JSON-able), stored in weight files."""
    out = {}
    for f in dataclasses.fields(m):
        if f.name in ("name", "learned"):
            continue
        v = getattr(m, f.name)
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


def pair_options(cfg, augment: bool = True) -> pairs.PairOptions:
    kw = {k: v for k, v in dict(cfg.pairs).items()
          if k in {f.name for f in dataclasses.fields(pairs.PairOptions)}}
    kw["augment"] = augment
    return pairs.PairOptions(**kw)


def sequence_paths(root, names: Sequence[str]) -> List[Path]:
    """``root / name`` for each name, in order; a ``DatasetError`` naming the first that is
    not a folder (``check_config`` refuses such a config before anything is written)."""
    root = Path(root)
    out = []
    for n in names:
        p = root / n
        if not p.is_dir():
            raise datasets.DatasetError(f"sequence {n!r} not found under {root}")
        out.append(p)
    return out


class TrainState(train_state.TrainState):
    """Flax ``TrainState`` (step, params, opt_state; ``tx`` static)."""


@functools.lru_cache(maxsize=None)
def _adam(learning_rate: float, trainable: Tuple[str, ...] = ()) -> optax.GradientTransformation:
    # one object per setting: ``tx`` is a static field of the state, so an equal object
    # lets a second run in the same process reuse the compiled step
    if not trainable:
        return optax.adam(learning_rate)

    def labels(params):
        return {k: jax.tree_util.tree_map(lambda _: "train" if k in trainable else "freeze", v)
                for k, v in params.items()}

    return optax.multi_transform({"train": optax.adam(learning_rate),
                                  "freeze": optax.set_to_zero()}, labels)


def trainable_keys(cfg) -> Tuple[str, ...]:
    """``cfg.trainable``: comma-separated top-level parameter groups to train (empty: all)."""
    return tuple(k.strip() for k in str(cfg.get("trainable", "") or "").split(",") if k.strip())


def init_from_file(params, path) -> dict:
    """``params`` with every group a weights file holds replaced by the file's (fine-tuning:
    ``cfg.init_from``); groups the file lacks keep their fresh initialisation."""
    meta, loaded, _ = weights.load(path)
    if not loaded:
        raise ValueError(f"{path} holds no matcher parameters")
    out = dict(params)
    for k, v in loaded.items():
        if k not in params:
            raise ValueError(f"{path}: parameter group {k!r} is not in this matcher")
        want = jax.tree_util.tree_map(np.shape, params[k])
        got = jax.tree_util.tree_map(np.shape, v)
        if want != got:
            raise ValueError(f"{path}: parameter group {k!r} has other shapes than this matcher's")
        out[k] = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), v)
    return out


def create_state(matcher, cfg, rng: Array) -> TrainState:
    params = matcher.init_params(rng)
    keys = trainable_keys(cfg)
    unknown = sorted(set(keys) - set(params))
    if unknown:
        raise ValueError(f"trainable groups {unknown} not in {sorted(params)}")
    return TrainState.create(apply_fn=None, params=params,
                             tx=_adam(float(cfg.learning_rate), keys))


def _ckpt_tree(state: TrainState) -> dict:
    return {"step": state.step, "params": state.params, "opt_state": state.opt_state}


# --------------------------------------------------------------------------- core

def pair_logits(matcher, params, template: Array, search: Array, rng: Optional[Array],
                train: bool, ref: Optional[Array] = None) -> Array:
    """``(T, T, 3)``, ``(S, S, 3)`` -> ``(m, m)`` logits for one pair; ``ref``: the
    reference template (the pool's initial one) the template joins a pool beside."""
    k1 = k2 = k3 = None
    if rng is not None:
        k1, k2, k3 = jax.random.split(rng, 3)
    if ref is None:
        te = matcher.embed_template(params, template, train=train, rng=k1)
    else:   # the reference's pool entry, as the tracker's slot 0
        te = matcher.pool_embed(params, template, matcher.pool_embed(params, ref),
                                train=train, rng=k1)
    se = matcher.embed_search(params, search, train=train, rng=k2)
    return matcher.logits(params, te, se, train=train, rng=k3)


def pair_loss(logits: Array, target: Array) -> Array:
    """Mean sigmoid cross-entropy over the ``(m, m)`` cells of one pair."""
    return optax.sigmoid_binary_cross_entropy(logits, target).mean()


@functools.lru_cache(maxsize=None)
def make_train_step(matcher, seed: int = 0) -> Callable:
    """``train_step(state, batch) -> (state, metrics)``, jitted.

    ``batch``: dict of ``templates (B, T, T, 3)``, ``searches (B, S, S, 3)``, ``targets
    (B, m, m)`` and optionally ``refs (B, T, T, 3)``. Dropout keys derive from ``(seed,
    state.step)`` so resuming is exact.
    """
    base = jax.random.PRNGKey(seed)

    def loss_fn(params, batch, rng):
        keys = jax.random.split(rng, batch["targets"].shape[0])
        # refs None: vmap maps no leaves and pair_logits sees None
        logits = jax.vmap(lambda t, s, k, r: pair_logits(matcher, params, t, s, k, True, r))(
            batch["templates"], batch["searches"], keys, batch.get("refs"))
        losses = jax.vmap(pair_loss)(logits, batch["targets"])
        return losses.mean(), logits

    @jax.jit
    def train_step(state: TrainState, batch: Dict[str, Array]):
        rng = jax.random.fold_in(base, state.step)
        (loss, logits), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            state.params, batch, rng)
        state = state.apply_gradients(grads=grads)
        gnorm = optax.tree.norm(grads)
        return state, {"loss": loss, "grad_norm": gnorm}

    return train_step


@functools.lru_cache(maxsize=None)
def make_predict(matcher) -> Callable:
    """``predict(params, templates, searches, refs=None) -> (B, m, m)`` maps in [0, 1],
    jitted (``refs``: reference templates, as ``pair_logits``)."""

    @jax.jit
    def predict(params, templates, searches, refs=None):
        z = jax.vmap(lambda t, s, r: pair_logits(matcher, params, t, s, None, False, r))(
            templates, searches, refs)
        return jax.nn.sigmoid(z)

    return predict


def peak_errors(maps: np.ndarray, batch: pairs.Batch) -> Dict[str, float]:
    """Peak-position errors of ``(B, m, m)`` maps on positive pairs.

    Returns mean / median error in frame pixels, mean error in target sizes
    (``/ sqrt(w h)``) and the fraction of pairs within 0.25 target size.
    """
    m = maps.shape[-1]
    idx = maps.reshape(len(maps), -1).argmax(-1)
    peak = np.stack([idx % m, idx // m], -1).astype(np.float64)
    ok = np.all(np.isfinite(batch.cells), -1)
    d = (peak - batch.cells) * batch.cell_px
    err = np.sqrt((d ** 2).sum(-1))[ok]
    rel = err / np.sqrt(batch.box_wh[ok].prod(-1))
    return {"err_px": float(err.mean()), "err_px_median": float(np.median(err)),
            "err_box": float(rel.mean()), "within_quarter": float((rel < 0.25).mean())}


def peak_ranking(maps: np.ndarray, heights: np.ndarray, margin: float = 0.2) -> Dict[str, float]:
    """Does a map's peak rank templates by their quality? Over every two pairs whose
    target heights (template IoU) differ by more than ``margin``, the fraction where the
    better template also gives the higher peak (0.5: peaks say nothing; ``ml`` picks by
    peak), and the Pearson correlation of peak and height."""
    pk = maps.reshape(len(maps), -1).max(-1).astype(np.float64)
    h = np.asarray(heights, np.float64)
    dh = h[:, None] - h[None, :]
    sel = dh > margin
    agree = float((pk[:, None] > pk[None, :])[sel].mean()) if sel.any() else float("nan")
    corr = float(np.corrcoef(pk, h)[0, 1]) if pk.std() > 0 and h.std() > 0 else float("nan")
    return {"rank_agreement": agree, "corr": corr, "pairs": int(sel.sum())}


# --------------------------------------------------------------------------- tracking

class _Head:
    """The first ``n`` frames of a sequence (same interface)."""

    def __init__(self, seq, n: int):
        self._s = seq
        n = min(n, len(seq)) if n else len(seq)
        self.name, self.gt, self.valid = seq.name, seq.gt[:n], seq.valid[:n]
        self._n = n

    def frame(self, i):
        return self._s.frame(i)

    def __len__(self):
        return self._n


def track_auc(matcher, params, seqs, overrides: Optional[dict] = None,
              variant: str = "ml") -> Dict[str, Any]:
    """One-pass tracking AUC over ``seqs`` with ``api.Tracker`` (``variant``, ``overrides``
    of ``TrackerConfig``). Returns ``{"auc", "precision20", "fps", "sequences": {...}}``."""
    from rdt_jax import evaluation, metrics, tracker
    from rdt_jax.api import Tracker
    p = None
    if params is not None:
        p = tracker.Params(jax.tree_util.tree_map(jnp.asarray, params), None)
    trk = Tracker(matcher=matcher, variant=variant, params=p, **(overrides or {}))
    results, scores = [], []
    for s in seqs:
        r = evaluation.run_sequence(trk, s, init_box=evaluation.first_valid_box(s))
        results.append(r)
        scores.append(metrics.evaluate_sequence(r.boxes, s.gt[: len(r.boxes)],
                                                s.valid[: len(r.boxes)], name=s.name))
    agg = metrics.aggregate(scores)       # each sequence weighs the same
    t = np.concatenate([r.times[1:] for r in results] + [np.zeros(0)])   # compile excluded
    return {"auc": float(agg["auc"]), "precision20": float(agg["precision20"]),
            "fps": float(t.size / t.sum()) if t.size and t.sum() > 0 else float("nan"),
            "sequences": {r.name: round(float(sc.auc), 4) for r, sc in zip(results, scores)}}


# --------------------------------------------------------------------------- host side

class Prefetcher:
    """Makes batches ``start .. stop-1`` in ``threads`` worker threads, ``depth`` ahead,
    and hands them out in step order. ``wait`` accumulates seconds spent blocked in ``get``."""

    def __init__(self, sampler: pairs.PairSampler, batch_size: int, start: int, stop: int,
                 threads: int = 1, depth: int = 4):
        self._q: "queue.Queue" = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self.wait = 0.0
        self._pool = ThreadPoolExecutor(max(1, threads))

        def run():
            pending = collections.deque()
            step = start
            try:
                while not self._stop.is_set() and (step < stop or pending):
                    while step < stop and len(pending) < max(1, threads) + 1:
                        pending.append((step, self._pool.submit(sampler.batch, step, batch_size)))
                        step += 1
                    s, fut = pending.popleft()
                    item = (s, fut.result())
                    while not self._stop.is_set():
                        try:
                            self._q.put(item, timeout=0.1)
                            break
                        except queue.Full:
                            continue
            except BaseException as e:  # surface worker errors in the consumer
                self._q.put(("error", e))

        self._thread = threading.Thread(target=run, daemon=True, name="pair-prefetch")
        self._thread.start()

    def get(self):
        t0 = time.perf_counter()
        item = self._q.get()
        self.wait += time.perf_counter() - t0
        if item[0] == "error":
            raise item[1]
        return item

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5)
        self._pool.shutdown(wait=False, cancel_futures=True)


class _Log:
    def __init__(self, path: Path):
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)

    def truncate(self, step: int) -> None:
        """Drop the records of steps after ``step`` (``runs.truncate_log``)."""
        runs.truncate_log(self.path, step, "step")

    def write(self, **rec):
        with open(self.path, "a") as f:
            f.write(json.dumps(rec) + "\n")

    def read(self) -> List[dict]:
        if not self.path.is_file():
            return []
        out = []
        for ln in self.path.read_text().splitlines():
            try:
                out.append(json.loads(ln))
            except json.JSONDecodeError:
                pass
        return out


def plot_curves(log_path: Path, out: Path) -> Optional[Path]:
    """Loss, validation peak error and tracking AUC against steps -> PNG."""
    recs = _Log(log_path).read()
    if not recs:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    tr = [r for r in recs if r.get("kind") == "train"]
    va = [r for r in recs if r.get("kind") == "val"]
    tk = [r for r in recs if r.get("kind") == "track"]
    fig, ax = plt.subplots(1, 3, figsize=(14, 3.8))
    if tr:
        ax[0].plot([r["step"] for r in tr], [r["loss"] for r in tr], lw=0.8)
    ax[0].set(title="training loss (sigmoid CE)", xlabel="step", yscale="log")
    for key, lab in (("val_err_box", "val pairs"), ("train_err_box", "train pairs")):
        pts = [(r["step"], r[key]) for r in va if key in r]
        if pts:
            ax[1].plot(*zip(*pts), marker=".", label=lab)
    ax[1].set(title="peak error (target sizes)", xlabel="step")
    if ax[1].lines:
        ax[1].legend(fontsize=8)
    else:
        ax[1].text(0.5, 0.5, "no held-out pairs\n(val_batches=0)", ha="center", va="center",
                   transform=ax[1].transAxes, color="gray")
        ax[1].set(xticks=[], yticks=[])
    names = sorted({r["setting"] for r in tk})
    for n in names:
        pts = [(r["step"], r["auc"]) for r in tk if r["setting"] == n]
        ax[2].plot(*zip(*pts), marker="o", label=n)
    base = [r for r in recs if r.get("kind") == "baseline"]
    for r in base:
        ax[2].axhline(r["auc"], ls="--", lw=0.8, color="gray")
        ax[2].text(0.01, r["auc"], f"ncc {r['setting']}", fontsize=7, va="bottom",
                   transform=ax[2].get_yaxis_transform())
    ax[2].set(title="validation tracking AUC (ml)", xlabel="step")
    if names:
        ax[2].legend(fontsize=7)
    elif not base:
        ax[2].text(0.5, 0.5, "no tracking checks\n(track_every=0, or no val_sequences)", ha="center",
                   va="center", transform=ax[2].transAxes, color="gray")
        ax[2].set(xticks=[], yticks=[])
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def _settings_names(cfg) -> List[str]:
    return [n.strip() for n in str(cfg.track_use).split(",") if n.strip()]


def _settings(cfg) -> Dict[str, dict]:
    """Tracker settings for validation tracking, ``{name: TrackerConfig overrides}``."""
    return {n: dict(cfg.track_settings[n]) for n in _settings_names(cfg)}


def _load_val_sequences(cfg) -> list:
    seqs = []
    for p in sequence_paths(cfg.data_root, cfg.val_sequences):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", datasets.DatasetWarning)
            seqs.append(_Head(datasets.load_sequence(p), cfg.track_max_frames))
    return seqs


def build_samplers(cfg, matcher, log=print):
    """Training and validation pair samplers (the split is ``cfg.train_sequences`` /
    ``cfg.val_sequences``; never a frame of a validation sequence in training)."""
    overlap = set(cfg.train_sequences) & set(cfg.val_sequences)
    if overlap:
        raise ValueError(f"sequences in both train and val: {sorted(overlap)}")
    geo = pairs.Geometry.from_matcher(matcher)
    opts = pair_options(cfg)
    t0 = time.perf_counter()
    train_paths = sequence_paths(cfg.data_root, cfg.train_sequences) if cfg.train_sequences else []
    cache, stills = pairs.load_sources(
        train_paths, geo, opts, max_region=cfg.max_region, still_every=cfg.still_every,
        synthetic=cfg.synthetic_sequences, synthetic_frames=cfg.synthetic_frames,
        max_frames=cfg.max_frames_per_sequence, extra_stills=cfg.extra_stills,
        threads=cfg.data_threads, seed=cfg.seed, cache_dir=cfg.get("cache_dir") or None)
    train = pairs.PairSampler(geo, opts, cache, stills, seed=cfg.seed)
    val = None
    val_paths = sequence_paths(cfg.data_root, cfg.val_sequences) if cfg.val_sequences else []
    vopts = pair_options(cfg, augment=False)
    vopts = dataclasses.replace(vopts, p_still=0.0, p_sequence=1.0)
    if val_paths or cfg.val_synthetic_sequences:
        vcache, _ = pairs.load_sources(
            val_paths, geo, vopts, max_region=cfg.max_region, synthetic=cfg.val_synthetic_sequences,
            synthetic_frames=cfg.synthetic_frames, max_frames=cfg.max_frames_per_sequence,
            extra_stills=False, threads=cfg.data_threads, seed=cfg.seed + 1000,
            cache_dir=cfg.get("cache_dir") or None)
        val = pairs.PairSampler(geo, vopts, vcache, None, seed=cfg.seed + 1)
    # clean pairs from the training data too, to see memorisation
    tclean = pairs.PairSampler(geo, dataclasses.replace(vopts), cache, None, seed=cfg.seed + 2) \
        if cache is not None else None
    info = {"cache_frames": len(cache) if cache is not None else 0,
            "cache_region_px": cache.size if cache is not None else 0,
            "stills": len(stills) if stills is not None else 0,
            "val_frames": len(val.cache) if val is not None and val.cache is not None else 0,
            "load_s": round(time.perf_counter() - t0, 1)}
    return train, val, tclean, info


# --------------------------------------------------------------------------- main loop

class _Stop:
    """SIGINT/SIGTERM -> a flag the loop checks after each step (then it checkpoints); a
    second signal before that raises ``KeyboardInterrupt`` at once."""

    def __init__(self):
        self.flag = False
        self.signum = None
        self._old = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.flag:
            raise KeyboardInterrupt
        self.flag = True
        self.signum = signum

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)


def _write_state(path: Path, st: dict):
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(st, indent=1))
    tmp.replace(path)


STORAGE_DTYPE = "float16"      # of the exported weights files


def as_stored(matcher, params, dtype: str = STORAGE_DTYPE):
    """``params`` as a weights file of ``dtype`` gives them back: the part it stores
    (``matcher.export_params``) rounded to ``dtype`` and read as float32, the rest (such
    as a frozen backbone read from elsewhere) as it is. The validation tracking checks
    track with these, so the step they pick is the best of the files they export."""
    def rounded(v):
        v = np.asarray(v)
        return v.astype(dtype).astype(np.float32) if v.dtype.kind == "f" else v
    return {**params, **jax.tree_util.tree_map(rounded, matcher.export_params(params))}


def export(cfg, workdir, matcher, params, path: Path, **meta) -> Path:
    """Weights file (float16) with the matcher's constructor arguments and provenance."""
    return weights.save(path, matcher.name, matcher_kwargs(matcher),
                        jax.tree_util.tree_map(np.asarray, matcher.export_params(params)),
                        dtype=STORAGE_DTYPE,
                        train_sequences=list(cfg.train_sequences),
                        val_sequences=list(cfg.val_sequences), **meta)


# keys a resumed run may change: how long it goes on, what it logs and checks, where it runs
RESUMABLE_KEYS = ("num_steps", "max_minutes", "log_every", "ckpt_every", "keep_checkpoints",
                  "val_every", "val_batches", "track_every", "track_at_end", "track_max_frames",
                  "track_baseline", "track_settings", "track_use", "data_threads", "prefetch",
                  "devices", "workdir", "cache_dir", "data_root",
                  "init_from")          # unread on a resume


def check_config(cfg) -> None:
    """An ``InputError`` naming the first setting of a matching config that no run can
    use; nothing is loaded or written before this check."""
    def need(ok, msg):
        if not ok:
            raise InputError(msg)

    runs.check_finite_settings(cfg)          # learning_rate=inf, pairs.sigma=nan

    def count(k, lo):
        v = cfg.get(k, lo)
        need(isinstance(v, int) and not isinstance(v, bool) and v >= lo,
             f"{k} must be an integer >= {lo}, got {v!r}")

    for k in ("batch_size", "log_every", "ckpt_every", "keep_checkpoints", "data_threads", "prefetch"):
        count(k, 1)
    for k in ("num_steps", "val_every", "val_batches", "track_every", "track_max_frames", "devices"):
        count(k, 0)
    need(float(cfg.learning_rate) > 0, f"learning_rate must be positive, got {cfg.learning_rate}")
    need(float(cfg.max_minutes) >= 0, f"max_minutes must be >= 0, got {cfg.max_minutes}")
    need(0 <= int(cfg.seed) < 2 ** 32, f"seed must be in [0, 2**32), got {cfg.seed}")
    opts = dict(cfg.get("pairs") or {})
    sources = ("p_sequence", "p_still")          # source weights (normalised); the rest: probabilities
    for k in sorted(k for k in opts if k.startswith("p_")):
        v, weight = opts[k], k in sources
        number = isinstance(v, (int, float)) and not isinstance(v, bool)
        need(number and (v >= 0 if weight else 0 <= v <= 1),
             f"pairs.{k} must be {'a weight >= 0' if weight else 'a probability in [0, 1]'}, got {v!r}")
    if all(k in opts for k in sources):
        need(sum(opts[k] for k in sources) > 0, "pairs.p_sequence + pairs.p_still must be > 0")
    num = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
    if "sigma" in opts:
        need(num(opts["sigma"]) and opts["sigma"] > 0, f"pairs.sigma must be > 0, got {opts['sigma']!r}")
    for k in ("max_gap", "misalign_gap"):
        if k in opts:
            need(isinstance(opts[k], int) and not isinstance(opts[k], bool) and opts[k] >= 0,
                 f"pairs.{k} must be an integer >= 0 (frames), got {opts[k]!r}")
    for k in ("shift_jitter", "misalign_shift"):
        if k in opts:
            need(num(opts[k]) and opts[k] >= 0, f"pairs.{k} must be >= 0, got {opts[k]!r}")
    count("synthetic_sequences", 0)
    seqs = bool(cfg.train_sequences) or cfg.get("synthetic_sequences", 0) > 0
    need(seqs or cfg.get("extra_stills", False),
         "no training data: give train_sequences, synthetic_sequences >= 1 or extra_stills=True")
    unknown = [n for n in _settings_names(cfg) if n not in cfg.track_settings]
    need(not unknown, f"track_use names {', '.join(unknown)}, not in track_settings "
         f"({', '.join(cfg.track_settings.keys())})")
    need(Path(cfg.data_root).is_dir() or not (cfg.train_sequences or cfg.val_sequences),
         f"data_root {cfg.data_root} is not a folder")
    for kind, names in (("training", cfg.train_sequences), ("validation", cfg.val_sequences)):
        missing = [n for n in names if not (Path(cfg.data_root) / n).is_dir()]
        need(not missing, f"{kind} sequences not found in {cfg.data_root}: {', '.join(missing)}")


# keys newer than some runs, with the value such a run was made with
ADDED_KEYS = {"pairs.scale_power": 0.0}


def check_resume(workdir: Path, cfg, resumable=RESUMABLE_KEYS) -> None:
    """``runs.check_resume`` for a matching run (checkpoints in ``workdir/checkpoints``)."""
    runs.check_resume(workdir, cfg, resumable, "checkpoints", ADDED_KEYS)


def _final_done(workdir: Path, name: str, step: int) -> bool:
    """The weights of the end of a run at ``step`` were exported (``<name>_last.npz``)."""
    try:
        return weights.load(workdir / f"{name}_last.npz")[0].get("step") == step
    except (InputError, OSError, ValueError):
        return False


def train(cfg, workdir, hooks: Sequence[Callable[[int, Any], None]] = (),
          max_steps: Optional[int] = None, progress: Optional[bool] = None) -> dict:
    """Train (or resume) in ``workdir`` until ``cfg.num_steps``.

    Args:
      cfg: an ``experiments/configs/matching.py`` ConfigDict.
      workdir: run directory (created); the latest checkpoint there is resumed.
      hooks: ``hook(step, state)`` called after each step (tests use it to send signals).
      max_steps: stop after this many steps of this invocation (checkpointing first).
      progress: show the tqdm bar (default: when stderr is a terminal).

    Returns:
      dict with ``step``, ``params`` (host numpy tree), ``stopped`` (signal name or None),
      ``best_auc`` and ``data_wait_frac`` (None before a step ran).

    A bad setting (``check_config``), a workdir holding a run of other settings
    (``check_resume``) or a checkpoint that does not fit is an ``InputError`` before
    anything is written. SIGINT/SIGTERM are caught from the data loading to the exports: the
    first stops at the next step (or after the evaluation in progress), a second at once;
    a rerun of a run stopped after its last step does the final evaluation and exports.
    One during the setup before that (the network's first compilation, a checkpoint's
    restore) is acted on at the first step.
    """
    with _Stop() as stopper:
        return _train(cfg, workdir, hooks, max_steps, progress, stopper)


def _train(cfg, workdir, hooks, max_steps, progress, stopper) -> dict:
    """``train`` under ``stopper`` (entered before the setup)."""
    import orbax.checkpoint as ocp

    check_config(cfg)
    # devices > 1 (0: all): each batch of pairs split over them, the state on every one
    mesh = parallel.mesh(int(cfg.get("devices", 1)))
    parallel.check_divisible(int(cfg.batch_size), mesh, "batch_size")
    workdir = Path(workdir).absolute()
    if workdir.exists() and not workdir.is_dir():
        raise InputError(f"workdir {workdir} is a file")
    check_resume(workdir, cfg)
    matcher = make_matcher(cfg)             # a matcher that cannot train: before anything is written
    fresh = not workdir.exists()            # a data error before the first step removes it again
    workdir.mkdir(parents=True, exist_ok=True)
    log = _Log(workdir / "metrics.jsonl")
    state_path = workdir / "state.json"
    saved = json.loads(state_path.read_text()) if state_path.is_file() else {}
    rng = jax.random.PRNGKey(cfg.seed)
    state = create_state(matcher, cfg, rng)
    mngr = ocp.CheckpointManager(
        workdir / "checkpoints",
        options=ocp.CheckpointManagerOptions(max_to_keep=cfg.keep_checkpoints, create=True))
    start = 0
    try:
        restored, latest = runs.restore_latest(mngr, ocp.args.StandardRestore(_ckpt_tree(state)),
                                               "network")
    except InputError:
        mngr.close()
        raise
    if restored is not None:
        state = state.replace(step=restored["step"], params=restored["params"],
                              opt_state=restored["opt_state"])
        start = int(restored["step"])
        log.truncate(start)
        print(f"resumed from step {start} ({workdir / 'checkpoints'})", file=sys.stderr)
    elif cfg.get("init_from"):
        state = state.replace(params=init_from_file(state.params, cfg.init_from))
    (workdir / "config.json").write_text(cfg.to_json(indent=2))
    state = parallel.replicate(state, mesh)
    log.write(kind="info", step=start, time=time.time(),
              event="resume" if start else "start", matcher=matcher.name,
              n_params=int(sum(x.size for x in jax.tree_util.tree_leaves(state.params))))

    end = int(cfg.num_steps)
    if max_steps is not None:
        end = min(end, start + int(max_steps))
    result = {"step": start, "stopped": None, "best_auc": saved.get("best_auc"),
              "data_wait_frac": None}
    if start >= end and (start != end or _final_done(workdir, matcher.name, start)):
        result["params"] = jax.tree_util.tree_map(np.asarray, state.params)
        mngr.close()
        return result
    try:
        return _train_loop(cfg, workdir, matcher, mesh, state, mngr, log, saved, state_path,
                           start, end, result, stopper, hooks, max_steps, progress, fresh)
    except KeyboardInterrupt:      # a second signal, outside the steps
        mngr.wait_until_finished()
        step = mngr.latest_step() or start
        mngr.close()
        log.write(kind="info", step=step, time=time.time(), event="stop",
                  reason=signal.Signals(stopper.signum or signal.SIGINT).name)
        result.update(step=step, stopped=signal.Signals(stopper.signum or signal.SIGINT).name,
                      params=None)
        return result


def _train_loop(cfg, workdir, matcher, mesh, state, mngr, log, saved, state_path, start, end,
                result, stopper, hooks, max_steps, progress, fresh=False):
    """``train`` from the data loading on, under ``stopper``. ``fresh``: the run folder is
    this call's, and a failure to load the data (before any step) removes it again."""
    import orbax.checkpoint as ocp
    from tqdm import tqdm
    try:
        train_s, val_s, tclean_s, info = build_samplers(cfg, matcher)
        val_batches = [val_s.batch(i, cfg.batch_size) for i in range(cfg.val_batches)] \
            if val_s is not None else []
        tr_batches = [tclean_s.batch(i, cfg.batch_size) for i in range(cfg.val_batches)] \
            if tclean_s is not None and cfg.val_batches else []
        track_seqs = _load_val_sequences(cfg) if cfg.track_every and cfg.val_sequences else []
    except Exception:            # not a Ctrl-C: the outer handler still logs to the folder
        if fresh and start == 0:
            import shutil
            mngr.close()
            shutil.rmtree(workdir, ignore_errors=True)
        raise
    log.write(kind="info", step=start, time=time.time(), event="data", **info)
    settings = _settings(cfg)

    step_fn = make_train_step(matcher, cfg.seed)
    predict = make_predict(matcher)
    pf = Prefetcher(train_s, cfg.batch_size, start, end, threads=cfg.data_threads,
                    depth=cfg.prefetch)
    show = progress if progress is not None else os.isatty(2)
    bar = tqdm(total=end, initial=start, desc=f"train {matcher.name}", unit="step",
               disable=not show, dynamic_ncols=True, smoothing=0.05)
    t_start = time.time()
    wait0, t_loop0, loss_acc, n_acc = 0.0, time.perf_counter(), 0.0, 0
    wait_total, loop_total = 0.0, 0.0
    best = saved.get("best_auc")

    def evaluate(step, final=False):
        nonlocal best
        host = jax.tree_util.tree_map(np.asarray, state.params)
        rec = {"kind": "val", "step": step, "time": time.time()}
        for key, batches in (("val", val_batches), ("train", tr_batches)):
            if not batches:
                continue
            errs = [peak_errors(np.asarray(
                predict(state.params, b.templates, b.searches, b.refs)), b) for b in batches]
            for k in errs[0]:
                rec[f"{key}_{k}"] = float(np.mean([e[k] for e in errs]))
        if any(k.startswith(("val_", "train_")) for k in rec):   # none with val_batches=0
            log.write(**rec)
        parts = []
        if "val_err_px" in rec:
            parts.append(f"val peak error {rec['val_err_px']:.1f} px ({rec['val_err_box']:.3f} box)")
        if "train_err_box" in rec:
            parts.append(f"train pairs {rec['train_err_box']:.3f} box")
        if parts:
            bar.write(f"step {step}: " + ", ".join(parts))
        do_track = track_seqs and (final or (cfg.track_every and step % cfg.track_every == 0))
        if do_track:
            if "ncc" not in saved and cfg.track_baseline:
                saved["ncc"] = {}
                for name, ov in settings.items():
                    r = track_auc("ncc", None, track_seqs, ov)
                    saved["ncc"][name] = r
                    log.write(kind="baseline", step=step, time=time.time(), matcher="ncc",
                              setting=name, **r)
                    bar.write(f"ncc baseline [{name}]: AUC {r['auc']:.3f}")
                _write_state(state_path, saved)
            stored = as_stored(matcher, host)      # the exported file's weights
            for name, ov in settings.items():
                r = track_auc(matcher, stored, track_seqs, ov)
                log.write(kind="track", step=step, time=time.time(), setting=name, **r)
                bar.write(f"step {step} [{name}]: tracking AUC {r['auc']:.3f} "
                          f"({r['fps']:.0f} fps)")
                if best is None or r["auc"] > best:
                    best = r["auc"]
                    saved.update(best_auc=best, best_step=step, best_setting=name,
                                 best_setting_overrides=ov)
                    export(cfg, workdir, matcher, host, workdir / f"{matcher.name}.npz",
                           step=step, val_auc=best, val_setting=name, tracker_overrides=ov,
                           ncc_val_auc={k: v["auc"] for k, v in saved.get("ncc", {}).items()})
                    _write_state(state_path, saved)
        plot_curves(log.path, workdir / "curve.png")

    step = start

    def diverged():          # read at the step it stops at
        return TrainingDiverged(
            f"the loss or weights are not finite at step {step} (learning_rate="
            f"{cfg.learning_rate:g}: too large?); stopped without saving it: "
            f"{runs.kept(mngr.latest_step(), 'step')}")
    try:
        try:
            while step < end:
                _, batch = pf.get()
                state, m = step_fn(state, parallel.shard(batch.arrays(), mesh))
                step += 1
                loss = float(m["loss"])       # one transfer from the device per step
                if not np.isfinite(loss):
                    raise diverged()
                loss_acc += loss
                n_acc += 1
                bar.update(1)
                for h in hooks:
                    h(step, state)
                if step % cfg.log_every == 0 or step == end:
                    now = time.perf_counter()
                    dt = now - t_loop0
                    wfrac = (pf.wait - wait0) / dt if dt > 0 else float("nan")
                    wait_total += pf.wait - wait0
                    loop_total += dt
                    log.write(kind="train", step=step, time=time.time(), loss=loss_acc / n_acc,
                              grad_norm=float(m["grad_norm"]), steps_per_s=n_acc / dt,
                              data_wait_frac=wfrac)
                    bar.set_postfix(loss=f"{loss_acc / n_acc:.4f}", wait=f"{wfrac:.0%}")
                    loss_acc, n_acc, wait0, t_loop0 = 0.0, 0, pf.wait, now
                timed_out = cfg.max_minutes and (time.time() - t_start) > 60 * cfg.max_minutes
                flag = stopper.flag           # one reading: a step that stops is saved
                saving = step % cfg.ckpt_every == 0 or flag or timed_out or step == end
                if saving and not runs.all_finite(state.params):
                    raise diverged()
                if saving:
                    mngr.save(step, args=ocp.args.StandardSave(_ckpt_tree(state)), force=True)
                if flag or timed_out:
                    result["stopped"] = (signal.Signals(stopper.signum).name
                                         if flag else "time limit")
                    break
                if cfg.val_every and step % cfg.val_every == 0 and step != end:
                    t_eval = time.perf_counter()
                    evaluate(step)
                    t_loop0 += time.perf_counter() - t_eval   # evaluation is not step time
        except KeyboardInterrupt:        # a second signal: checkpoint the last step now
            step = int(np.asarray(jax.device_get(state.step)).reshape(-1)[0])
            if step not in mngr.all_steps() and runs.all_finite(state.params):
                mngr.save(step, args=ocp.args.StandardSave(_ckpt_tree(state)), force=True)
            result["stopped"] = signal.Signals(stopper.signum or signal.SIGINT).name
    finally:
        pf.close()
        bar.close()
        mngr.wait_until_finished()
    finished = result["stopped"] == "time limit" or (result["stopped"] is None and step == end)
    if finished:
        if step >= int(cfg.num_steps) or max_steps is None:
            evaluate(step, final=cfg.track_at_end)
        host = jax.tree_util.tree_map(np.asarray, state.params)
        export(cfg, workdir, matcher, host, workdir / f"{matcher.name}_last.npz", step=step)
        if not (workdir / f"{matcher.name}.npz").is_file():
            export(cfg, workdir, matcher, host, workdir / f"{matcher.name}.npz", step=step)
    mngr.close()
    log.write(kind="info", step=step, time=time.time(), event="stop",
              reason=result["stopped"] or "done",
              data_wait_frac=wait_total / loop_total if loop_total else None)
    result.update(step=step, params=jax.tree_util.tree_map(np.asarray, state.params),
                  best_auc=best, data_wait_frac=wait_total / loop_total if loop_total else None)
    return result


def export_latest(cfg, workdir, out: Optional[Path] = None) -> Path:
    """Write the latest checkpoint's weights to ``out`` (default ``<matcher>_last.npz``)."""
    import orbax.checkpoint as ocp
    workdir = Path(workdir).absolute()
    matcher = make_matcher(cfg)
    if not runs.has_checkpoint(workdir / "checkpoints"):     # before the manager makes the folder
        raise InputError(f"no checkpoint in {workdir / 'checkpoints'}")
    state = create_state(matcher, cfg, jax.random.PRNGKey(cfg.seed))
    mngr = ocp.CheckpointManager(workdir / "checkpoints")
    try:
        restored, _ = runs.restore_latest(mngr, ocp.args.StandardRestore(_ckpt_tree(state)),
                                          "network (pass the run's own --config.trainable and matcher options)")
    finally:
        mngr.close()
    out = Path(out) if out else workdir / f"{matcher.name}_last.npz"
    if out.is_dir() or str(out).endswith(("/", "\\")):
        raise InputError(f"--export_to {out} is a folder; give a file name (.npz)")
    if out.parent.exists() and not out.parent.is_dir():
        raise InputError(f"--export_to {out}: {out.parent} is a file, not a folder")
    return export(cfg, workdir, matcher, restored["params"], out, step=int(restored["step"]))
