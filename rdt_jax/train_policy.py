"""Policy training loop (Algorithm 2) around ``reinforce.rollout`` and ``reinforce.update``.

Host side only: episode sampling, frame loading, Orbax checkpoints (policy, optimiser,
replay memories, counters), SIGINT/SIGTERM handling, a tqdm bar and a JSONL log. A run
resumes from its latest checkpoint when started again with the same ``workdir``.

Training frames are letterboxed onto one fixed canvas (``canvas`` = (W, H), padding with
the frame's mean colour, the same colour the crops use outside the frame), so the jitted
rollout compiles once per padded episode length instead of once per sequence size.
"""
from __future__ import annotations

import json
import signal
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from rdt_jax import datasets, parallel, policy, reinforce, runs, tracker, weights
from rdt_jax.api import matcher_for   # the matcher as its weights file was trained
from rdt_jax.config import TrackerConfig
from rdt_jax.errors import InputError, TrainingDiverged


@dataclass
class Canvas:
    """A sequence letterboxed to the training canvas: ``frames`` ``(F, H, W, 3)`` uint8,
    ``gt`` ``(F, 4)`` float32 x, y, w, h on the canvas (NaN where invalid)."""

    name: str
    frames: np.ndarray
    gt: np.ndarray


def letterbox(seq, canvas=(480, 360), max_frames: Optional[int] = None) -> Canvas:
    W, H = canvas
    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    out = np.zeros((n, H, W, 3), np.uint8)
    f0 = seq.frame(0)
    s = min(W / f0.shape[1], H / f0.shape[0])
    nw, nh = max(1, int(round(f0.shape[1] * s))), max(1, int(round(f0.shape[0] * s)))
    ox, oy = (W - nw) // 2, (H - nh) // 2
    bad = []
    for i in range(n):
        try:
            f = seq.frame(i)
        except datasets.FrameError as e:
            bad.append((i, e))
            f = out[i - 1] if i else np.zeros_like(f0)
            out[i] = f
            continue
        out[i] = f.reshape(-1, 3).mean(0).astype(np.uint8)
        out[i, oy:oy + nh, ox:ox + nw] = cv2.resize(f, (nw, nh), interpolation=cv2.INTER_AREA)
    if bad:
        warnings.warn(f"{seq.name}: {len(bad)} frame{'s' if len(bad) > 1 else ''} could not be "
                      f"decoded (frame {bad[0][0] + 1}: {bad[0][1]}); each repeats the frame before it",
                      stacklevel=2)
    gt = np.asarray(seq.gt[:n], np.float64).copy()
    gt[:, :2] = gt[:, :2] * s + np.array([ox, oy])
    gt[:, 2:] *= s
    gt[~np.asarray(seq.valid[:n])] = np.nan
    return Canvas(seq.name, out, gt.astype(np.float32))


def bucket(n: int, sizes=(50, 100, 200, 300)) -> int:
    """Padded decision count: the smallest bucket >= n (fewer recompilations)."""
    for s in sizes:
        if n <= s:
            return s
    return int(np.ceil(n / 100) * 100)


def usable_frames(gt: np.ndarray) -> np.ndarray:
    """Indices of the frames whose ground truth is finite and larger than 1 px each way."""
    return np.where(np.all(np.isfinite(gt), 1) & (np.nan_to_num(gt[:, 2]) > 1)
                    & (np.nan_to_num(gt[:, 3]) > 1))[0]


def sample_batch(rs: np.random.RandomState, seqs: List[Canvas], batch: int, min_len: int,
                 max_len: int):
    """B episodes from one random sequence: starts on valid ground truth, lengths
    uniform in [min_len, max_len] (cut at the sequence's end)."""
    c = seqs[rs.randint(len(seqs))]
    F = len(c.frames)
    ok = usable_frames(c.gt)
    ok = ok[ok <= F - 2]                    # at least one decision inside the sequence
    if not len(ok):
        raise InputError(f"{c.name}: no frame with valid ground truth before its last frame")
    ok = ok[ok < F - min_len] if np.any(ok < F - min_len) else ok[:1]
    starts = rs.choice(ok, batch)
    lengths = np.minimum(rs.randint(min_len, max_len + 1, batch), F - starts)
    lengths = np.maximum(lengths, 2)
    return c, starts.astype(np.int32), lengths.astype(np.int32)


def template_starts(rs: np.random.RandomState, c: Canvas, starts: np.ndarray, stale: int) -> np.ndarray:
    """For each episode start, the frame its initial template is cut from: a frame with
    valid ground truth drawn uniformly from the ``stale`` frames before the start (the start
    itself when none is valid), so that the initial template is as stale as it is deep
    into a long sequence (``stale_initial``; the training episodes are 30-300 frames)."""
    ok = usable_frames(c.gt)
    out = np.empty_like(starts)
    for i, s in enumerate(starts):
        cand = ok[(ok <= s) & (ok >= s - stale)]
        out[i] = cand[rs.randint(len(cand))] if len(cand) else s
    return out.astype(np.int32)


def augment_canvas(rs: np.random.RandomState, c: Canvas, reverse_prob: float,
                   flip_prob: float) -> Canvas:
    """``c`` played backwards with probability ``reverse_prob`` and mirrored left-right
    with probability ``flip_prob`` (``reverse_prob`` / ``flip_prob``: more distinct
    episodes from the same training sequences; a reversed sequence starts from its last
    appearance). Frames stay where they are (numpy or device arrays); a box ``x, y, w, h``
    mirrors to ``W - x - w, y, w, h``."""
    rev, flip = rs.rand() < reverse_prob, rs.rand() < flip_prob
    if not (rev or flip):
        return c
    gt = np.array(c.gt[::-1] if rev else c.gt, np.float32)
    frames = c.frames[::-1 if rev else 1, :, ::-1 if flip else 1]     # one copy of the frames
    if flip:
        gt[:, 0] = frames.shape[2] - gt[:, 0] - gt[:, 2]
    tag = "~" + "r" * rev + "f" * flip
    return Canvas(c.name + tag, frames, gt)


def drift_frames(rs: np.random.RandomState, frames: np.ndarray, lo: int, hi: int,
                 strength: float, knot: int = 40) -> np.ndarray:
    """A copy of ``frames`` whose appearance drifts over frames [lo, hi)
    (``appearance_drift``, an illumination and camera change): a whole-frame colour
    transform whose parameters change linearly between random knots every ``knot``
    frames: per-channel gain in [1 - s, 1 + s], offset in [-40 s, 40 s], a mix towards
    grey up to s, and a Gaussian blur up to 3 s px. The initial template goes stale as
    the episode goes on, while a template cut later sees the scene as it now looks.
    ``strength`` s = 0 returns ``frames`` unchanged."""
    if strength <= 0:
        return frames
    s = float(strength)
    out = np.array(frames, copy=True)
    lo, hi = max(0, int(lo)), min(len(out), int(hi))
    n_k = (hi - lo) // knot + 2
    gain = rs.uniform(1 - s, 1 + s, (n_k, 3)).astype(np.float32)
    off = rs.uniform(-40 * s, 40 * s, (n_k, 3)).astype(np.float32)
    grey = rs.uniform(0, s, n_k).astype(np.float32)
    blur = rs.uniform(0, 3 * s, n_k)
    for t in range(lo, hi):
        u = (t - lo) / knot
        k, a = int(u), u - int(u)

        def lerp(v):
            return (1 - a) * v[k] + a * v[k + 1]
        p = out[t].astype(np.float32)
        q = (1 - lerp(grey)) * p + lerp(grey) * p.mean(2, keepdims=True)
        q = q * lerp(gain) + lerp(off)
        sig = float(lerp(blur))
        if sig > 0.3:
            q = cv2.GaussianBlur(q, (0, 0), sig)
        out[t] = np.clip(q, 0, 255).astype(np.uint8)
    return out


def rotate_frames(rs: np.random.RandomState, frames: np.ndarray, gt: np.ndarray, strength: float,
                  knot: int = 40, lo: int = 0, hi: Optional[int] = None) -> np.ndarray:
    """A copy of ``frames`` (``(F, H, W, 3)``), each of frames [lo, hi) (default: all)
    rotated about the centre of its ground-truth box (``gt`` ``(F, 4)`` x, y, w, h) by an
    angle interpolated linearly between knots every ``knot`` frames of the sequence, drawn
    in [-45 s, 45 s] degrees; frames without a valid box are left as they are. The angles
    do not depend on [lo, hi). ``strength`` 0 returns ``frames``."""
    if strength <= 0:
        return frames
    out = np.array(frames, copy=True)
    angles = rs.uniform(-45 * strength, 45 * strength, len(out) // knot + 2)
    H, W = out.shape[1:3]
    for t in range(max(0, lo), len(out) if hi is None else min(len(out), hi)):
        g = gt[t]
        if not np.all(np.isfinite(g)):
            continue
        u = t / knot
        k, a = int(u), u - int(u)
        centre = (float(g[0] + g[2] / 2), float(g[1] + g[3] / 2))
        M = cv2.getRotationMatrix2D(centre, (1 - a) * angles[k] + a * angles[k + 1], 1.0)
        out[t] = cv2.warpAffine(out[t], M, (W, H), borderMode=cv2.BORDER_REFLECT)
    return out


DRIFT_KINDS = ("colour", "rotation")


def check_drift_kind(kind: str) -> str:
    """``kind`` if it is one of ``DRIFT_KINDS``; otherwise a ``ValueError`` naming them."""
    if kind not in DRIFT_KINDS:
        raise ValueError(f"drift_kind must be one of {', '.join(DRIFT_KINDS)}, not {kind!r}")
    return kind


def drift_canvas(rs: np.random.RandomState, c: Canvas, kind: str, strength: float, lo: int = 0,
                 hi: Optional[int] = None) -> np.ndarray:
    """``c``'s frames under the ``kind`` drift (``DRIFT_KINDS``: ``drift_frames`` or
    ``rotate_frames``) over frames [lo, hi) (default: all), as a numpy copy."""
    frames = np.asarray(c.frames)
    hi = len(frames) if hi is None else hi
    if check_drift_kind(kind) == "rotation":
        return rotate_frames(rs, frames, c.gt, strength, lo=lo, hi=hi)
    return drift_frames(rs, frames, lo, hi, strength)


def matcher_params(m, weights_path: Optional[str] = None):
    """The frozen matcher's parameters: those of ``weights_path`` (checked against ``m``, as
    ``Tracker`` checks a weights file), else its pretrained or shipped ones."""
    if weights_path:
        path = weights.resolve(weights_path)
        if hasattr(m, "pretrained_params") and weights.is_foreign_npz(path):
            try:                                     # the matcher's own converted file
                return m.pretrained_params(path)
            except ValueError as e:
                raise InputError(f"matcher_weights: {e}") from None
        meta, params, _ = weights.load(path)
        if meta.get("matcher") not in (None, m.name):
            raise InputError(f"matcher_weights {weights_path} is for matcher {meta['matcher']!r}, "
                             f"not {m.name!r}")
        if params is None:
            raise InputError(f"matcher_weights {weights_path} holds no matcher parameters "
                             "(a policy-only file?)")
        weights.check_like(path, m.export_params(m.init_params(jax.random.PRNGKey(0))), params, "matcher")
        return params
    if hasattr(m, "pretrained_params"):
        return m.pretrained_params()
    w = Path(__file__).resolve().parent / "weights" / f"{m.name}.npz"
    if w.is_file():
        return weights.load(w)[1]
    if m.learned:
        raise InputError(f"matcher {m.name} has no trained weights: give matcher_weights=FILE")
    return m.init_params(jax.random.PRNGKey(0))


def init_policy_params(path: Optional[str], net: policy.PolicyNet):
    """Policy parameters to start from (fine-tuning): those of a policy weights file, which
    must have been trained with the same policy options; ``None`` without a file. A
    checkpoint in the workdir, when there is one, takes precedence (resume)."""
    if not path:
        return None
    meta, _, pp = weights.load(path)
    if pp is None:
        raise InputError(f"{path} holds no policy parameters")
    trained = policy.PolicyNet(**meta.get("policy_kwargs", {}))   # as api.Tracker reads it
    want, got = policy_kwargs(net), policy_kwargs(trained)
    if got != want:
        raise InputError(f"{path} was trained with policy options {got}, this run uses {want}")
    ref = policy.init_policy(jax.random.PRNGKey(0), net)
    weights.check_like(path, ref, pp, "policy")
    return jax.tree_util.tree_map(jnp.asarray, pp)


def policy_kwargs(net: policy.PolicyNet) -> Dict:
    """The options a policy weights file records to rebuild its net (the gains only when
    set, so files without them read as before)."""
    kw = {"n_extra": net.n_extra, "softmax": net.softmax}
    for k in ("peak_gain", "init_gain"):
        if getattr(net, k):
            kw[k] = getattr(net, k)
    return kw


def export(path: Path, m, ts, net, episodes: int, cfg) -> Path:
    """Write the policy weights file (the format ``--policy-weights`` reads)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return weights.save(path, m.name, {}, None, policy_params=jax.device_get(ts.params),
                        kind="policy", policy_kwargs=policy_kwargs(net),
                        episodes=episodes, updates=int(ts.step), config=json.loads(cfg.to_json()))


def tracker_config(cfg) -> TrackerConfig:
    """The ``TrackerConfig`` a policy config trains under (keys a config lacks: the
    paper's rule)."""
    return TrackerConfig(pool_size=cfg.pool_size, interval=cfg.interval,
                         scale_lr=cfg.scale_lr, scale_penalty=cfg.scale_penalty,
                         scale_from=setting(cfg, "scale_from"),
                         admit_from=setting(cfg, "admit_from"),
                         template_mix=float(setting(cfg, "template_mix")), variant="rdt")


def policy_net(cfg) -> policy.PolicyNet:
    """The ``PolicyNet`` a policy config names (keys a config lacks: the paper's net)."""
    return policy.PolicyNet(n_extra=int(setting(cfg, "policy_extra")),
                            softmax=bool(setting(cfg, "policy_softmax")),
                            peak_gain=float(setting(cfg, "policy_peak_gain")),
                            init_gain=float(setting(cfg, "policy_init_gain")))


def load_canvases(cfg, data_root: str, progress: bool = True, mesh=None) -> List[Canvas]:
    """The config's training sequences letterboxed to its canvas, frames on the device
    (once per sequence, not once per rollout; on every device of ``mesh``)."""
    from tqdm import tqdm
    seqs = []
    for name in tqdm(list(cfg.train_sequences), desc="loading", disable=not progress, leave=False):
        c = letterbox(datasets.load_sequence(Path(data_root) / name), tuple(cfg.canvas))
        seqs.append(Canvas(c.name, parallel.replicate(jnp.asarray(c.frames), mesh), c.gt))
    return seqs


def host_rng(seed: int, step: int) -> np.random.RandomState:
    """The host random stream (sequences, starts, lengths, drift) of a run of ``seed``
    started at update ``step``; any seed in [0, 2**32) (the value is reduced mod 2**32)."""
    return np.random.RandomState((int(seed) * 100003 + int(step)) % 2 ** 32)


def _save_host_rng(work: Path, step: int, rs: np.random.RandomState, keep=()) -> None:
    """``rs``'s state at checkpoint ``step``, in ``work/host_rng/<step>.json`` (atomic);
    the states of steps other than ``step`` and ``keep`` (the kept checkpoints) go."""
    kind, keys, pos, has_gauss, gauss = rs.get_state()
    d = work / "host_rng"
    d.mkdir(exist_ok=True)
    tmp = d / f"{step}.json.tmp"
    tmp.write_text(json.dumps({"kind": kind, "keys": keys.tolist(), "pos": int(pos),
                               "has_gauss": int(has_gauss), "gauss": float(gauss)}))
    tmp.replace(d / f"{step}.json")
    for old in d.glob("*.json"):
        if old.stem.isdigit() and int(old.stem) != step and int(old.stem) not in keep:
            old.unlink()


def _restore_host_rng(work: Path, step: int, rs: np.random.RandomState) -> bool:
    """Set ``rs`` to its state at checkpoint ``step``; False when none was saved."""
    f = work / "host_rng" / f"{step}.json"
    try:
        s = json.loads(f.read_text())
        rs.set_state((s["kind"], np.asarray(s["keys"], np.uint32), s["pos"], s["has_gauss"],
                      s["gauss"]))
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return True


REWARDS = ("episode", "iou")
ROLLOUT_MODES = ("auto", "map", "vmap")
# keys a resumed run may change: how long it goes on, how often it saves, where it runs
# (validation_sequences: a key of older runs' configs, never read)
RESUMABLE_KEYS = ("episodes", "ckpt_every", "snapshot_every", "devices", "rollout_mode",
                  "validation_sequences", "init_policy")     # init_policy: unread on a resume


def check_config(cfg) -> None:
    """An ``InputError`` naming the first key of a policy config that no run can use (a
    count below 1, a negative rate, lengths out of order, an unknown option); nothing is
    loaded or written before this check."""
    def need(ok, msg):
        if not ok:
            raise InputError(msg)

    runs.check_finite_settings(cfg)          # lr=1e999 reads as inf

    def count(k, lo=1):
        v = cfg.get(k, lo)
        need(isinstance(v, int) and not isinstance(v, bool) and v >= lo,
             f"{k} must be an integer >= {lo}, got {v!r}")
        return v

    batch, episodes = count("batch"), count("episodes", 0)
    need(episodes % batch == 0, f"episodes ({episodes}) must be a multiple of batch ({batch}): "
         f"each update tracks batch episodes")
    lo, hi = count("min_len", 2), count("max_len", 2)
    need(lo <= hi, f"min_len ({lo}) must not exceed max_len ({hi})")
    for k in ("ckpt_every", "replay_success", "replay_failure", "pool_size", "interval", "iou_steps"):
        count(k)
    for k in ("replay_samples", "snapshot_every", "stale_initial", "iou_replay", "devices"):
        count(k, 0)
    need(0 <= cfg.seed < 2 ** 32, f"seed must be in [0, 2**32), got {cfg.seed}")
    need(0 <= int(setting(cfg, "policy_extra")) <= policy.N_EXTRA_RICH,
         f"policy_extra must be in [0, {policy.N_EXTRA_RICH}], got {cfg.get('policy_extra')}")
    need(not float(setting(cfg, "policy_init_gain")) or int(setting(cfg, "policy_extra")) >= 1,
         "policy_init_gain reads the is-initial input: it needs policy_extra >= 1")
    need(float(cfg.lr) > 0, f"lr must be positive, got {cfg.lr}")
    need(isinstance(setting(cfg, "policy_dropout"), bool),
         f"policy_dropout must be True or False, got {cfg.get('policy_dropout')!r}")
    need(0 < float(cfg.beta) <= 1, f"beta must be in (0, 1], got {cfg.beta}")
    need(float(setting(cfg, "appearance_drift")) >= 0, "appearance_drift must be >= 0")
    for k in ("reverse_prob", "flip_prob"):
        need(0 <= float(setting(cfg, k)) <= 1, f"{k} must be in [0, 1], got {cfg.get(k)}")
    need(str(setting(cfg, "reward")) in REWARDS,
         f"reward must be one of {', '.join(REWARDS)}, not {cfg.get('reward')!r}")
    need(str(cfg.get("rollout_mode", "auto")) in ROLLOUT_MODES,
         f"rollout_mode must be one of {', '.join(ROLLOUT_MODES)}, not {cfg.get('rollout_mode')!r}")
    try:
        check_drift_kind(str(setting(cfg, "drift_kind")))
    except ValueError as e:
        raise InputError(str(e)) from None
    canvas = tuple(cfg.canvas)
    need(len(canvas) == 2 and all(isinstance(v, int) and v >= 16 for v in canvas),
         f"canvas must be (W, H), two integers >= 16, got {canvas}")
    need(len(cfg.train_sequences) > 0, "train_sequences is empty")
    try:
        tracker_config(cfg)                  # the tracker options' own bounds
    except ValueError as e:
        raise InputError(str(e)) from None


# keys newer than some runs, with the value such a run was made with (the value ``train``
# reads for a config without the key): a run whose config.json lacks one is resumed only
# with that value
ADDED_KEYS = {"reverse_prob": 0.0, "flip_prob": 0.0, "admit_from": "box", "appearance_drift": 0.0,
              "drift_kind": "colour", "iou_replay": 0, "iou_steps": 1, "policy_extra": 0,
              "policy_dropout": True, "policy_init_gain": 0.0, "policy_peak_gain": 0.0,
              "policy_softmax": False,
              "reward": "episode", "scale_from": "chosen", "stale_initial": 0, "template_mix": 0.0}


def setting(cfg, key: str):
    """``cfg[key]``, or for a config without it (an older run's) the value in ``ADDED_KEYS``."""
    return cfg.get(key, ADDED_KEYS[key])


def check_resume(work: Path, cfg, resumable=RESUMABLE_KEYS) -> None:
    """``runs.check_resume`` for a policy run (checkpoints in ``work/ckpt``)."""
    runs.check_resume(work, cfg, resumable, "ckpt", ADDED_KEYS)


def train(cfg, workdir: str, data_root: str, progress: bool = True) -> Dict:
    """Train (or resume) a policy; returns the final metrics. ``cfg``: a ConfigDict.

    A bad setting (``check_config``), a workdir holding a run of other settings
    (``check_resume``), a training sequence that is not there or a checkpoint that does not
    fit is an ``InputError`` before anything is written. A first SIGINT/SIGTERM stops
    after the rollout in progress (checkpoint, weights, ``interrupted``); a second one
    abandons the rollout at once, and the checkpoint is that of the last update. One
    during the setup (loading, the first compilations) is acted on once the setup is done:
    no rollout starts, and the run is written as it stands (a second one stops at once)."""
    early = {"flag": False}

    def on_signal(signum, frame):
        if early["flag"]:
            raise KeyboardInterrupt
        early["flag"] = True
    old = {}
    if threading.current_thread() is threading.main_thread():
        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _train(cfg, workdir, data_root, progress, early)
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _train(cfg, workdir: str, data_root: str, progress: bool, early: Dict) -> Dict:
    import orbax.checkpoint as ocp
    from tqdm import tqdm

    check_config(cfg)
    # devices > 1 (0: all): each batch's episodes split over them (parallel.py)
    mesh = parallel.mesh(int(cfg.get("devices", 1)))
    parallel.check_divisible(int(cfg.batch), mesh, "batch (episodes per update)")
    missing = [n for n in cfg.train_sequences if not (Path(data_root) / n).exists()]
    if missing:
        raise InputError(f"training sequences not found in {data_root}: {', '.join(missing)}")
    work = Path(workdir).resolve()
    if work.exists() and not work.is_dir():
        raise InputError(f"--workdir {work} is a file")
    check_resume(work, cfg)
    m = matcher_for(cfg.matcher, cfg.get("matcher_weights") or None)
    tcfg = tracker_config(cfg)
    mparams = matcher_params(m, cfg.get("matcher_weights") or None)    # before anything is written
    net = policy_net(cfg)
    # a checkpoint (resume) takes precedence over the file to fine-tune from (read before
    # anything is written too)
    init = None if runs.has_checkpoint(work / "ckpt") else init_policy_params(cfg.get("init_policy") or None, net)
    work.mkdir(parents=True, exist_ok=True)
    mparams = parallel.replicate(jax.tree_util.tree_map(jnp.asarray, mparams), mesh)
    opt = reinforce.make_optimizer(cfg.lr)
    mgr = ocp.CheckpointManager(work / "ckpt", options=ocp.CheckpointManagerOptions(max_to_keep=2))
    ts = reinforce.init_train_state(jax.random.PRNGKey(cfg.seed), opt, cfg.pool_size,
                                    cfg.replay_success, cfg.replay_failure, net, params=init)
    episodes = 0
    restored, resumed = runs.restore_latest(mgr, ocp.args.StandardRestore({"ts": ts, "episodes": 0}),
                                            "policy and replay memories")
    if restored is not None:
        ts, episodes = restored["ts"], int(restored["episodes"])
        print(f"resumed from update {int(ts.step)} ({episodes} episodes)")
    (work / "config.json").write_text(cfg.to_json(indent=2))
    ts = parallel.replicate(ts, mesh)

    seqs = load_canvases(cfg, data_root, progress, mesh)
    gts = {c.name: jnp.asarray(c.gt) for c in seqs}
    # the host stream (sequences, starts, lengths, drift) is checkpointed beside the state,
    # so a resumed run draws what the uninterrupted one would have
    rs = host_rng(cfg.seed, int(ts.step))
    if resumed is not None:
        if not _restore_host_rng(work, int(resumed), rs):
            print("warning: no host random state saved with this checkpoint; the resumed run "
                  "draws other episodes than an uninterrupted one would")
        runs.truncate_log(work / "log.jsonl", int(ts.step), "update")
    stop = {"flag": False, "abortable": False}

    def save(force=False):
        mgr.save(int(ts.step), args=ocp.args.StandardSave({"ts": ts, "episodes": episodes}),
                 force=force)
        _save_host_rng(work, int(ts.step), rs, keep=set(mgr.all_steps()))

    def handler(signum, frame):
        if stop["flag"] and stop["abortable"]:   # a second signal: abandon the rollout
            raise KeyboardInterrupt
        stop["flag"] = True

    params = tracker.Params(mparams, None)
    t_start = time.time()
    recent = []
    snap = int(cfg.get("snapshot_every", 0) or 0)     # weights files every `snap` rollouts
    reward = str(setting(cfg, "reward"))
    iou_steps = max(1, int(setting(cfg, "iou_steps")))
    iou_replay = max(0, int(setting(cfg, "iou_replay")))
    dropout = bool(setting(cfg, "policy_dropout"))
    mode = str(cfg.get("rollout_mode", "auto"))
    stale = max(0, int(setting(cfg, "stale_initial")))
    drift = max(0.0, float(setting(cfg, "appearance_drift")))
    drift_kind = check_drift_kind(str(setting(cfg, "drift_kind")))
    rev_p, flip_p = float(setting(cfg, "reverse_prob")), float(setting(cfg, "flip_prob"))
    log = open(work / "log.jsonl", "a")
    bar = tqdm(total=cfg.episodes, initial=episodes, desc=f"policy/{m.name}", unit="ep",
               disable=not progress)
    old = ({s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
           if threading.current_thread() is threading.main_thread() else {})
    stop["flag"] = stop["flag"] or early["flag"]        # a signal during the setup
    diverged = False
    try:
        while episodes < cfg.episodes and not stop["flag"]:
            drawn = rs.get_state()          # restored if the rollout is abandoned
            stop["abortable"] = True        # the update donates ts: only the rollout is abandoned
            try:
                if rev_p > 0 or flip_p > 0:     # a sequence, perhaps reversed or mirrored
                    c = augment_canvas(rs, seqs[rs.randint(len(seqs))], rev_p, flip_p)
                    c, starts, lengths = sample_batch(rs, [c], cfg.batch, cfg.min_len, cfg.max_len)
                    gt_c = gts.get(c.name)
                    if gt_c is None:
                        gt_c = parallel.replicate(jnp.asarray(c.gt), mesh)
                        c = Canvas(c.name, parallel.replicate(c.frames, mesh), c.gt)
                else:
                    c, starts, lengths = sample_batch(rs, seqs, cfg.batch, cfg.min_len, cfg.max_len)
                    gt_c = gts[c.name]
                tpl = jnp.asarray(template_starts(rs, c, starts, stale)) if stale > 0 else None
                frames = c.frames
                if drift > 0:
                    first = int(starts.min()) if tpl is None else int(min(starts.min(), np.min(tpl)))
                    frames = jnp.asarray(drift_canvas(rs, c, drift_kind, drift, first,
                                                      int((starts + lengths).max())))
                horizon = bucket(int(lengths.max()) - 1)
                rng = jax.random.fold_in(jax.random.PRNGKey(cfg.seed + 1), int(ts.step))
                t0 = time.time()
                ro = reinforce.rollout(params._replace(policy=ts.params), frames,
                                       gt_c, jnp.asarray(starts), jnp.asarray(lengths),
                                       rng, m, tcfg, horizon, net, mode=mode, template_starts=tpl,
                                       mesh=mesh)
                jax.block_until_ready(ro)
            except KeyboardInterrupt:       # in the rollout: as if this update had not begun
                rs.set_state(drawn)
                stop["flag"] = True
                break
            finally:
                stop["abortable"] = False
            if reward == "iou":      # exact per-state objective: several steps on one rollout
                for k in range(iou_steps):
                    ts, met = reinforce.update_frame_iou(ts, ro, opt, net, dropout, iou_replay,
                                                         store=k == 0)
            else:
                ts, met = reinforce.update(ts, ro, opt, cfg.beta, cfg.replay_samples, net, dropout)
            met = {k: float(v) for k, v in met.items()}
            if not (np.isfinite(met["loss"]) and runs.all_finite(ts.params)):
                diverged = True
                raise TrainingDiverged(
                    f"the policy's loss or weights are not finite after update {int(ts.step)} "
                    f"(lr={cfg.lr:g}: too large?); stopped without saving it: "
                    f"{runs.kept(mgr.latest_step(), 'update')}")
            episodes += cfg.batch
            recent = (recent + [met["success_rate"]])[-20:]
            rec = {"update": int(ts.step), "episodes": episodes, "seq": c.name,
                   "seconds": time.time() - t0, "wall": time.time() - t_start, **met}
            log.write(json.dumps(rec) + "\n")
            log.flush()
            bar.update(cfg.batch)
            bar.set_postfix(succ=f"{np.mean(recent):.2f}", eps=f"{cfg.batch / rec['seconds']:.2f}/s")
            n_ro = episodes // cfg.batch          # rollouts so far (= updates, unless iou_steps > 1)
            if n_ro % cfg.ckpt_every == 0:
                save()
            if snap and n_ro % snap == 0:   # weights files along the way (curves)
                export(work / "snapshots" / f"policy_{m.name}_ep{episodes:05d}.npz", m, ts, net,
                       episodes, cfg)
    finally:
        bar.close()
        if not diverged and int(ts.step) not in mgr.all_steps():
            save(force=True)
        mgr.wait_until_finished()
        log.close()
        for s, h in old.items():
            signal.signal(s, h)
    out = export(work / f"policy_{m.name}.npz", m, ts, net, episodes, cfg)
    return {"episodes": episodes, "updates": int(ts.step), "weights": str(out),
            "interrupted": stop["flag"]}
