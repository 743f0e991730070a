"""Algorithm 1 as pure functions: ``init_state`` and a jit-compiled ``step``.

A ``TrackerState`` pytree is carried frame to frame; ``step(params, state, frame)``
returns the new state, the box and an ``info`` record. The matcher and the
``TrackerConfig`` are static (hashable) arguments, so one compiled step serves a whole
sequence (it recompiles only for a new frame size).
"""
from __future__ import annotations

import functools
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp

from rdt_jax import crops, policy
from rdt_jax.config import TrackerConfig
from rdt_jax.matchers.base import Matcher


class Params(NamedTuple):
    """Network parameters: the matcher's and the policy's (either may be empty)."""

    matcher: Any
    policy: Any


@flax.struct.dataclass
class TrackerState:
    """Everything the tracker carries between frames.

    pool: stacked template embeddings, leading axis N (pool size).
    crops: ``(N, T, T, 3)`` float32 template crops (for display and policy training).
    valid: ``(N,)`` bool, slots holding a template.
    ages: ``(N,)`` int32 frames since each template was added.
    box: ``(4,)`` float32 ``(cx, cy, w, h)`` in pixels.
    frame_index: () int32, index of the last frame tracked (0 = the initial frame).
    rng: PRNG key (``rand`` and ``sample`` modes).
    """

    pool: Any
    crops: jax.Array
    valid: jax.Array
    ages: jax.Array
    box: jax.Array
    frame_index: jax.Array
    rng: jax.Array


class StepInfo(NamedTuple):
    """What ``step`` reports each frame (all arrays)."""

    chosen: jax.Array    # () int32 template index used
    scores: jax.Array    # (N,) policy sigmoid scores (0 for empty slots)
    probs: jax.Array     # (N,) normalised scores pi
    peaks: jax.Array     # (N,) map maxima (the ml criterion)
    boxes: jax.Array     # (N, 4) the box each template would give (cx, cy, w, h)
    maps: jax.Array      # (N, 31, 31) the maps the policy saw
    valid: jax.Array     # (N,) bool
    extra: jax.Array     # (N, F) per-template features (F = 3, or n_extra > 3: policy.rich_features)


def effective_pool_size(cfg: TrackerConfig) -> int:
    """``single`` uses only the initial template, so its pool has one slot."""
    return 1 if cfg.variant == "single" else cfg.pool_size


def to_float_frame(frame: jax.Array) -> jax.Array:
    """uint8/float ``(H, W, 3)`` -> float32 in [0, 255] with NaN/inf replaced by 0."""
    f = frame.astype(jnp.float32)
    return jnp.clip(jnp.nan_to_num(f, nan=0.0, posinf=255.0, neginf=0.0), 0.0, 255.0)


def prepare_frame(frame: jax.Array) -> jax.Array:
    """The frame as ``init_state`` and ``step`` read it: a uint8 frame as it is, any other
    dtype through ``to_float_frame``.

    The frame is only ever read through ``crops.crop`` (which converts the pixels it
    gathers to float32, exactly) and ``crops.mean_colour``, so a uint8 frame gives the same
    crops as its float32 copy, and no float32 copy of the whole frame is made each step.
    """
    return frame if frame.dtype == jnp.uint8 else to_float_frame(frame)


def sanitize_box(box: jax.Array, prev: jax.Array, frame_hw, min_size: float) -> jax.Array:
    """Never NaN, never smaller than ``min_size``, always overlapping the frame.

    A non-finite box falls back to ``prev``. The centre is clipped into the frame and the
    size to ``[min_size, frame side]``.
    """
    h_img, w_img = frame_hw
    box = jnp.where(jnp.all(jnp.isfinite(box)), box, prev)
    w = jnp.clip(box[2], min_size, max(float(w_img), min_size))
    h = jnp.clip(box[3], min_size, max(float(h_img), min_size))
    cx = jnp.clip(box[0], 0.0, float(w_img))
    cy = jnp.clip(box[1], 0.0, float(h_img))
    return jnp.stack([cx, cy, w, h]).astype(jnp.float32)


def xywh_to_cxcywh(b):
    return jnp.stack([b[0] + b[2] / 2, b[1] + b[3] / 2, b[2], b[3]])


def cxcywh_to_xywh(b):
    return jnp.stack([b[..., 0] - b[..., 2] / 2, b[..., 1] - b[..., 3] / 2, b[..., 2], b[..., 3]], -1)


def box_iou(a: jax.Array, b: jax.Array) -> jax.Array:
    """IoU of centre-form boxes, broadcasting over leading axes."""
    ax0, ay0 = a[..., 0] - a[..., 2] / 2, a[..., 1] - a[..., 3] / 2
    bx0, by0 = b[..., 0] - b[..., 2] / 2, b[..., 1] - b[..., 3] / 2
    iw = jnp.maximum(0.0, jnp.minimum(ax0 + a[..., 2], bx0 + b[..., 2]) - jnp.maximum(ax0, bx0))
    ih = jnp.maximum(0.0, jnp.minimum(ay0 + a[..., 3], by0 + b[..., 3]) - jnp.maximum(ay0, by0))
    inter = iw * ih
    return inter / jnp.maximum(a[..., 2] * a[..., 3] + b[..., 2] * b[..., 3] - inter, 1e-12)


@functools.partial(jax.jit, static_argnames=("matcher", "cfg"))
def init_state(params: Params, frame: jax.Array, box_xywh: jax.Array, rng: jax.Array,
               matcher: Matcher, cfg: TrackerConfig) -> TrackerState:
    """State after the initial frame: the pool holds the initial template only."""
    f = prepare_frame(frame)
    box = xywh_to_cxcywh(jnp.asarray(box_xywh, jnp.float32))
    box = sanitize_box(box, box, f.shape[:2], cfg.min_size)
    fill = crops.padding_colour(f, matcher.template_windows(box))
    crop = matcher.crop_template(f, box, fill)
    emb = matcher.pool_embed(params.matcher, crop)
    n = effective_pool_size(cfg)
    pool = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), emb)
    return TrackerState(
        pool=pool,
        crops=jnp.broadcast_to(crop, (n,) + crop.shape),
        valid=jnp.arange(n) == 0,
        ages=jnp.zeros((n,), jnp.int32),
        box=box,
        frame_index=jnp.zeros((), jnp.int32),
        rng=rng,
    )


def select(cfg: TrackerConfig, out, sc, valid, rng, gt_box, p=None):
    """The template index for this frame, by variant (Algorithm 1, line 10); ``p``: pi
    for sampling (default: the sigmoid ratio of ``sc``)."""
    neg = jnp.float32(-jnp.inf)
    if cfg.variant == "rdt":
        if cfg.sample:
            p = policy.probabilities(sc, valid) if p is None else p
            return jax.random.choice(rng, p.shape[0], p=p)
        return jnp.argmax(jnp.where(valid, sc, neg))
    if cfg.variant == "ml":
        return jnp.argmax(jnp.where(valid, out.peaks, neg))
    if cfg.variant == "rand":
        logits = jnp.where(valid, 0.0, neg)
        return jax.random.categorical(rng, logits)
    if cfg.variant == "single":
        return jnp.zeros((), jnp.int32)
    if cfg.variant == "oracle":  # diagnostic only: uses the ground truth
        iou = box_iou(out.boxes, gt_box[None])
        return jnp.argmax(jnp.where(valid, iou, neg))
    raise ValueError(cfg.variant)


def add_template(state: TrackerState, emb, crop, cfg: TrackerConfig):
    """Put a new template in the first empty slot, else over the oldest replaceable one."""
    n = state.valid.shape[0]
    replaceable = jnp.ones((n,), bool).at[0].set(not cfg.keep_initial) if n > 1 else jnp.ones((n,), bool)
    age_key = jnp.where(replaceable, state.ages, -1)
    slot = jnp.where(jnp.any(~state.valid), jnp.argmax(~state.valid), jnp.argmax(age_key))
    pool = jax.tree_util.tree_map(lambda p, e: p.at[slot].set(e), state.pool, emb)
    return state.replace(pool=pool, crops=state.crops.at[slot].set(crop),
                         valid=state.valid.at[slot].set(True), ages=state.ages.at[slot].set(0))


def admit(params: Params, state: TrackerState, frame: jax.Array, box: jax.Array,
          fill: jax.Array, matcher: Matcher, cfg: TrackerConfig) -> TrackerState:
    """Cut a template at ``box`` (centre form) of the float ``frame`` and add it to the
    pool; its pool entry is made beside slot 0's (the initial template's), which a
    matcher may score it against (``Matcher.pool_embed``), and mixed with it by
    ``cfg.template_mix``."""
    crop = matcher.crop_template(frame, box, fill)
    first = jax.tree_util.tree_map(lambda x: x[0], state.pool)
    emb = matcher.pool_embed(params.matcher, crop, first)
    if cfg.template_mix > 0.0:
        w = jnp.float32(cfg.template_mix)
        emb = jax.tree_util.tree_map(lambda e, f0: (w * f0 + (1.0 - w) * e).astype(e.dtype), emb, first)
    return add_template(state, emb, crop, cfg)


def _track(params: Params, state: TrackerState, f: jax.Array, matcher: Matcher,
           cfg: TrackerConfig, gt_box, policy_net: policy.PolicyNet):
    """One frame of ``step`` before admission, on the prepared frame ``f``: the new state
    (no template admitted yet), the box (centre form), the ``StepInfo`` and the box a new
    template would be cut at (``TrackerConfig.admit_from``)."""
    fill = crops.padding_colour(f, matcher.crop_windows(state.box, cfg))
    rng, k_sel = jax.random.split(state.rng)
    out = matcher.evaluate_pool(params.matcher, f, state.box, state.pool, fill, cfg)
    extra = policy.template_features(state.valid, state.ages, out.boxes, cfg.interval)
    extra = policy.net_features(policy_net, extra, out.maps, out.boxes, state.valid, state.box)
    if params.policy is not None and cfg.variant == "rdt":
        lg = policy.logits(params.policy, out.maps, policy_net, extra=extra)
        sc = jax.nn.sigmoid(lg)
        pi = policy.policy_probabilities(lg, state.valid, policy_net)
    else:
        sc = out.peaks
        pi = None
    sc = jnp.where(state.valid, sc, 0.0)
    if pi is None:
        pi = policy.probabilities(sc, state.valid)
    gt = xywh_to_cxcywh(jnp.asarray(gt_box, jnp.float32)) if gt_box is not None else state.box
    a = select(cfg, out, sc, state.valid, k_sel, gt, pi).astype(jnp.int32)
    box = out.boxes[a]
    if cfg.scale_from == "initial":
        box = box.at[2:].set(out.boxes[0, 2:])
    elif cfg.scale_from == "blend":
        box = box.at[2:].set(jnp.sqrt(jnp.abs(box[2:] * out.boxes[0, 2:])))
    box = sanitize_box(box, state.box, f.shape[:2], cfg.min_size)
    new = state.replace(box=box, frame_index=state.frame_index + 1, ages=state.ages + 1, rng=rng)
    at = box if cfg.admit_from == "box" else sanitize_box(out.boxes[0], box, f.shape[:2], cfg.min_size)
    info = StepInfo(a, sc, pi, out.peaks, out.boxes,
                    out.maps, state.valid, extra)
    return new, box, info, at


def _admit_at(params: Params, state: TrackerState, f: jax.Array, at: jax.Array,
              matcher: Matcher, cfg: TrackerConfig) -> TrackerState:
    """``admit`` a template cut at ``at``, with the padding colour its window needs."""
    fill_at = crops.padding_colour(f, matcher.template_windows(at))
    return admit(params, state, f, at, fill_at, matcher, cfg)


@functools.partial(jax.jit, static_argnames=("matcher", "cfg", "policy_net"))
def step(params: Params, state: TrackerState, frame: jax.Array, matcher: Matcher,
         cfg: TrackerConfig, gt_box: jax.Array | None = None,
         policy_net: policy.PolicyNet = policy.PolicyNet()):
    """Track one frame. Returns ``(state, box_xywh (4,), StepInfo)``.

    ``gt_box`` (``(x, y, w, h)``) is read only by the ``oracle`` variant.
    """
    f = prepare_frame(frame)
    new, box, info, at = _track(params, state, f, matcher, cfg, gt_box, policy_net)
    if effective_pool_size(cfg) > 1:
        new = jax.lax.cond(new.frame_index % cfg.interval == 0,
                           lambda s: _admit_at(params, s, f, at, matcher, cfg), lambda s: s, new)
    return new, cxcywh_to_xywh(box), info


@functools.partial(jax.jit, static_argnames=("matcher", "cfg"))
def init_states(params: Params, frame: jax.Array, boxes_xywh: jax.Array, rng: jax.Array,
                matcher: Matcher, cfg: TrackerConfig) -> TrackerState:
    """``init_state`` for ``M`` targets of one frame (``boxes_xywh``: ``(M, 4)``), vmapped:
    every leaf gains a leading axis ``M``. Every target starts from the same ``rng``, so
    each one's boxes are those ``init_state`` and ``step`` give it alone."""
    return jax.vmap(lambda b: init_state(params, frame, b, rng, matcher, cfg))(boxes_xywh)


BATCH_MODES = ("vmap", "map")


def batch_mode(mode: str = "auto") -> str:
    """How a step over several targets or episodes is batched: ``"vmap"`` (one batched
    program) or ``"map"`` (``lax.map``: the unbatched step, one target after another,
    inside one compiled call). ``"auto"``: ``"map"`` on a CPU, where it measured faster
    (rollouts and ``step_many``), ``"vmap"`` on an accelerator (not measured on one);
    any other value is checked and returned."""
    if mode == "auto":
        return "map" if jax.default_backend() == "cpu" else "vmap"
    if mode not in BATCH_MODES:
        raise ValueError(f"unknown batch mode {mode!r}; choose from auto, {', '.join(BATCH_MODES)}")
    return mode


@functools.partial(jax.jit, static_argnames=("matcher", "cfg", "policy_net", "mode"))
def step_many(params: Params, states: TrackerState, frame: jax.Array, matcher: Matcher,
              cfg: TrackerConfig, gt_boxes: jax.Array | None = None,
              policy_net: policy.PolicyNet = policy.PolicyNet(), mode: str = "map"):
    """``step`` for ``M`` targets of one frame (``states`` from ``init_states``). Returns
    ``(states, boxes_xywh (M, 4), StepInfo)`` with a leading axis ``M`` on every array;
    ``gt_boxes`` (``(M, 4)``) only for ``oracle``.

    ``mode`` (``batch_mode``): ``"map"`` runs ``step``'s computation for one target after
    another inside this call, ``"vmap"`` batches the targets. A target's boxes are
    ``step``'s up to float rounding (XLA compiles the step differently inside the batch:
    ncc's and xcorr_nano's boxes are identical, nanotrack's differ by about 1e-4 px after
    the first updates). Each target admits a template every ``K`` of its own frames
    (targets added later count from their own first frame). Under ``"map"`` each
    target's admission is its own ``lax.cond``; under ``"vmap"``, where a per-target
    ``lax.cond`` would cut and embed a template at every frame, one ``lax.cond`` runs
    the admission for all targets when any is due and keeps it for those that are (so
    targets added at different frames cost an admission for every target on each frame
    one of them is due; after one ``init`` they are all due together).
    """
    if mode not in BATCH_MODES:
        raise ValueError(f"unknown batch mode {mode!r}; choose from {', '.join(BATCH_MODES)}")
    f = prepare_frame(frame)
    over = jax.vmap if mode == "vmap" else (lambda fn: lambda *xs: jax.lax.map(lambda x: fn(*x), xs))
    if gt_boxes is None:
        new, box, info, at = over(lambda s: _track(params, s, f, matcher, cfg, None, policy_net))(states)
    else:
        new, box, info, at = over(lambda s, g: _track(params, s, f, matcher, cfg, g, policy_net))(
            states, gt_boxes)
    if effective_pool_size(cfg) > 1:
        def admit_one(s, b):
            return _admit_at(params, s, f, b, matcher, cfg)

        if mode == "map":      # one target after another: each condition is a real branch
            new = over(lambda s, b: jax.lax.cond(s.frame_index % cfg.interval == 0,
                                                 admit_one, lambda s, b: s, s, b))(new, at)
        else:
            due = new.frame_index % cfg.interval == 0

            def admit_due(s):
                a = jax.vmap(admit_one)(s, at)
                return jax.tree_util.tree_map(
                    lambda x, y: jnp.where(due.reshape(due.shape + (1,) * (x.ndim - 1)), x, y), a, s)

            new = jax.lax.cond(jnp.any(due), admit_due, lambda s: s, new)
    return new, cxcywh_to_xywh(box), info
