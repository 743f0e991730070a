"""An offline state bank for the per-frame IoU objective (extension, ``reward="iou"``).

The per-frame objective ``sum_i pi_i IoU_i`` is exact for a stored state: the rollout
knows the box every template would have given. So the states can be collected once, by
rollouts with a fixed behaviour policy, and the policy fitted to them for as many steps as
wanted, where online training takes a handful of steps per expensive rollout.

- ``collect``: rollouts of the training sequences (the trainer's episode sampler, canvas
  and tracker config) with a behaviour policy; each rollout's real decisions (more than
  one template, ground truth present, templates' IoUs not all equal) go to one chunk file
  ``WORK/bank_NNNNN.npz``. Resumable: a rerun starts at the first missing chunk, and the
  chunk index seeds its episodes.
- ``load``: the chunks as one ``Bank``.
- ``choice_iou``: the mean IoU a choice rule (``policy``, ``ml``, ``single``,
  ``oracle``) takes on a bank, the greedy per-state proxy of tracking AUC.
- ``fit``: minibatch Adagrad on ``reinforce.frame_iou_loss`` over a bank, with the
  decisions of some sequences held out to pick the step count.
"""
from __future__ import annotations

import contextlib
import functools
import json
from pathlib import Path
from typing import Dict, List, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from rdt_jax import policy, reinforce
from rdt_jax.errors import InputError


class _BankFields(NamedTuple):
    maps: np.ndarray
    valid: np.ndarray
    extra: np.ndarray
    tiou: np.ndarray
    seq: np.ndarray
    boxes: np.ndarray


class Bank(_BankFields):
    """``K`` stored decisions: maps ``(K, N, 31, 31)``, valid ``(K, N)``, extra
    ``(K, N, 3)``, tiou ``(K, N)`` (each template's IoU, NaN where invalid), seq ``(K,)``
    (sequence names), boxes ``(K, N, 4)`` (each template's box, cx, cy, w, h; NaN when
    the rollout did not record them). ``len`` is the number of decisions."""

    __slots__ = ()

    def subset(self, idx) -> "Bank":
        return Bank(*(a[idx] for a in self))

    def __len__(self):           # decisions, not fields; the named tuple's own _replace
        return len(self.seq)     # checks its length, so it is redefined here

    def _replace(self, **kw) -> "Bank":
        return Bank(**{**self._asdict(), **kw})


def decisions(ro: reinforce.Rollout, name: str, min_spread: float = 1e-3) -> Bank:
    """The real decisions of a rollout: in the episode, more than one template, ground
    truth present, and the templates' IoUs spread by more than ``min_spread`` (others
    carry no gradient)."""
    B, T = ro.actions.shape

    def flat(x):
        x = np.asarray(jax.device_get(x))
        return x.reshape((B * T,) + x.shape[2:])

    maps, valid, extra, tiou = flat(ro.maps), flat(ro.valid), flat(ro.extra), flat(ro.template_ious)
    boxes = (flat(ro.template_boxes) if ro.template_boxes is not None
             else np.full(valid.shape + (4,), np.nan, np.float32))
    keep = flat(ro.mask) & informative(tiou, valid, min_spread)
    return Bank(maps[keep].astype(np.float16), valid[keep], extra[keep].astype(np.float32),
                np.where(valid[keep], tiou[keep], np.nan).astype(np.float32),
                np.array([name] * int(keep.sum())), boxes[keep].astype(np.float32))


def informative(tiou: np.ndarray, valid: np.ndarray, min_spread: float = 1e-3) -> np.ndarray:
    """``(K,)`` bool: decisions with two or more valid templates of finite reward whose
    rewards (``tiou`` ``(K, N)``) spread by more than ``min_spread`` (the others carry no
    gradient)."""
    ok = valid & np.isfinite(tiou)
    hi = np.where(ok, np.nan_to_num(tiou), -np.inf).max(-1)
    lo = np.where(ok, np.nan_to_num(tiou), np.inf).min(-1)
    return (ok.sum(-1) > 1) & (hi - lo > min_spread)


CHUNKS = "bank_[0-9][0-9][0-9][0-9][0-9].npz"      # a chunk's name: bank_00003.npz


def save_chunk(path: Path, b: Bank) -> None:
    """Write ``b`` to ``path`` atomically (a temporary ``*.npz.tmp`` that no chunk glob
    matches, then a rename)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez_compressed(f, maps=b.maps, valid=b.valid, extra=b.extra, tiou=b.tiou,
                            seq=b.seq, boxes=b.boxes)
    tmp.replace(path)


def load(dirs: Sequence[str]) -> Bank:
    """All ``bank_*.npz`` chunks under the given folders, as one ``Bank``."""
    parts = []
    for d in dirs:
        files = sorted(Path(d).glob(CHUNKS))
        if not files:
            raise FileNotFoundError(f"no bank chunks in {d}")
        for f in files:
            with np.load(f) as z:
                parts.append(Bank(z["maps"], z["valid"], z["extra"], z["tiou"], z["seq"], z["boxes"]))
    pools = sorted({b.maps.shape[1] for b in parts})
    if len(pools) > 1:
        raise ValueError(f"bank chunks hold different pool sizes {pools}: one bank per tracker config")
    return Bank(*(np.concatenate(a) for a in zip(*parts)))


def collect(cfg, workdir: str, data_root: str, rollouts: int, behaviour: Optional[str] = None,
            progress: bool = True) -> Dict:
    """Collect ``rollouts`` chunks (``cfg.batch`` episodes each) into ``workdir``.

    ``behaviour``: a policy weights file to act with (sampling from its pi); without one,
    a freshly initialised policy of the config's options (seed ``cfg.seed``). Chunks
    already in ``workdir`` are kept (a rerun resumes). Returns ``{"chunks": rollouts,
    "new_decisions": decisions collected by this call}``."""
    from tqdm import tqdm

    from rdt_jax import tracker
    from rdt_jax.api import matcher_for
    from rdt_jax.train_policy import (bucket, host_rng, init_policy_params, load_canvases,
                                      matcher_params, policy_net, sample_batch, tracker_config)

    if isinstance(rollouts, bool) or not isinstance(rollouts, int) or rollouts < 1:
        raise InputError(f"rollouts must be a whole number >= 1 of chunks, got {rollouts!r}")
    m = matcher_for(cfg.matcher, cfg.get("matcher_weights") or None)   # a bad matcher: before any file
    work = Path(workdir)
    fresh = not work.exists()
    work.mkdir(parents=True, exist_ok=True)
    have = {f.name for f in work.glob(CHUNKS)}
    todo = [i for i in range(rollouts) if f"bank_{i:05d}.npz" not in have]
    done = rollouts - len(todo)
    config = json.loads(cfg.to_json())
    mode = str(config.pop("rollout_mode", "auto"))     # not part of the bank: same decisions either way
    info = {"config": config, "behaviour": behaviour or "init"}
    meta = work / "bank.json"
    if have and meta.is_file() and json.loads(meta.read_text()) != info:
        raise InputError(f"{work} holds a bank collected with another config or behaviour "
                         f"(see {meta}): use a new --workdir")
    meta.write_text(json.dumps(info, indent=2))
    if not todo:
        return {"chunks": len(have), "new_decisions": 0}
    try:
        seqs = load_canvases(cfg, data_root, progress)
    except Exception:
        if fresh and not any(work.glob(CHUNKS)):     # a data error before any chunk: no folder left
            meta.unlink(missing_ok=True)
            with contextlib.suppress(OSError):
                work.rmdir()
        raise
    tcfg = tracker_config(cfg)
    net = policy_net(cfg)
    pp = init_policy_params(behaviour, net) if behaviour else None
    if pp is None:
        pp = policy.init_policy(jax.random.PRNGKey(cfg.seed), net)
    mparams = jax.tree_util.tree_map(jnp.asarray, matcher_params(m, cfg.get("matcher_weights") or None))
    params = tracker.Params(mparams, pp)
    gts = {c.name: jnp.asarray(c.gt) for c in seqs}
    n_dec = 0
    with tqdm(total=rollouts, initial=done, desc=f"bank/{m.name}", unit="rollout",
              disable=not progress) as bar:
        for i in todo:          # the chunks still missing (a killed run leaves no partial one)
            rs = host_rng(cfg.seed, i)
            c, starts, lengths = sample_batch(rs, seqs, cfg.batch, cfg.min_len, cfg.max_len)
            rng = jax.random.fold_in(jax.random.PRNGKey(cfg.seed + 7), i)
            ro = reinforce.rollout(params, c.frames, gts[c.name], jnp.asarray(starts),
                                   jnp.asarray(lengths), rng, m, tcfg,
                                   bucket(int(lengths.max()) - 1), net, mode=mode)
            b = decisions(ro, c.name)
            save_chunk(work / f"bank_{i:05d}.npz", b)
            n_dec += len(b)
            bar.update(1)
            bar.set_postfix(decisions=n_dec, seq=c.name)
    return {"chunks": rollouts, "new_decisions": n_dec}


# ----- choice rules on a bank ---------------------------------------------------------
def _greedy_iou(tiou: np.ndarray, choice: np.ndarray) -> float:
    return float(np.nanmean(np.take_along_axis(tiou, choice[:, None], 1)[:, 0]))


@functools.partial(jax.jit, static_argnames=("net",))
def _policy_logits(pp, maps, valid, extra, net):
    lg = jax.vmap(lambda m, e: policy.logits(pp, m, net, extra=e))(maps.astype(jnp.float32), extra)
    return jnp.where(valid, lg, -jnp.inf)


def features(b: Bank, net: policy.PolicyNet) -> np.ndarray:
    """The per-template inputs ``net`` reads for each stored decision, computed from the
    stored state as ``tracker.step`` computes them (``policy.net_features``)."""
    if net.n_extra <= policy.N_EXTRA:
        return b.extra
    if not np.all(np.isfinite(b.boxes[b.valid])):
        raise ValueError("this bank has no template boxes: collect it again for n_extra > 3")
    if net.n_extra >= policy.N_EXTRA_RICH:
        raise ValueError(f"a bank stores no previous boxes: n_extra is at most {policy.N_EXTRA_RICH - 1} here")
    return np.concatenate([np.asarray(_features(b.extra[i:i + 4096], b.maps[i:i + 4096], b.boxes[i:i + 4096],
                                                b.valid[i:i + 4096], net)) for i in range(0, len(b), 4096)])


@functools.partial(jax.jit, static_argnames=("net",))
def _features(extra, maps, boxes, valid, net):
    return jax.vmap(lambda e, m, x, v: policy.net_features(net, e, m.astype(jnp.float32), x, v))(
        extra, maps, boxes, valid)


def policy_choice(pp, b: Bank, net: policy.PolicyNet, chunk: int = 4096, extra=None) -> np.ndarray:
    """argmax of pi per stored decision; ``extra``: ``features(b, net)`` if already computed."""
    ex = features(b, net) if extra is None else extra
    out = [np.asarray(_policy_logits(pp, jnp.asarray(b.maps[i:i + chunk]), jnp.asarray(b.valid[i:i + chunk]),
                                     jnp.asarray(ex[i:i + chunk]), net))
           for i in range(0, len(b), chunk)]
    return np.concatenate(out).argmax(-1)


def policy_iou(b: Bank, pp, net: policy.PolicyNet, extra=None) -> float:
    """Mean IoU taken per decision by the argmax of pi."""
    return _greedy_iou(np.where(b.valid, b.tiou, np.nan), policy_choice(pp, b, net, extra=extra))


def choice_iou(b: Bank, pp=None, net: Optional[policy.PolicyNet] = None, extra=None) -> Dict[str, float]:
    """Mean IoU taken per decision by ``oracle`` (best template), ``single`` (slot 0),
    ``ml`` (highest map peak) and, with policy parameters, ``policy`` (argmax of pi)."""
    t = np.where(b.valid, b.tiou, np.nan)
    peak = np.where(b.valid, b.maps.reshape(len(b), b.maps.shape[1], -1).max(-1), -np.inf)
    out = {"oracle": float(np.nanmean(np.nanmax(t, -1))),
           "single": _greedy_iou(t, np.zeros(len(b), int)),
           "ml": _greedy_iou(t, peak.argmax(-1)),
           "mean": float(np.nanmean(np.nanmean(t, -1)))}
    if pp is not None:
        out["policy"] = policy_iou(b, pp, net, extra)
    return out


# ----- fitting --------------------------------------------------------------------------
def fit(b: Bank, net: policy.PolicyNet, steps: int, lr: float = 3e-3, batch: int = 256,
        seed: int = 0, holdout: Sequence[str] = (), eval_every: int = 200, params=None,
        progress: bool = True, optimizer: str = "adagrad") -> Dict:
    """``optimizer`` (Adagrad, the paper's, or ``"adam"``) on ``sum over a minibatch of
    frame_iou_loss`` for ``steps`` steps.

    Decisions of the ``holdout`` sequences are not trained on; every ``eval_every`` steps
    the greedy choice IoU on the training and held-out decisions is logged, and the
    parameters with the best held-out IoU are returned as ``best`` (the last as ``last``).
    """
    from tqdm import tqdm

    hold = np.isin(b.seq, np.asarray(list(holdout)))
    tr, ho = b.subset(~hold), b.subset(hold)
    if len(tr) == 0:
        raise ValueError("no training decisions left after the holdout")
    if optimizer not in ("adagrad", "adam"):
        raise ValueError(f"optimizer must be 'adagrad' or 'adam', not {optimizer!r}")
    opt = reinforce.make_optimizer(lr) if optimizer == "adagrad" else optax.adam(lr)
    pp = params if params is not None else policy.init_policy(jax.random.PRNGKey(seed), net)
    opt_state = opt.init(pp)
    tr_extra, ho_extra = features(tr, net), (features(ho, net) if len(ho) else None)
    data = tuple(jnp.asarray(x) for x in (tr.maps, tr.valid, tr.tiou, tr_extra))

    @jax.jit
    def step(pp, opt_state, key, data):
        maps, valid, tiou, extra = data
        k_i, k_d = jax.random.split(key)
        idx = jax.random.randint(k_i, (batch,), 0, maps.shape[0])
        keys = jax.random.split(k_d, batch)

        def total(p):
            return jax.vmap(lambda m, v, r, k, e: reinforce.frame_iou_loss(
                p, m.astype(jnp.float32), v, r, k, net, True, e))(
                maps[idx], valid[idx], tiou[idx], keys, extra[idx]).sum()

        loss, g = jax.value_and_grad(total)(pp)
        upd, opt_state = opt.update(g, opt_state, pp)
        return optax.apply_updates(pp, upd), opt_state, loss

    key = jax.random.PRNGKey(seed + 1)
    log: List[Dict] = []
    best = (-np.inf, pp, 0)
    for s in tqdm(range(1, steps + 1), desc="fit", disable=not progress):
        pp, opt_state, loss = step(pp, opt_state, jax.random.fold_in(key, s), data)
        if s % eval_every == 0 or s == steps:
            rec = {"step": s, "loss": float(loss), "train": policy_iou(tr, pp, net, tr_extra)}
            if len(ho):
                rec["holdout"] = policy_iou(ho, pp, net, ho_extra)
                if rec["holdout"] > best[0]:
                    best = (rec["holdout"], pp, s)
            log.append(rec)
    if not len(ho):
        best = (np.nan, pp, steps)
    return {"best": best[1], "best_step": best[2], "last": pp, "log": log,
            "baselines_train": choice_iou(tr), "baselines_holdout": choice_iou(ho) if len(ho) else {}}
