"""REINFORCE for the template-selection policy (the paper's Algorithm 2).

- ``rollout``: B episodes of one sequence tracked in lockstep: ``lax.scan`` over frames
  of ``tracker.step`` in ``sample`` mode (a ~ pi), ``vmap`` over episodes; episodes of
  different lengths are padded to a common length and masked. ``mode="map"`` runs the
  episodes one after another instead, each skipping its padded steps (faster on a CPU;
  ``rollout_mode``).
- ``episode_weights``: the discount beta^(L - t) of decision t of an episode of L
  decisions, signed +1 for a successful episode and -1 for a failed one.
- ``Replay``: two fixed-size ring buffers (successful / failed decisions) as a pytree.
- ``update``: one jitted step: the gradient of
  ``-sum_i sign_i * w_i * log pi(a_i | s_i)`` over the batch's decisions plus
  ``replay_samples`` decisions drawn from each memory, applied with Adagrad.
- ``update_frame_iou`` (extension, ``reward="iou"``, measured against the paper's
  update): a per-frame reward instead of the episode's success, the IoU each template's
  box has with the ground truth, known for every action at once; with
  ``replay_samples > 0`` (``iou_replay``) past decisions from the memories join each step.

The matcher is frozen; only the policy parameters change.
"""
from __future__ import annotations

import functools
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax
from jax.sharding import Mesh, PartitionSpec as P

from rdt_jax import parallel, policy, tracker
from rdt_jax.config import TrackerConfig
from rdt_jax.matchers.base import Matcher

SUCCESS_IOU = 0.2      # mean IoU of the last LAST_N boxes >= this: success (SPEC.md)
LAST_N = 20


class Rollout(NamedTuple):
    """Per-episode decisions, shapes ``(B, T, ...)`` with T the padded decision count."""

    maps: jax.Array      # (B, T, N, 31, 31) the policy's input
    valid: jax.Array     # (B, T, N) bool, pool slots holding a template
    actions: jax.Array   # (B, T) int32
    mask: jax.Array      # (B, T) bool, decision belongs to the episode
    extra: jax.Array     # (B, T, N, 3) per-template features (extended policy)
    boxes: jax.Array     # (B, T, 4) x, y, w, h
    ious: jax.Array      # (B, T) IoU with ground truth (NaN where it is invalid)
    success: jax.Array   # (B,) bool
    template_ious: Any = None   # (B, T, N) IoU of each template's box with ground truth
    template_boxes: Any = None  # (B, T, N, 4) each template's box (cx, cy, w, h)


_NAN_WHEN_PADDED = ("ious", "template_ious")   # Rollout fields that are NaN off the episode


def success_of(ious: jax.Array, mask: jax.Array, last_n: int = LAST_N,
               threshold: float = SUCCESS_IOU) -> jax.Array:
    """Success of one episode: mean IoU of its last ``last_n`` boxes with ground truth
    >= ``threshold``.

    ``ious`` ``(T,)`` (NaN where the ground truth is invalid: those decisions are skipped,
    so an episode that ends while the target is out of view is judged on the last
    ``last_n`` annotated frames before), ``mask`` ``(T,)``. An episode without any
    annotated decision is a failure.
    """
    ok = mask & jnp.isfinite(ious)
    after = jnp.cumsum(ok[::-1])[::-1]            # annotated decisions at or after t
    last = ok & (after <= last_n)
    mean = jnp.where(last, jnp.nan_to_num(ious), 0.0).sum() / jnp.maximum(last.sum(), 1)
    return (mean >= threshold) & (last.sum() > 0)


def episode_weights(mask: jax.Array, success: jax.Array, beta: float) -> jax.Array:
    """Signed discount per decision: ``(+1 | -1) * beta ** (L - t)`` for t = 1..L, 0 past L.

    ``mask`` ``(T,)`` marks the episode's L decisions (a prefix).
    """
    L = mask.sum()
    t = jnp.arange(1, mask.shape[0] + 1)
    w = beta ** (L - t).astype(jnp.float32)
    sign = jnp.where(success, 1.0, -1.0)
    return jnp.where(mask, sign * w, 0.0)


ROLLOUT_MODES = tracker.BATCH_MODES


def rollout_mode(mode: str = "auto") -> str:
    """``"auto"``: ``"map"`` on a CPU, where it measured faster (xcorr_nano's rollouts
    1.75x at equal lengths, more with padding; nanotrack's level), ``"vmap"`` on an
    accelerator; any other value is checked and returned (``tracker.batch_mode``)."""
    try:
        return tracker.batch_mode(mode)
    except ValueError:
        raise ValueError(f"unknown rollout mode {mode!r}; choose from auto, {', '.join(ROLLOUT_MODES)}") from None


@functools.partial(jax.jit, static_argnames=("matcher", "cfg", "horizon", "policy_net", "mode",
                                             "mesh"))
def rollout(params: tracker.Params, frames: jax.Array, gt: jax.Array, starts: jax.Array,
            lengths: jax.Array, rng: jax.Array, matcher: Matcher, cfg: TrackerConfig,
            horizon: int, policy_net: policy.PolicyNet = policy.PolicyNet(),
            mode: str = "vmap", template_starts: jax.Array | None = None,
            mesh: Mesh | None = None) -> Rollout:
    """Track B episodes of one sequence with actions sampled from pi.

    Args:
      frames: ``(F, H, W, 3)`` uint8, the whole sequence (shared by the episodes).
      gt: ``(F, 4)`` x, y, w, h ground truth (NaN rows = invalid).
      starts: ``(B,)`` first frame of each episode (its box is the ground truth there).
      lengths: ``(B,)`` number of frames of each episode (>= 2); decisions = length - 1.
      horizon: padded number of decisions T (static; >= max(lengths) - 1).
      mode: ``"auto"`` (``rollout_mode``), ``"vmap"``: the B episodes in lockstep, one batched step per frame (every
        episode runs all T steps; the padded ones are masked). ``"map"``: the episodes one
        after another (``lax.map``), each skipping its padded steps and the matcher's
        branches no template takes (``Matcher.evaluate_pool``): fewer operations, no
        batching, so faster on a CPU and slower on an accelerator. Decisions inside an
        episode are the same in both modes; the padded ones differ (zeros here, masked).
      template_starts: ``(B,)`` optional frame each episode's initial template is cut from
        (at its ground truth; default ``starts``). An earlier frame than the start gives an
        episode whose initial template is as old as it would be deep into a long sequence.
      mesh: optional ``parallel.mesh``: the episodes split over its devices (B must divide
        by their number), each device running ``mode`` over its share; the params, frames
        and ground truth are copied to every device. Episode b draws the same key with or
        without a mesh, so the decisions are the same.
    """
    mode = rollout_mode(mode)
    split = parallel.size(mesh) > 1
    if split:
        parallel.check_divisible(starts.shape[0], mesh, "episodes per batch")
    cfg = cfg.replace(variant="rdt", sample=True)
    n_frames = frames.shape[0]

    tpl_starts = starts if template_starts is None else template_starts

    def episodes_of(params, frames, gt):
        """The B episodes on the given copies of params, frames and ground truth."""
        def one(start, length, key, tpl):
            k0, k1 = jax.random.split(key)
            st = tracker.init_state(params, frames[tpl], gt[tpl], k0, matcher, cfg)
            if template_starts is not None:     # the pool from frame tpl, the first box from frame start
                b = tracker.xywh_to_cxcywh(jnp.asarray(gt[start], jnp.float32))
                st = st.replace(box=tracker.sanitize_box(b, b, frames.shape[1:3], cfg.min_size))

            def body(st, t):
                idx = jnp.minimum(start + t, n_frames - 1)
                st, box, info = tracker.step(params, st, frames[idx], matcher, cfg, None, policy_net)
                g = gt[idx]
                g_ok = jnp.all(jnp.isfinite(g)) & (g[2] > 0) & (g[3] > 0)
                g_c = tracker.xywh_to_cxcywh(jnp.nan_to_num(g))
                iou = tracker.box_iou(tracker.xywh_to_cxcywh(box), g_c)
                t_iou = tracker.box_iou(info.boxes, g_c[None])           # every template's box
                out = Rollout(info.maps, info.valid, info.chosen, t < length, info.extra, box,
                              jnp.where(g_ok, iou, jnp.nan), None,          # success: per episode, below
                              jnp.where(g_ok & info.valid, t_iou, jnp.nan), info.boxes)
                return st, out

            if mode == "map":       # a real branch here (not under vmap): padded steps are skipped
                shapes = jax.eval_shape(body, st, jnp.int32(1))[1]
                # padded decisions: zeros, masked out (mask False), with NaN IoUs as for no ground truth
                pad = shapes._replace(**{f: jnp.full(a.shape, jnp.nan if f in _NAN_WHEN_PADDED else 0, a.dtype)
                                         for f, a in shapes._asdict().items() if a is not None})
                run = body
                body = lambda st, t: jax.lax.cond(t < length, run, lambda s, _: (s, pad), st, t)
            _, outs = jax.lax.scan(body, st, jnp.arange(1, horizon + 1))
            return outs

        def episodes(starts, lengths, keys, tpl):
            if mode == "vmap":
                return jax.vmap(one)(starts, lengths, keys, tpl)
            return jax.lax.map(lambda a: one(*a), (starts, lengths, keys, tpl))

        return episodes

    keys = jax.random.split(rng, starts.shape[0])
    if split:
        ep = P(parallel.AXIS)
        sharded = jax.shard_map(
            lambda p, f, g, *a: episodes_of(p, f, g)(*a), mesh=mesh,
            in_specs=(P(), P(), P(), ep, ep, ep, ep), out_specs=ep, check_vma=False)
        outs = sharded(params, frames, gt, starts, lengths, keys, tpl_starts)
    else:
        outs = episodes_of(params, frames, gt)(starts, lengths, keys, tpl_starts)
    return outs._replace(success=jax.vmap(success_of)(outs.ious, outs.mask))


# ----- replay memories ------------------------------------------------------------------
@flax.struct.dataclass
class Memory:
    """A ring buffer of decisions: state (maps, valid), action, |weight|; ``size``, ``ptr``."""

    maps: jax.Array      # (C, N, 31, 31)
    valid: jax.Array     # (C, N) bool
    extra: jax.Array     # (C, N, n_extra) per-template inputs (empty_memory's n_extra)
    action: jax.Array    # (C,) int32
    weight: jax.Array    # (C,) float32, beta ** (L - t) (unsigned)
    size: jax.Array      # () int32
    ptr: jax.Array       # () int32 next slot to write
    tiou: jax.Array      # (C, N) float32, each template's IoU (reward="iou"; NaN otherwise)


def empty_memory(capacity: int, pool: int, map_size: int = 31, n_extra: int = 3) -> Memory:
    return Memory(jnp.zeros((capacity, pool, map_size, map_size), jnp.float32),
                  jnp.zeros((capacity, pool), bool), jnp.zeros((capacity, pool, n_extra), jnp.float32),
                  jnp.zeros((capacity,), jnp.int32),
                  jnp.zeros((capacity,), jnp.float32), jnp.zeros((), jnp.int32),
                  jnp.zeros((), jnp.int32), jnp.full((capacity, pool), jnp.nan, jnp.float32))


def memory_add(mem: Memory, maps, valid, action, weight, keep, extra=None, tiou=None) -> Memory:
    """Append the decisions where ``keep`` is True (flat ``(K, ...)`` inputs), wrapping;
    ``tiou`` (``(K, N)``, reward="iou"): each template's IoU, kept where the memory has room."""
    cap = mem.action.shape[0]
    keep = keep.astype(jnp.int32)
    # more than ``cap`` at once: only the newest ``cap`` are kept (each slot written once)
    keep = keep * (keep.sum() - jnp.cumsum(keep) < cap)
    pos = (mem.ptr + jnp.cumsum(keep) - 1) % cap
    pos = jnp.where(keep > 0, pos, cap)          # out of range: dropped by mode="drop"
    n = keep.sum()
    if extra is None:
        extra = jnp.zeros(valid.shape + (mem.extra.shape[-1],), jnp.float32)
    if tiou is None:
        tiou = jnp.full(valid.shape, jnp.nan, jnp.float32)
    return Memory(
        mem.maps.at[pos].set(maps, mode="drop"),
        mem.valid.at[pos].set(valid, mode="drop"),
        mem.extra.at[pos].set(extra, mode="drop"),
        mem.action.at[pos].set(action, mode="drop"),
        mem.weight.at[pos].set(weight, mode="drop"),
        jnp.minimum(mem.size + n, cap).astype(jnp.int32),
        ((mem.ptr + n) % cap).astype(jnp.int32),
        mem.tiou.at[pos].set(tiou, mode="drop"),
    )


def _draw(mem: Memory, rng, k: int) -> jax.Array:
    """``k`` uniform indices into the filled part of ``mem`` (0 while it is empty)."""
    return jax.random.randint(rng, (k,), 0, jnp.maximum(mem.size, 1))


def memory_sample(mem: Memory, rng, k: int):
    """``k`` uniformly drawn decisions; weights are 0 while the memory is empty."""
    idx = _draw(mem, rng, k)
    w = jnp.where(mem.size > 0, mem.weight[idx], 0.0)
    return mem.maps[idx], mem.valid[idx], mem.action[idx], w, mem.extra[idx]


def memory_sample_frames(mem: Memory, rng, k: int):
    """``k`` uniformly drawn decisions with each template's IoU (reward="iou"):
    ``(maps, valid, extra, tiou, real)``; ``real`` is False while the memory is empty."""
    idx = _draw(mem, rng, k)
    real = jnp.broadcast_to(mem.size > 0, (k,))
    return mem.maps[idx], mem.valid[idx], mem.extra[idx], mem.tiou[idx], real


@flax.struct.dataclass
class Replay:
    success: Memory
    failure: Memory


def empty_replay(capacity_success: int, capacity_failure: int, pool: int, n_extra: int = 3) -> Replay:
    return Replay(empty_memory(capacity_success, pool, n_extra=n_extra),
                  empty_memory(capacity_failure, pool, n_extra=n_extra))


# ----- the update -----------------------------------------------------------------------
def reinforce_loss(pparams, maps, valid, action, weight, rng,
                   policy_net: policy.PolicyNet = policy.PolicyNet(), train: bool = True,
                   extra=None):
    """One decision's surrogate loss ``-weight * log pi(action | maps)``.

    ``weight`` is signed: > 0 for a decision of a successful episode (its gradient step
    raises pi(action)), < 0 for a failed one (lowers it).
    """
    lp = policy.log_prob(pparams, maps, valid, action, policy_net, train, rng, extra)
    return -weight * lp


def make_optimizer(lr: float = 1e-4):
    """Adagrad with the paper's learning rate."""
    return optax.adagrad(lr)


@flax.struct.dataclass
class PolicyTrainState:
    params: Any
    opt_state: Any
    replay: Replay
    step: jax.Array
    rng: jax.Array


@functools.partial(jax.jit, static_argnames=("optimizer", "beta", "replay_samples", "policy_net",
                                             "dropout"), donate_argnums=(0,))
def update(ts: PolicyTrainState, ro: Rollout, optimizer, beta: float = 0.95,
           replay_samples: int = 40, policy_net: policy.PolicyNet = policy.PolicyNet(),
           dropout: bool = True):
    """One Adagrad step on ``sum over batch decisions + replay_samples from each memory``
    of ``reinforce_loss``, the replay drawn from earlier episodes' decisions (the paper's
    memory "gained from previous episodes"); then the batch's decisions are stored.

    Returns ``(new_state, metrics)``.
    """
    rng, k_s, k_f, k_d = jax.random.split(ts.rng, 4)
    w = jax.vmap(episode_weights, in_axes=(0, 0, None))(ro.mask, ro.success, beta)   # (B, T)
    B, T = ro.actions.shape
    flat = lambda x: x.reshape((B * T,) + x.shape[2:])
    maps, valid, acts, wf, ex = flat(ro.maps), flat(ro.valid), flat(ro.actions), flat(w), flat(ro.extra)
    succ_dec = flat(jnp.broadcast_to(ro.success[:, None], (B, T))) & flat(ro.mask)
    fail_dec = flat(jnp.broadcast_to(~ro.success[:, None], (B, T))) & flat(ro.mask)
    # a decision only counts when the choice was real (more than one template)
    real = valid.sum(-1) > 1
    sm, sv, sa, sw, se = memory_sample(ts.replay.success, k_s, replay_samples)
    fm, fv, fa, fw, fe = memory_sample(ts.replay.failure, k_f, replay_samples)
    replay = Replay(memory_add(ts.replay.success, maps, valid, acts, jnp.abs(wf), succ_dec & real, ex),
                    memory_add(ts.replay.failure, maps, valid, acts, jnp.abs(wf), fail_dec & real, ex))
    all_maps = jnp.concatenate([maps, sm, fm])
    all_valid = jnp.concatenate([valid, sv, fv])
    all_act = jnp.concatenate([acts, sa, fa])
    all_w = jnp.concatenate([jnp.where(real, wf, 0.0), sw, -fw])
    all_ex = jnp.concatenate([ex, se, fe])
    keys = jax.random.split(k_d, all_act.shape[0])

    def total(p):
        losses = jax.vmap(lambda m, v, a, ww, k, e: reinforce_loss(p, m, v, a, ww, k, policy_net,
                                                                   dropout, e))(
            all_maps, all_valid, all_act, all_w, keys, all_ex)
        return losses.sum()

    loss, grads = jax.value_and_grad(total)(ts.params)
    upd, opt_state = optimizer.update(grads, ts.opt_state, ts.params)
    params = optax.apply_updates(ts.params, upd)
    metrics = {"loss": loss, "success_rate": ro.success.mean(),
               "decisions": (ro.mask & real.reshape(B, T)).sum(),
               "grad_norm": optax.tree.norm(grads)}
    return PolicyTrainState(params, opt_state, replay, ts.step + 1, rng), metrics


def frame_iou_loss(pparams, maps, valid, t_iou, rng,
                   policy_net: policy.PolicyNet = policy.PolicyNet(), train: bool = True,
                   extra=None):
    """One decision's loss for the per-frame reward (extension): ``-sum_i pi_i * A_i``
    with ``A_i = IoU_i - mean_j IoU_j`` over the pool's valid templates.

    The rollout knows the box every template would have given, so the expected reward
    ``sum_i pi_i IoU_i`` of this frame's choice is exact (no sampling); its gradient moves
    pi towards the templates whose box overlaps the ground truth best. Zero when every
    template gives the same box, or where the ground truth is missing.
    """
    ok = valid & jnp.isfinite(t_iou)
    r = jnp.where(ok, jnp.nan_to_num(t_iou), 0.0)
    adv = jnp.where(ok, r - r.sum() / jnp.maximum(ok.sum(), 1), 0.0)
    lg = policy.logits(pparams, maps, policy_net, train, rng, extra)
    pi = policy.policy_probabilities(lg, valid, policy_net)
    return -(pi * jax.lax.stop_gradient(adv)).sum()


@functools.partial(jax.jit, static_argnames=("optimizer", "policy_net", "dropout",
                                             "replay_samples", "store"), donate_argnums=(0,))
def update_frame_iou(ts: PolicyTrainState, ro: Rollout, optimizer,
                     policy_net: policy.PolicyNet = policy.PolicyNet(), dropout: bool = True,
                     replay_samples: int = 0, store: bool = True):
    """Extension (``reward="iou"``): one Adagrad step on the sum of ``frame_iou_loss``
    over the batch's real decisions (more than one template, ground truth present), a sum
    like the paper's loss (a mean over ~1,000 decisions leaves gradients so small that
    Adagrad's initial accumulator of 0.1 all but stops the weights).

    Every decision already carries the reward of every action, so with
    ``replay_samples = 0`` the replay memories are neither read nor written. With
    ``replay_samples = k > 0`` (``iou_replay``), the batch's real decisions are stored
    (``store``: once per rollout, in the success or failure memory by their episode's
    outcome) and ``k`` past decisions drawn from each memory join the sum: a batch holds
    one sequence's episodes, and the drawn ones keep the other sequences in every step.
    The objective is exact per state, so old decisions need no importance weights.
    Returns ``(new_state, metrics)``."""
    rng, k_d, k_s, k_f = jax.random.split(ts.rng, 4)
    B, T = ro.actions.shape
    flat = lambda x: x.reshape((B * T,) + x.shape[2:])
    maps, valid, ex, tiou = flat(ro.maps), flat(ro.valid), flat(ro.extra), flat(ro.template_ious)
    real = flat(ro.mask) & (valid.sum(-1) > 1)
    replay = ts.replay
    if replay_samples > 0:
        # the draw comes before the batch is stored: past decisions only, as the episode
        # path does
        drawn = (memory_sample_frames(replay.success, k_s, replay_samples),
                 memory_sample_frames(replay.failure, k_f, replay_samples))
        if store:
            succ = flat(jnp.broadcast_to(ro.success[:, None], (B, T)))
            acts, zero = flat(ro.actions), jnp.zeros((B * T,), jnp.float32)
            replay = Replay(memory_add(replay.success, maps, valid, acts, zero, real & succ, ex, tiou),
                            memory_add(replay.failure, maps, valid, acts, zero, real & ~succ, ex, tiou))
        maps, valid, ex, tiou, real = jax.tree_util.tree_map(
            lambda *xs: jnp.concatenate(xs), (maps, valid, ex, tiou, real), *drawn)
    keys = jax.random.split(k_d, real.shape[0])

    def total(p):
        losses = jax.vmap(lambda m, v, r, k, e: frame_iou_loss(p, m, v, r, k, policy_net,
                                                               dropout, e))(maps, valid, tiou, keys, ex)
        return jnp.where(real, losses, 0.0).sum()

    loss, grads = jax.value_and_grad(total)(ts.params)
    upd, opt_state = optimizer.update(grads, ts.opt_state, ts.params)
    params = optax.apply_updates(ts.params, upd)
    metrics = {"loss": loss, "success_rate": ro.success.mean(), "decisions": real.sum(),
               "grad_norm": optax.tree.norm(grads)}
    return PolicyTrainState(params, opt_state, replay, ts.step + 1, rng), metrics


def init_train_state(rng, optimizer, pool: int, capacity_success: int = 5000,
                     capacity_failure: int = 5000, policy_net: policy.PolicyNet = policy.PolicyNet(),
                     params=None) -> PolicyTrainState:
    k_p, k_r = jax.random.split(rng)
    p = params if params is not None else policy.init_policy(k_p, policy_net)
    width = max(policy.N_EXTRA, policy_net.n_extra)     # the rollout's extra inputs
    return PolicyTrainState(p, optimizer.init(p), empty_replay(capacity_success, capacity_failure, pool, width),
                            jnp.zeros((), jnp.int32), k_r)
