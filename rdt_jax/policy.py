"""The policy network: one 31×31 prediction map -> a score in (0, 1) (SPEC.md).

conv 5×5/3, 4 → ReLU → maxpool 2 → conv 3×3/1, 8 → ReLU → fc 128 → fc 1 → sigmoid,
dropout keep 0.7 on the fc layers in training, every weight from N(0, variance 0.1)
(biases start at zero). The spec lists no nonlinearity between fc 128 and fc 1; we keep
it that way (``fc_relu=False``) and offer the ReLU as an option.

pi(a = i | s) = sigma_i / sum_j sigma_j over the valid templates of the pool.

Extension (off by default, ``PolicyNet(n_extra=3)``): the paper's net sees only the map,
so it cannot tell the initial template from a drifted one whose map looks as confident.
With ``n_extra > 0`` a few per-template scalars (``template_features``: is-initial flag,
age, IoU of its box with the initial template's box) are concatenated to the conv
features before fc 128. Measured against the paper's policy, never replacing it.

Extension (off by default, ``PolicyNet(softmax=True)``): pi = softmax of the logits instead
of the ratio of sigmoids. With the ratio, a saturated sigmoid (score near 1 for every
template) leaves pi near uniform and d log pi / d logit = 1 - sigma near zero; the softmax
keeps a gradient of (onehot - pi) however confident the scores are.

Extension (off by default, ``PolicyNet(peak_gain=g)``): the logit gets ``g · max(map)``
(``g`` a trained scalar starting at the given value) and the last layer starts at zero,
so an untrained policy ranks templates by their map's peak, as ``ml`` does, and training
learns where to depart from it. ``PolicyNet(init_gain=g)`` (needs ``n_extra``) does the
same with ``g ·`` the is-initial flag: an untrained policy is ``single``.

Ensembles (``PolicyNet(members=M)``): the parameters carry a leading axis of M trained
members (``weights.stack``), and the logit of a template is the mean of the members'
logits. For softmax members this is pi proportional to the geometric mean of their pi
(each member's logits may differ by a constant, which the softmax ignores). Built from
trained policies (seeds), not trained as one; meant to damp the seed-to-seed swing of short
REINFORCE runs, it takes the templates most members agree on (README, "Seeds, and their ensemble").
"""
from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

INIT_STD = 0.1 ** 0.5


class PolicyNet(nn.Module):
    """``(31, 31)`` map -> scalar logit (apply ``sigmoid`` for the score)."""

    keep_prob: float = 0.7
    fc_relu: bool = False
    n_extra: int = 0
    softmax: bool = False
    peak_gain: float = 0.0
    init_gain: float = 0.0
    members: int = 0        # > 0: an ensemble; params are stacked (see ``logits``)

    @nn.compact
    def __call__(self, m: jax.Array, train: bool = False, extra: jax.Array | None = None) -> jax.Array:
        init = nn.initializers.normal(INIT_STD)
        x = m[None, :, :, None]
        x = nn.relu(nn.Conv(4, (5, 5), strides=(3, 3), padding="SAME", kernel_init=init)(x))
        x = nn.max_pool(x, (2, 2), (2, 2))
        x = nn.relu(nn.Conv(8, (3, 3), padding="SAME", kernel_init=init)(x))
        x = x.reshape(-1)
        if self.n_extra:
            # the first n_extra columns: 1 and 2 read the is-initial flag and the age of
            # template_features' three
            e = jnp.zeros((self.n_extra,)) if extra is None else extra[:self.n_extra]
            x = jnp.concatenate([x, e.astype(x.dtype)])
        x = nn.Dropout(1.0 - self.keep_prob, deterministic=not train)(x)
        x = nn.Dense(128, kernel_init=init)(x)
        if self.fc_relu:
            x = nn.relu(x)
        x = nn.Dropout(1.0 - self.keep_prob, deterministic=not train)(x)
        if not (self.peak_gain or self.init_gain):
            return nn.Dense(1, kernel_init=init)(x)[0]
        out = nn.Dense(1, kernel_init=nn.initializers.zeros)(x)[0]
        if self.peak_gain:
            out = out + self.param("peak_gain", nn.initializers.constant(self.peak_gain), ()) * jnp.max(m)
        if self.init_gain:
            if not self.n_extra:
                raise ValueError("init_gain reads the is-initial flag: it needs n_extra >= 1")
            out = out + self.param("init_gain", nn.initializers.constant(self.init_gain), ()) * e[0]
        return out


N_EXTRA = 3
# the softmax's logit for an empty slot: exp(MASKED - max) is exactly 0 beside any valid
# slot, and a state with no valid slot (a replay draw from an empty memory, weighted 0)
# stays finite, where -inf would give NaN losses and NaN gradients.
MASKED = -1e9
N_EXTRA_RICH = 7


def template_features(valid: jax.Array, ages: jax.Array, boxes: jax.Array, interval: int) -> jax.Array:
    """``(N, 3)`` per-template scalars for the extended policy: slot 0 (the initial
    template) flag, age in update intervals capped at 10 and divided by 10 (so in [0, 1]:
    0.24 for age 120 at interval 50), and the IoU of the
    template's box with the initial template's box this frame (``boxes`` ``(N, 4)``)."""
    from rdt_jax.tracker import box_iou
    n = valid.shape[0]
    init = (jnp.arange(n) == 0).astype(jnp.float32)
    age = jnp.minimum(ages.astype(jnp.float32) / interval, 10.0) / 10.0
    agree = box_iou(boxes, boxes[0][None])
    return jnp.stack([init, age, agree], -1)


def rich_features(base: jax.Array, maps: jax.Array, boxes: jax.Array, valid: jax.Array,
                  prev: jax.Array | None = None) -> jax.Array:
    """``(N, 7)``: ``base`` (``template_features``, ``(N, 3)``) and three inputs that compare
    each template with the others, which a per-template net cannot derive from its own map:
    the log of its box's area over the initial template's box's (/ 2: a size ratio), its
    map's peak minus the initial template's peak, and its peak minus the pool's highest
    valid peak (0 for the ``ml`` choice); and one that compares it with the last frame: the
    IoU of its box with the previous frame's box ``prev`` (``(4,)``, 0 without one).
    ``maps`` ``(N, 31, 31)``, ``boxes`` ``(N, 4)`` cx, cy, w, h. Used by
    ``PolicyNet(n_extra=4..7)`` (its first ``n_extra`` columns)."""
    area = jnp.maximum(boxes[:, 2] * boxes[:, 3], 1e-6)
    size = 0.5 * jnp.log(area / area[0])
    peak = maps.reshape(maps.shape[0], -1).max(-1)
    top = jnp.max(jnp.where(valid, peak, -jnp.inf))
    from rdt_jax.tracker import box_iou
    near = box_iou(boxes, prev[None]) if prev is not None else jnp.zeros_like(size)
    rel = jnp.stack([size, peak - peak[0], jnp.where(valid, peak - top, 0.0), near], -1)
    rel = jnp.where(valid[:, None], jnp.nan_to_num(rel), 0.0)
    return jnp.concatenate([base, rel.astype(base.dtype)], -1)


def net_features(net: PolicyNet, base: jax.Array, maps: jax.Array, boxes: jax.Array,
                 valid: jax.Array, prev: jax.Array | None = None) -> jax.Array:
    """The per-template inputs ``net`` reads: ``base`` for up to 3 extras (the net reads its
    first ``net.n_extra`` columns), else the first ``net.n_extra`` columns of
    ``rich_features`` (the 7th needs ``prev``, the last frame's box)."""
    if net.n_extra <= N_EXTRA:
        return base
    if net.n_extra > N_EXTRA_RICH:
        raise ValueError(f"n_extra is at most {N_EXTRA_RICH}, got {net.n_extra}")
    if net.n_extra == N_EXTRA_RICH and prev is None:
        raise ValueError("n_extra=7 reads the last frame's box: give prev")
    return rich_features(base, maps, boxes, valid, prev)[:, :net.n_extra]


def init_policy(rng: jax.Array, net: PolicyNet = PolicyNet()):
    """Fresh parameters; for an ensemble (``net.members = M``) M members stacked on a
    leading axis."""
    if net.members:
        keys = jax.random.split(rng, net.members)
        return jax.vmap(lambda k: net.init(k, jnp.zeros((31, 31)))["params"])(keys)
    return net.init(rng, jnp.zeros((31, 31)))["params"]


def logits(params, maps: jax.Array, net: PolicyNet = PolicyNet(), train: bool = False,
           rng: jax.Array | None = None, extra: jax.Array | None = None) -> jax.Array:
    """Logits ``(N,)`` of a pool's maps ``(N, 31, 31)`` (``extra``: ``(N, F)``); for an
    ensemble the mean of its members' logits (members share ``rng``'s dropout draw)."""
    if net.members:
        return jax.vmap(lambda p: logits(p, maps, net.clone(members=0), train, rng, extra))(params).mean(0)
    if extra is None:
        extra = jnp.zeros((maps.shape[0], max(net.n_extra, 1)))
    if train and rng is not None:
        keys = jax.random.split(rng, maps.shape[0])
        logit = jax.vmap(lambda m, e, k: net.apply({"params": params}, m, True, e,
                                                   rngs={"dropout": k}))(maps, extra, keys)
    else:
        logit = jax.vmap(lambda m, e: net.apply({"params": params}, m, False, e))(maps, extra)
    return logit


def scores(params, maps: jax.Array, net: PolicyNet = PolicyNet(), train: bool = False,
           rng: jax.Array | None = None, extra: jax.Array | None = None) -> jax.Array:
    """Sigmoid scores ``(N,)`` of a pool's maps ``(N, 31, 31)`` (``extra``: ``(N, F)``)."""
    return jax.nn.sigmoid(logits(params, maps, net, train, rng, extra))


def probabilities(sc: jax.Array, valid: jax.Array) -> jax.Array:
    """pi = sigma_i / sum_j sigma_j over valid templates; ``(N,)``, zero where invalid."""
    s = jnp.where(valid, sc, 0.0)
    return s / jnp.maximum(s.sum(), 1e-12)


def policy_probabilities(logit: jax.Array, valid: jax.Array, net: PolicyNet = PolicyNet()) -> jax.Array:
    """pi over the valid templates from the logits: the paper's sigmoid ratio, or the
    softmax when ``net.softmax``; ``(N,)``, zero where invalid."""
    if net.softmax:
        return jax.nn.softmax(jnp.where(valid, logit, MASKED))
    return probabilities(jax.nn.sigmoid(logit), valid)


def log_prob(params, maps, valid, action, net: PolicyNet = PolicyNet(), train=False, rng=None,
             extra=None):
    """log pi(action | maps) for one decision."""
    lg = logits(params, maps, net, train, rng, extra)
    if net.softmax:
        return jax.nn.log_softmax(jnp.where(valid, lg, MASKED))[action]
    p = probabilities(jax.nn.sigmoid(lg), valid)
    return jnp.log(jnp.maximum(p[action], 1e-12))
