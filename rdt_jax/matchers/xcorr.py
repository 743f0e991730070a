"""Fully convolutional Siamese matcher: shared conv features, cross-correlated.

Not the paper's network (that is ``ycnn``): a SiamFC-style alternative with ~24 k
parameters that sees the template with context and generalises from little data, where
the paper's 13.8 M-parameter fully connected head memorises (SPEC.md, "Measured so far").

Geometry (same pixel scale on both sides, 32 px per target side):
  template: the box enlarged by 50 % (``template_context=0.5``) -> 48×48;
  search:   3 × the box (``search_factor=3``) -> 96×96.
Features (shared, SAME padding, total stride 4): template 12×12×C, search 24×24×C. The
"valid" correlation has 13×13 offsets, from -24 to +24 search pixels around the crop
centre, i.e. the middle half of the crop (``map_span=0.5``). The 13×13 logits are
resampled to 31×31 with corner-aligned bilinear weights (so cell 0 and cell 30 sit exactly
on the span's edges, as ``Matcher.peak_offset`` assumes), then ``sigmoid``.

Correlation is one GEMM over channels followed by an explicit shift-and-sum (see
``correlate``); it vmaps into plain batched contractions. A per-pair convolution with the
template as the kernel (or a grouped convolution) is 10-100× slower on CPU.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from rdt_jax.matchers.base import Matcher

STRIDE = 4


class Features(nn.Module):
    """Shared branch ``(S, S, 3)`` in [0, 255] -> ``(S/4, S/4, channels[-1])`` features."""

    channels: Tuple[int, ...] = (16, 32, 32, 32)

    @nn.compact
    def __call__(self, x):
        c1, c2, c3, c4 = self.channels
        x = x[None] / 255.0 - 0.5
        x = nn.relu(nn.Conv(c1, (5, 5), strides=(2, 2), padding="SAME", name="conv1")(x))
        x = nn.max_pool(x, (2, 2), (2, 2))
        x = nn.relu(nn.Conv(c2, (3, 3), padding="SAME", name="conv2")(x))
        x = nn.relu(nn.Conv(c3, (3, 3), padding="SAME", name="conv3")(x))
        x = nn.Conv(c4, (3, 3), padding="SAME", name="conv4")(x)   # linear: signed features
        return x[0]


def _shift_sum(t: jax.Array, s: jax.Array) -> jax.Array:
    # channel contraction as one GEMM: g[p, q, i, j] = <s[p, q], t[i, j]>
    h, w, c = t.shape
    H, W, _ = s.shape
    oy, ox = H - h + 1, W - w + 1
    g = (s.reshape(H * W, c) @ t.reshape(h * w, c).T).reshape(H, W, h, w)
    # then shift-and-sum the diagonals: out[y, x] = sum_{i, j} g[y + i, x + j, i, j]
    rows = sum(g[i:i + oy, :, i, :] for i in range(h))          # (oy, W, w)
    return sum(rows[:, j:j + ox, j] for j in range(w))


def _fft_correlate(t: jax.Array, s: jax.Array) -> jax.Array:
    # the same valid correlation through FFTs (no wrap-around: only valid offsets kept)
    h, w, _ = t.shape
    H, W, _ = s.shape
    spec = (jnp.fft.rfft2(s, axes=(0, 1)) * jnp.conj(jnp.fft.rfft2(t, s=(H, W), axes=(0, 1))))
    return jnp.fft.irfft2(spec.sum(-1), s=(H, W))[: H - h + 1, : W - w + 1]


@jax.custom_vjp
def correlate(t: jax.Array, s: jax.Array) -> jax.Array:
    """Valid cross-correlation of one template with one search feature map.

    Args:
      t: ``(h, w, C)`` template features.
      s: ``(H, W, C)`` search features, ``H >= h``, ``W >= w``.

    Returns:
      ``(H - h + 1, W - w + 1)``: ``out[y, x] = sum_{i, j, c} t[i, j, c] s[y + i, x + j, c]``.

    Forward: a GEMM over channels, then shift-and-sum (7 ms for 64 pairs on 2 cores).
    Backward: the FFT form's gradient (82 ms for 64 pairs, against 180 ms for autodiff of
    the shift-and-sum, whose slice transposes are pad-and-add chains).
    """
    return _shift_sum(t, s)


def _corr_fwd(t, s):
    return _shift_sum(t, s), (t, s)


def _corr_bwd(res, g):
    t, s = res
    return jax.vjp(_fft_correlate, t, s)[1](g)


correlate.defvjp(_corr_fwd, _corr_bwd)


def resize_matrix(n_in: int, n_out: int) -> np.ndarray:
    """``(n_out, n_in)`` corner-aligned linear interpolation weights (rows sum to 1)."""
    pos = np.linspace(0.0, n_in - 1.0, n_out)
    lo = np.clip(np.floor(pos).astype(int), 0, n_in - 2)
    f = pos - lo
    m = np.zeros((n_out, n_in), np.float32)
    m[np.arange(n_out), lo] = 1.0 - f
    m[np.arange(n_out), lo + 1] = f
    return m


@dataclasses.dataclass(frozen=True)
class XCorrMatcher(Matcher):
    """Cross-correlation matcher. Map logits = ``gain · corr / (h·w·C) + bias``, resampled.

    Attributes (beyond ``Matcher``'s):
      channels: conv widths of the shared branch (the last is the feature depth C).
      dropout_rate: feature dropout in training (rate 0.2 = keep 0.8, as SPEC.md).
    """

    name: str = "xcorr"
    template_size: int = 48
    search_size: int = 96
    map_size: int = 31
    template_context: float = 0.5
    search_factor: float = 3.0
    map_span: float = 0.5
    learned: bool = True
    channels: Tuple[int, ...] = (16, 32, 32, 32)
    dropout_rate: float = 0.2

    def __post_init__(self):
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        if self.template_size % self.stride or self.search_size % self.stride:
            raise ValueError(f"template_size and search_size must be multiples of {self.stride}")
        if self.search_size <= self.template_size:
            raise ValueError("search_size must exceed template_size")
        # the span the valid correlation covers follows from the sizes; keep them consistent
        span = (self.search_size - self.template_size) / self.search_size
        if abs(span - self.map_span) > 1e-6:
            raise ValueError(f"map_span must be (search - template) / search = {span:g}")
        ctx_scale = self.template_size / (1.0 + self.template_context)
        if abs(ctx_scale - self.search_size / self.search_factor) > 1e-6:
            raise ValueError("template and search crops must share one pixel scale: "
                             "template_size / (1 + template_context) == search_size / search_factor")

    @property
    def stride(self) -> int:
        """Search-crop pixels per feature cell."""
        return STRIDE

    @property
    def module(self) -> Features:
        return Features(self.channels)

    @property
    def corr_size(self) -> int:
        """Side of the raw correlation map (cells)."""
        return (self.search_size - self.template_size) // self.stride + 1

    def init_params(self, rng):
        x = jnp.zeros((self.search_size, self.search_size, 3))
        feats = self.module.init(rng, x)["params"]
        # start near the Gaussian target's mean (~1.5 % of cells): sigmoid(-4) = 0.018
        return {"features": feats, "gain": jnp.asarray(10.0, jnp.float32),
                "bias": jnp.asarray(-4.0, jnp.float32)}

    def _raw_features(self, params, x):
        """The shared branch without dropout."""
        return self.module.apply({"params": params["features"]}, x)

    def _features(self, params, x, train, rng):
        f = self._raw_features(params, x)
        if train and rng is not None and self.dropout_rate > 0:
            keep = 1.0 - self.dropout_rate
            mask = jax.random.bernoulli(rng, keep, f.shape)
            f = jnp.where(mask, f / keep, 0.0)
        return f

    def embed_template(self, params, template, train=False, rng=None):
        """``(T, T, 3)`` -> ``(T/stride, T/stride, C)`` features."""
        return self._features(params, template, train, rng)

    def embed_search(self, params, search, train=False, rng=None):
        """``(S, S, 3)`` -> ``(S/stride, S/stride, C)`` features."""
        return self._features(params, search, train, rng)

    def logits(self, params, t_emb, s_emb, train=False, rng=None):
        """``(31, 31)`` pre-sigmoid map."""
        h, w, c = t_emb.shape
        corr = correlate(t_emb, s_emb) / float(h * w * c)
        return self._resample(params["gain"] * corr + params["bias"])

    def _resample(self, z):
        """Raw ``(k, k)`` correlation logits -> ``(map_size, map_size)``, corner-aligned."""
        m = jnp.asarray(resize_matrix(z.shape[0], self.map_size))
        return m @ z @ m.T

    def head(self, params, t_emb, s_emb, train=False, rng=None):
        return jax.nn.sigmoid(self.logits(params, t_emb, s_emb, train, rng))


@functools.lru_cache(maxsize=1)
def _nano_backbone():
    """The shipped NanoTrack v2 backbone parameters (loaded once, as host constants, so
    a first call from inside a jit trace caches arrays and not tracers)."""
    from rdt_jax.matchers.nanotrack import load_nanotrack_params
    with jax.ensure_compile_time_eval():
        bb = load_nanotrack_params()["backbone"]
    return jax.tree_util.tree_map(np.asarray, bb)


class Adjust(nn.Module):
    """Trainable 1×1 layers on frozen backbone features: ``(h, w, 48) -> (h, w, C)``."""

    channels: Tuple[int, ...] = (96, 64)

    @nn.compact
    def __call__(self, x):
        for i, c in enumerate(self.channels):
            x = nn.Dense(c, name=f"adjust{i + 1}")(x)
            if i + 1 < len(self.channels):
                x = nn.relu(x)
        return x                                     # linear last: signed features


def dw_correlate(t: jax.Array, s: jax.Array) -> jax.Array:
    """Channel-wise (depthwise) valid correlation: ``(h, w, C)``, ``(H, W, C)`` ->
    ``(H - h + 1, W - w + 1, C)``, ``out[y, x, c] = sum_{i, j} t[i, j, c] s[y + i, x + j, c]``
    (``correlate`` is its sum over ``c``)."""
    h, w, _ = t.shape
    H, W, _ = s.shape
    oy, ox = H - h + 1, W - w + 1
    return sum(t[i, j] * s[i:i + oy, j:j + ox] for i in range(h) for j in range(w))


class DWHead(nn.Module):
    """1×1 tower on the depthwise correlation: ``(oy, ox, C) -> (oy, ox)`` logits."""

    hidden: int = 64

    @nn.compact
    def __call__(self, d):
        x = nn.relu(nn.Dense(self.hidden, name="dw1")(d))
        # start near the Gaussian target's mean (~1.5 % of cells): sigmoid(-4) = 0.018
        return nn.Dense(1, name="dw2", kernel_init=nn.initializers.normal(1e-3),
                        bias_init=nn.initializers.constant(-4.0))(x)[..., 0]


class QualityHead(nn.Module):
    """A template's own score, added to every logit of its map: ``(h, w, C) -> ()``.

    It sees the template's features alone (per cell C -> ``reduce``, flattened, -> ``hidden``
    -> 1), so it can learn whether the crop is centred on the object (a template cut from
    a drifted box is not). A constant over the map, it moves the peak's height and never
    its position; it starts at exactly 0 (zero-initialised last layer)."""

    reduce: int = 8
    hidden: int = 32

    @nn.compact
    def __call__(self, t):
        x = nn.relu(nn.Dense(self.reduce, name="q1")(t)).reshape(-1)
        x = nn.relu(nn.Dense(self.hidden, name="q2")(x))
        return nn.Dense(1, name="q3", kernel_init=nn.initializers.zeros)(x)[0]


class RefQualityHead(nn.Module):
    """A template's score against the pool's initial template, added to every logit of its
    map: ``(h, w, C), (h, w, C) -> ()``.

    Per cell it sees both templates' features and their product (C·3 -> ``reduce``), so the
    flattened layer can tell a crop of the same object cut off-centre (the features agree
    at shifted cells) from a well-cut one, which a template-only score cannot. Zero-
    initialised last layer: it starts as a matcher without it."""

    reduce: int = 16
    hidden: int = 32

    @nn.compact
    def __call__(self, t, r):
        x = jnp.concatenate([t, r, t * r], axis=-1)
        x = nn.relu(nn.Dense(self.reduce, name="r1")(x)).reshape(-1)
        x = nn.relu(nn.Dense(self.hidden, name="r2")(x))
        return nn.Dense(1, name="r3", kernel_init=nn.initializers.zeros)(x)[0]


@dataclasses.dataclass(frozen=True)
class XCorrNanoMatcher(XCorrMatcher):
    """The correlation matcher on NanoTrack v2's pretrained backbone (frozen).

    Transfer, not training from scratch: the features are NanoTrack v2's MobileNetV3
    backbone (ported, Apache-2.0, trained on large tracking datasets), kept frozen; only
    the 1×1 ``Adjust`` layers and the map's gain and bias are trained here, with the same
    pairs, loss and trainer as ``xcorr``. It measures how much of ``xcorr``'s gap to the
    peers is the features (i.e. the training data) rather than the correlation head.

    Geometry: template = the box enlarged by 100 % (``template_context=1``) -> 128×128,
    search = 4 × the box -> 256×256 (64 px per target side, NanoTrack's own scale);
    stride 16 -> 8×8 and 16×16 features, 9×9 valid offsets over the middle half of the
    search crop, resampled to 31×31 as in ``xcorr``.

    ``head_kind="dw"`` (option): instead of one correlation summed over channels, a depthwise
    correlation (9×9×C) read by a trained 1×1 tower (``DWHead``, C -> ``dw_hidden`` ->
    1), so the head can weigh and combine channels the way SiamRPN++-style heads do.

    ``quality=True`` (option): adds ``QualityHead``'s score of the template to its map's
    logits, trained on misaligned templates (``PairOptions.p_misalign``) so that the peak
    height, which ``ml`` compares across templates, says how well the template is centred.

    ``ref_quality=True`` (option): adds ``RefQualityHead``'s score of each pool template
    against the pool's initial template (``pool_embed``; pool entries are then
    ``{"feat", "bias"}``), trained on reference pairs (``PairOptions.with_ref``).
    """

    name: str = "xcorr_nano"
    template_size: int = 128
    search_size: int = 256
    template_context: float = 1.0
    search_factor: float = 4.0
    map_span: float = 0.5
    channels: Tuple[int, ...] = (96, 64)
    head_kind: str = "xcorr"
    dw_hidden: int = 64
    quality: bool = False
    ref_quality: bool = False

    def __post_init__(self):
        super().__post_init__()
        if self.head_kind not in ("xcorr", "dw"):
            raise ValueError(f"head_kind must be 'xcorr' or 'dw', not {self.head_kind!r}")

    @property
    def stride(self) -> int:
        return 16

    @property
    def module(self) -> Adjust:
        return Adjust(self.channels)

    def init_params(self, rng):
        backbone = _nano_backbone()
        k_a, k_h = jax.random.split(rng)
        adjust = self.module.init(k_a, jnp.zeros((1, 1, 48)))["params"]
        if self.head_kind == "dw":
            head = DWHead(self.dw_hidden).init(k_h, jnp.zeros((1, 1, self.channels[-1])))["params"]
            out = {"backbone": backbone, "features": adjust, "head": head}
        else:
            out = {"backbone": backbone, "features": adjust, "gain": jnp.asarray(10.0, jnp.float32),
                   "bias": jnp.asarray(-4.0, jnp.float32)}
        if self.quality:
            k_t = self.template_size // self.stride
            out["quality"] = QualityHead().init(
                jax.random.fold_in(k_h, 1), jnp.zeros((k_t, k_t, self.channels[-1])))["params"]
        if self.ref_quality:
            k_t = self.template_size // self.stride
            z = jnp.zeros((k_t, k_t, self.channels[-1]))
            out["ref_quality"] = RefQualityHead().init(jax.random.fold_in(k_h, 2), z, z)["params"]
        return out

    def pool_embed(self, params, template, ref=None, train=False, rng=None):
        """``ref_quality``: ``{"feat": features, "bias": score against ref}`` (``ref``: the
        initial template's pool entry; None: scored against itself)."""
        t = self.embed_template(params, template, train=train, rng=rng)
        if not self.ref_quality:
            return t
        r = t if ref is None else ref["feat"]
        bias = RefQualityHead().apply({"params": params["ref_quality"]}, t, r)
        return {"feat": t, "bias": bias}

    def logits(self, params, t_emb, s_emb, train=False, rng=None):
        """``(31, 31)`` pre-sigmoid map (``head_kind="dw"``: the depthwise tower's), plus
        the template's quality score when ``quality``, and a pool entry's ``bias``."""
        bias = 0.0
        if isinstance(t_emb, dict):
            t_emb, bias = t_emb["feat"], t_emb["bias"]
        if self.head_kind == "xcorr":
            z = super().logits(params, t_emb, s_emb, train, rng)
        else:
            h, w, _ = t_emb.shape
            d = dw_correlate(t_emb, s_emb) / float(h * w)
            z = self._resample(DWHead(self.dw_hidden).apply({"params": params["head"]}, d))
        if self.quality:
            z = z + QualityHead().apply({"params": params["quality"]}, t_emb)
        return z + bias

    def export_params(self, params):
        """What a weights file stores: the trained layers only (the backbone is the shipped
        NanoTrack v2 file's, read back by ``_raw_features`` when a params tree lacks it)."""
        return {k: v for k, v in params.items() if k != "backbone"}

    def _raw_features(self, params, x):
        from rdt_jax.matchers.nanotrack import NanoTrackMatcher
        bb = params["backbone"] if "backbone" in params else _nano_backbone()
        bb = jax.lax.stop_gradient(bb)                           # frozen
        f = NanoTrackMatcher().backbone({"backbone": bb}, x)
        return self.module.apply({"params": params["features"]}, f)
