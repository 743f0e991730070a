"""NanoTrack v2 (HonglinChu, Apache-2.0) ported to Flax: a pretrained matcher plug-in.

The network is the pair of ONNX files OpenCV's ``cv2.TrackerNano`` loads, converted by
``experiments/convert_nanotrack.py`` into ``rdt_jax/weights/nanotrack_v2.npz`` (see
``rdt_jax/LICENSES/NOTICE``). This module reads only that npz (numpy), never ONNX.

Backbone (MobileNetV3-small, cut after stage 8, total stride 16, batchnorm already
folded into the conv biases in the ONNX export):
  stem conv 3×3/2, 16, hard-swish, then eight inverted-residual blocks (``BACKBONE``):
  [1×1 expand → act] → depthwise k×k/s → [squeeze-excite] → act → 1×1 project [+ skip].
  127×127 template -> (8, 8, 48); 255×255 search -> (16, 16, 48).
Head (two branches, ``cls`` and ``reg``, same layout, separate weights; axis 0 of every
stacked head parameter is the branch):
  1×1 conv on the template (8×8 -> 64 kernels of 48) and on the search features;
  pixel-wise correlation: channel p of the (16, 16, 64) map is the dot product of the
  search feature with template position p (one matmul); channel attention (GAP → 1×1 →
  ReLU → 1×1 → sigmoid, multiply); tower of 6 × (depthwise 3×3 → 1×1 → ReLU6), width 96;
  cls: 1×1 -> 2 logits (softmax, foreground = channel 1);
  reg: 1×1 -> 4, exp -> (l, t, r, b) distances in search-crop pixels.

Split: backbone + template 1×1 convs once per template (``embed_template``); backbone +
search 1×1 convs once per frame (``embed_search``); ``head`` is the correlation, the
attention and the towers, per template/search pair.

CPU notes (XLA:CPU, 2 cores): grouped convolutions (``feature_group_count``) run 10-40×
slower than a sum of k² shifted slices, so depthwise convs are written that way; 1×1
convs are matmuls; the 3-channel stride-2 stem is a space-to-depth matmul; the pool's
templates go through the head as one native batch; by default the towers' 1×1 convs
take bfloat16 inputs (``NanoTrackMatcher.head_dtype``; "float32" is the exact port).

Localisation (``evaluate_pool``) follows NanoTrack's Python tracker (``nano_tracker.py``):
one search crop per frame, then per template a scale/ratio penalty, a cosine window
and a damped size update. OpenCV's C++ port differs in a few places (see
``NanoTrackMatcher``); ``NanoTrackMatcher.opencv()`` reproduces ``cv2.TrackerNano``.
"""
from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path
from typing import Any, Dict, NamedTuple, Optional, Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from rdt_jax.matchers.base import Matcher, PoolOut

Array = jax.Array
FORMAT = "rdt_jax.nanotrack/1"
WEIGHTS_FILE = "nanotrack_v2.npz"


# ---------------------------------------------------------------------------------
# architecture (the converter derives the same tuples from the ONNX graph and stores
# them in the npz; loading checks they match)
# ---------------------------------------------------------------------------------
class Block(NamedTuple):
    """One inverted-residual block of the backbone."""

    kernel: int          # depthwise kernel side
    expand: int          # channels of the 1×1 expansion (0: no expansion conv)
    out: int             # channels after the 1×1 projection
    stride: int          # depthwise stride
    act: str             # "relu" | "hswish"
    se: int              # squeeze-excite hidden width (0: no SE)
    se_after_act: bool   # SE on the activated depthwise output (block 1) or before it
    residual: bool       # add the block input to its output


STEM = 16  # stem conv 3×3/2, 3 -> 16, hard-swish
BACKBONE: Tuple[Block, ...] = (
    Block(3, 0, 16, 2, "relu", 8, True, False),
    Block(3, 72, 24, 2, "relu", 0, False, False),
    Block(3, 88, 24, 1, "relu", 0, False, True),
    Block(5, 96, 40, 2, "hswish", 24, False, False),
    Block(5, 240, 40, 1, "hswish", 64, False, True),
    Block(5, 240, 40, 1, "hswish", 64, False, True),
    Block(5, 120, 48, 1, "hswish", 32, False, False),
    Block(5, 144, 48, 1, "hswish", 40, False, True),
)


class HeadSpec(NamedTuple):
    channels: int = 48        # backbone / correlation feature channels
    kernel_side: int = 8      # template feature side (127 px / 16)
    width: int = 96           # tower width
    depth: int = 6            # tower layers (depthwise 3×3 + 1×1 + ReLU6 each)


HEAD = HeadSpec()


def arch_config() -> Dict[str, Any]:
    """The architecture as plain JSON-able data (what the npz must store)."""
    return {"format": FORMAT, "stem": STEM,
            "backbone": [list(b) for b in BACKBONE], "head": list(HEAD)}


# ---------------------------------------------------------------------------------
# Flax modules (unbatched NHWC: (H, W, C); vmap for batches)
# ---------------------------------------------------------------------------------
def hard_swish(x):
    return x * jnp.clip(x + 3.0, 0.0, 6.0) * (1.0 / 6.0)


def hard_sigmoid(x):
    # ONNX HardSigmoid(alpha=1/6, beta=0.5), as exported from torch's hard-sigmoid
    return jnp.clip(x * (1.0 / 6.0) + 0.5, 0.0, 1.0)


_ACTS = {"relu": nn.relu, "hswish": hard_swish}


def depthwise_conv(x, kernel, stride: int):
    """Depthwise k×k conv, zero padding k//2, of ``(..., H, W, C)`` by ``kernel (k, k, 1, C)``.

    ``kernel`` may carry leading axes ``(..., k, k, 1, C)`` that broadcast against the
    leading axes of ``x`` (one kernel per branch).

    A sum of k² strided slices times per-channel weights, which XLA fuses into one loop:
    on CPU this is 10-40× faster than ``lax.conv_general_dilated`` with
    ``feature_group_count=C`` (3-4 ms per layer here), and exact to float rounding.
    """
    k = kernel.shape[-4]
    p = k // 2
    h, w = x.shape[-3], x.shape[-2]
    pad = [(0, 0)] * (x.ndim - 3) + [(p, p), (p, p), (0, 0)]
    xp = jnp.pad(x, pad)
    ho, wo = (h + 2 * p - k) // stride + 1, (w + 2 * p - k) // stride + 1
    out = None
    for i in range(k):
        for j in range(k):
            sl = xp[..., i: i + (ho - 1) * stride + 1: stride,
                    j: j + (wo - 1) * stride + 1: stride, :]
            wt = kernel[..., i, j, 0, :]
            term = sl * wt.reshape(wt.shape[:-1] + (1, 1, wt.shape[-1]))
            out = term if out is None else out + term
    return out


class DepthwiseConv(nn.Module):
    """Depthwise conv with ``nn.Conv``'s parameter layout (kernel ``(k, k, 1, C)``)."""

    kernel_size: int
    stride: int = 1
    use_bias: bool = True

    @nn.compact
    def __call__(self, x):
        c = x.shape[-1]
        k = self.param("kernel", nn.initializers.lecun_normal(),
                       (self.kernel_size, self.kernel_size, 1, c))
        y = depthwise_conv(x, k, self.stride)
        if self.use_bias:
            y = y + self.param("bias", nn.initializers.zeros, (c,))
        return y


def _depthwise(x, kernel: int, stride: int, use_bias: bool, name: str):
    return DepthwiseConv(kernel, stride, use_bias, name=name)(x)


class SqueezeExcite(nn.Module):
    """Global average pool → fc → ReLU → fc → hard-sigmoid, scaling the channels."""

    hidden: int

    @nn.compact
    def __call__(self, x):
        s = x.mean((-3, -2))
        s = nn.relu(nn.Dense(self.hidden, name="fc1")(s))
        s = hard_sigmoid(nn.Dense(x.shape[-1], name="fc2")(s))
        return x * s[..., None, None, :]


class InvertedResidual(nn.Module):
    spec: Block

    @nn.compact
    def __call__(self, x):
        b = self.spec
        act = _ACTS[b.act]
        y = x
        if b.expand:
            # 1×1 convs as Dense: a plain matmul, cheaper than a conv on CPU
            y = act(nn.Dense(b.expand, name="expand")(y))
        y = _depthwise(y, b.kernel, b.stride, True, "dw")
        if b.se and not b.se_after_act:
            y = SqueezeExcite(b.se, name="se")(y)
        y = act(y)
        if b.se and b.se_after_act:
            y = SqueezeExcite(b.se, name="se")(y)
        y = nn.Dense(b.out, name="project")(y)
        return y + x if b.residual else y


class Stem(nn.Module):
    """Conv 3×3, stride 2, padding 1 (``nn.Conv``'s parameter layout, kernel ``(3, 3, I, O)``).

    Computed as space-to-depth (2×2 pixels -> 4·I channels), then a 2×2 stride-1 conv as
    one matmul over the four shifted views: a 3-channel strided conv is slow on XLA:CPU.
    """

    features: int

    @nn.compact
    def __call__(self, x):
        h, w, c = x.shape
        k = self.param("kernel", nn.initializers.lecun_normal(), (3, 3, c, self.features))
        b = self.param("bias", nn.initializers.zeros, (self.features,))
        ho, wo = (h - 1) // 2 + 1, (w - 1) // 2 + 1
        # padded rows 0 .. 2*ho+1 (row 0 is the top zero pad), i.e. an even count
        xp = jnp.pad(x, ((1, 2 * ho + 1 - h), (1, 2 * wo + 1 - w), (0, 0)))
        xs = xp.reshape(ho + 1, 2, wo + 1, 2, c).transpose(0, 2, 1, 3, 4)
        xs = xs.reshape(ho + 1, wo + 1, 4 * c)                       # (y, x, (dy, dx, c))
        cols = jnp.concatenate([xs[a: a + ho, e: e + wo] for a in (0, 1) for e in (0, 1)], -1)
        # 3×3 kernel zero-padded to 4×4, regrouped to (a, e, dy, dx, c) to match cols
        k4 = jnp.pad(k, ((0, 1), (0, 1), (0, 0), (0, 0))).reshape(2, 2, 2, 2, c, -1)
        k4 = k4.transpose(0, 2, 1, 3, 4, 5).reshape(16 * c, -1)
        return cols @ k4 + b


class Backbone(nn.Module):
    """``(S, S, 3)`` network-order colour, 0..255 -> ``(ceil(S/16), ceil(S/16), 48)``."""

    @nn.compact
    def __call__(self, x):
        x = hard_swish(Stem(STEM, name="stem")(x))
        for i, b in enumerate(BACKBONE):
            x = InvertedResidual(b, name=f"block{i + 1}")(x)
        return x


class StackedDense(nn.Module):
    """``n`` independent 1×1 convs, parameters stacked on a leading branch axis.

    ``__call__(x)``: ``(n, ..., I) -> (n, ..., O)`` (``shared_input``: ``x`` has no branch
    axis and every branch reads it); ``__call__(x, branch=b)``: branch ``b`` alone,
    ``(..., I) -> (..., O)``.
    """

    features: int
    n: int = 2
    shared_input: bool = False
    compute_dtype: str = "float32"    # matmul inputs ("bfloat16": float32 accumulation)

    @nn.compact
    def __call__(self, x, branch: Optional[int] = None):
        i = x.shape[-1]
        k = self.param("kernel", nn.initializers.lecun_normal(batch_axis=(0,)),
                       (self.n, i, self.features))
        b = self.param("bias", nn.initializers.zeros, (self.n, self.features))
        if branch is not None:
            if self.compute_dtype != "float32":
                dt = jnp.dtype(self.compute_dtype)
                return jnp.dot(x.astype(dt), k[branch].astype(dt),
                               preferred_element_type=jnp.float32) + b[branch]
            return x @ k[branch] + b[branch]
        if self.shared_input:
            y = jnp.einsum("...i,nio->n...o", x, k)
        else:
            y = jnp.einsum("n...i,nio->n...o", x, k)
        return y + b.reshape((self.n,) + (1,) * (y.ndim - 2) + (self.features,))


class StackedDepthwise(nn.Module):
    """``n`` independent depthwise 3×3 convs (no bias); ``branch`` as in ``StackedDense``."""

    n: int = 2
    kernel_size: int = 3

    @nn.compact
    def __call__(self, x, branch: Optional[int] = None):
        k = self.param("kernel", nn.initializers.lecun_normal(batch_axis=(0,)),
                       (self.n, self.kernel_size, self.kernel_size, 1, x.shape[-1]))
        if branch is not None:
            return depthwise_conv(x, k[branch], 1)
        # branch weights broadcast over the batch and spatial axes: no transposes
        k = k.reshape((self.n,) + (1,) * (x.ndim - 4) + k.shape[1:])
        return depthwise_conv(x, k, 1)


class Head(nn.Module):
    """Both head branches: axis 0 of every stacked parameter is (cls, reg).

    ``predict`` runs the branches as two separate chains of ops: they are independent,
    so XLA:CPU runs them on two cores at once (its matmuls are single-threaded).
    """

    spec: HeadSpec = HEAD
    tower_dtype: str = "float32"      # the towers' 1×1 convs (``NanoTrackMatcher.head_dtype``)

    def setup(self):
        sp = self.spec
        self.kernel = StackedDense(sp.channels, shared_input=True)
        self.search = StackedDense(sp.channels, shared_input=True)
        self.ca_fc1 = StackedDense(sp.kernel_side ** 2)
        self.ca_fc2 = StackedDense(sp.kernel_side ** 2)
        self.dw = [StackedDepthwise() for _ in range(sp.depth)]
        self.pw = [StackedDense(sp.width, compute_dtype=self.tower_dtype)
                   for _ in range(sp.depth)]
        self.cls_pred = nn.Dense(2)
        self.reg_pred = nn.Dense(4)

    def embed_template(self, zf):
        """``(8, 8, C)`` -> ``(2, 64, C)`` correlation kernels (row p = template pixel p)."""
        k = self.kernel(zf)
        return k.reshape(k.shape[0], -1, k.shape[-1])

    def embed_search(self, xf):
        """``(16, 16, C)`` -> ``(2, 16, 16, C)``."""
        return self.search(xf)

    def _branch(self, k, s, b: int):
        # pixel-wise correlation = one matmul: (H, W, C) x (P, C) -> (H, W, P)
        x = jnp.einsum("hwc,...pc->...hwp", s, k)
        # channel attention over the P correlation channels
        g = jax.nn.sigmoid(self.ca_fc2(nn.relu(self.ca_fc1(x.mean((-3, -2)), b)), b))
        x = x * g[..., None, None, :]
        for dw, pw in zip(self.dw, self.pw):
            x = jnp.clip(pw(dw(x, b), b), 0.0, 6.0)
        return x

    def predict(self, k, s):
        """Kernels ``(2, *B, 64, C)``, search ``(2, H, W, C)`` -> cls logits ``(*B, H, W, 2)``
        and ltrb distances ``(*B, H, W, 4)`` (crop pixels).

        ``B`` (e.g. the N templates of a pool) is a native batch (one matmul per layer
        for all templates) rather than a vmap, which would put B before the branch axis.
        """
        cls = self.cls_pred(self._branch(k[0], s[0], 0))
        reg = jnp.exp(self.reg_pred(self._branch(k[1], s[1], 1)))
        return cls, reg

    def __call__(self, zf, xf):
        return self.predict(self.embed_template(zf), self.embed_search(xf))


BACKBONE_NET = Backbone()
HEAD_NET = Head()


def init_nanotrack_params(rng: Array, template_size: int = 127, search_size: int = 255):
    """Random parameters with the shipped file's tree: ``{"backbone": ..., "head": ...}``."""
    side = -(-template_size // 16)
    if side != 8:       # the head's template branch is built for 8x8 features
        raise ValueError(f"template_size {template_size} gives {side}x{side} template features; "
                         "NanoTrack's head takes 8x8 (template_size 113 to 128)")
    k1, k2 = jax.random.split(rng)
    bb = BACKBONE_NET.init(k1, jnp.zeros((search_size, search_size, 3)))["params"]
    s_side = -(-search_size // 16)
    hd = HEAD_NET.init(k2, jnp.zeros((side, side, HEAD.channels)),
                       jnp.zeros((s_side, s_side, HEAD.channels)))["params"]
    return {"backbone": bb, "head": hd}


# ---------------------------------------------------------------------------------
# weights file
# ---------------------------------------------------------------------------------
class WeightsFileError(ValueError):
    """The NanoTrack weights file is missing, unreadable or does not fit this code."""


def default_weights_path() -> Path:
    return Path(__file__).resolve().parent.parent / "weights" / WEIGHTS_FILE


def flatten_params(tree, prefix: str = "") -> Dict[str, np.ndarray]:
    """Nested dict -> ``{"backbone/block1/dw/kernel": array}``."""
    out = {}
    for k, v in tree.items():
        key = f"{prefix}/{k}" if prefix else str(k)
        if isinstance(v, dict) or hasattr(v, "items"):
            out.update(flatten_params(v, key))
        else:
            out[key] = v
    return out


def _unflatten(flat: Dict[str, Any]):
    tree: Dict[str, Any] = {}
    for key, v in flat.items():
        node = tree
        parts = key.split("/")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = v
    return tree


def expected_shapes() -> Dict[str, Tuple[int, ...]]:
    tree = jax.eval_shape(init_nanotrack_params, jax.random.PRNGKey(0))
    return {k: tuple(v.shape) for k, v in flatten_params(tree).items()}


def load_nanotrack_params(path: Optional[str | Path] = None):
    """Load the converted weights (float32 jax arrays) from the npz at ``path``.

    Default: the file shipped in ``rdt_jax/weights``. Raises ``WeightsFileError``
    naming the file if it is missing, corrupt, or was made for another architecture.
    """
    path = Path(path) if path is not None else default_weights_path()
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError as e:
        raise WeightsFileError(f"NanoTrack weights file not found: {path} (generate it with "
                               "experiments/convert_nanotrack.py)") from e
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as e:
        raise WeightsFileError(f"NanoTrack weights file {path} is unreadable or corrupt: "
                               f"{e}") from e
    if "__config__" not in arrays:
        raise WeightsFileError(f"{path} has no '__config__' entry: not a NanoTrack weights file")
    try:
        cfg = json.loads(str(arrays.pop("__config__")))
    except ValueError as e:
        raise WeightsFileError(f"{path}: its '__config__' is not valid JSON") from e
    want = arch_config()
    for key in want:
        if cfg.get(key) != want[key]:
            raise WeightsFileError(f"{path}: stored {key!r} = {cfg.get(key)!r} does not match "
                                   f"this code's {want[key]!r}; regenerate the file")
    shapes = expected_shapes()
    missing = sorted(set(shapes) - set(arrays))
    extra = sorted(set(arrays) - set(shapes))
    if missing or extra:
        raise WeightsFileError(f"{path}: parameter names differ from the model (missing "
                               f"{missing[:3]}, unexpected {extra[:3]})")
    for k, shp in shapes.items():
        if tuple(arrays[k].shape) != shp:
            raise WeightsFileError(f"{path}: {k} has shape {arrays[k].shape}, expected {shp}")
        if not np.all(np.isfinite(arrays[k])):
            raise WeightsFileError(f"{path}: {k} holds non-finite values")
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), _unflatten(arrays))


# ---------------------------------------------------------------------------------
# embeddings
# ---------------------------------------------------------------------------------
class NanoTemplate(NamedTuple):
    """Per-template embedding: correlation kernels ``(2, 64, 48)`` (cls, reg branch)."""

    kernels: Array


class NanoSearch(NamedTuple):
    """Per-search-crop embedding: 1×1-projected features ``(2, 16, 16, 48)`` (cls, reg)."""

    features: Array


def _size(w, h):
    """SiamRPN's context size: ``sqrt((w + p)(h + p))`` with ``p = (w + h) / 2``."""
    p = 0.5 * (w + h)
    return jnp.sqrt((w + p) * (h + p))


def _change(r):
    return jnp.maximum(r, 1.0 / r)


@dataclasses.dataclass(frozen=True)
class NanoTrackMatcher(Matcher):
    """NanoTrack v2 as a matcher: 127 px template, 255 px search, 16×16 score map.

    Localisation constants are those ``cv2.TrackerNano`` uses for NanoTrack v2
    (opencv modules/video/src/tracking/tracker_nano.cpp, ``trackerConfig``):
    window_influence 0.455, lr 0.37, penalty_k 0.055, context 0.5, stride 16, 127/255 px.
    (NanoTrack's own models/config/configv2.yaml has 0.490 / 0.385 / 0.150.)

    The rule itself is NanoTrack's Python ``NanoTracker.track``; these fields select the
    places where OpenCV's C++ port differs (``NanoTrackMatcher.opencv()``):
      network_bgr: the network sees BGR, as in NanoTrack's Python (cv2 frames; trained
        on cv2-read images). OpenCV calls ``blobFromImage(..., swapRB=true)`` on its BGR
        frame, so its network sees RGB.
      penalty_ref: the scale penalty divides the predicted size by the target's *size*
        (Python, "size"). The OpenCV 4.x source divides by
        ``sizeCal(targetPos[0], targetPos[1])``, the target's *position* ("position");
        the OpenCV 5.1 build shipped here behaves as "size" (replicated exactly, see
        tests/test_nanotrack_opencv.py).
      sqrt_window: OpenCV's ``createHanningWindow`` is the square root of the outer
        product of Hann windows that Python's ``np.outer(np.hanning(16), ...)`` gives.
      search_factor: search/template window ratio, 255/127 (Python, OpenCV 5.1); the
        OpenCV 4.x source's ``instanceSize / exemplarSize`` is an integer division, 2.
    What no field reproduces: OpenCV and Python crop integer windows
    (``int(cx) - (sz + 1) / 2`` in OpenCV, ``round`` in Python); the package's crops
    are continuous, so OpenCV's boxes sit 0.5-1.5 px down-right of ours.
    """

    name: str = "nanotrack"
    template_size: int = 127
    search_size: int = 255
    map_size: int = 16
    template_context: float = 0.5     # SiamRPN's CONTEXT_AMOUNT (see template_window)
    search_factor: float = 255.0 / 127.0
    learned: bool = True
    stride: int = 16                  # search-crop pixels per score cell
    penalty_k: float = 0.055
    window_influence: float = 0.455
    lr: float = 0.37
    network_bgr: bool = True
    penalty_ref: str = "size"
    sqrt_window: bool = False
    min_size: float = 1.0             # keep w, h positive (the tracker clips to the frame)
    # The towers' 1×1 convs (about half of the per-template work) take bfloat16 inputs
    # with float32 accumulation: ~0.9 ms less per frame with 4 templates on the 2-core
    # Xeon (AVX-512-BF16) this was measured on, which is what keeps the pool of 4 above
    # 0.7× cv2.TrackerNano's fps; score maps move by ~3e-3, tracking IoU not at all
    # (8 OTB sequences). "float32" is the exact port (onnxruntime parity to 1e-4); use
    # it on CPUs without native bfloat16, where the casts cost more than they save.
    head_dtype: str = "bfloat16"

    @classmethod
    def opencv(cls, legacy_4x: bool = False, **kw) -> "NanoTrackMatcher":
        """The variant that reproduces ``cv2.TrackerNano`` (the OpenCV 5.1 build here;
        ``legacy_4x``: the OpenCV 4.x source, position-based penalty and ratio 2)."""
        base = {"network_bgr": False, "sqrt_window": True, "head_dtype": "float32"}
        if legacy_4x:
            base.update(penalty_ref="position", search_factor=2.0)
        return cls(**{**base, **kw})

    # ----- parameters ---------------------------------------------------------------
    def init_params(self, rng):
        return init_nanotrack_params(rng, self.template_size, self.search_size)

    def pretrained_params(self, path: Optional[str | Path] = None):
        """The converted NanoTrack v2 weights shipped in ``rdt_jax/weights``."""
        return load_nanotrack_params(path)

    # ----- geometry -----------------------------------------------------------------
    def template_window(self, box):
        """Square ``s_z`` window, ``s_z = sqrt((w + c(w+h)) (h + c(w+h)))``, c = 0.5."""
        c = self.template_context
        s = jnp.sqrt((box[2] + c * (box[2] + box[3])) * (box[3] + c * (box[2] + box[3])))
        return jnp.stack([box[0], box[1], s, s])

    def search_window(self, box, scale=1.0):
        """Square ``s_x = s_z * 255/127`` window (``scale`` multiplies it)."""
        s = self.template_window(box)[2] * self.search_factor * scale
        return jnp.stack([box[0], box[1], s, s])

    # ----- networks -----------------------------------------------------------------
    def backbone(self, params, img):
        """``(S, S, 3)`` RGB 0..255 -> backbone features ``(ceil(S/16),) * 2 + (48,)``."""
        bb = params["backbone"]
        if self.network_bgr:
            # feeding BGR == flipping the stem's input channels (free, unlike a reverse
            # of the image's 3-wide minor axis, which XLA:CPU does slowly)
            stem = {**bb["stem"], "kernel": bb["stem"]["kernel"][:, :, ::-1, :]}
            bb = {**bb, "stem": stem}
        return BACKBONE_NET.apply({"params": bb}, img)

    def embed_template(self, params, template, train=False, rng=None) -> NanoTemplate:
        zf = self.backbone(params, template)
        return NanoTemplate(HEAD_NET.apply({"params": params["head"]}, zf,
                                           method=Head.embed_template))

    def embed_search(self, params, search, train=False, rng=None) -> NanoSearch:
        xf = self.backbone(params, search)
        return NanoSearch(HEAD_NET.apply({"params": params["head"]}, xf,
                                         method=Head.embed_search))

    def head_outputs(self, params, t_emb, s_emb) -> Tuple[Array, Array]:
        """cls logits ``(16, 16, 2)`` and ltrb distances ``(16, 16, 4)`` (crop pixels)."""
        net = HEAD_NET if self.head_dtype == "float32" else Head(HEAD, self.head_dtype)
        return net.apply({"params": params["head"]}, t_emb.kernels, s_emb.features,
                         method=Head.predict)

    def logits(self, params, t_emb, s_emb, train=False, rng=None):
        # two-way softmax == sigmoid of the logit difference
        cls, _ = self.head_outputs(params, t_emb, s_emb)
        return cls[..., 1] - cls[..., 0]

    def head(self, params, t_emb, s_emb, train=False, rng=None):
        """Foreground probability ``(16, 16)`` (softmax of the two cls logits)."""
        return jax.nn.sigmoid(self.logits(params, t_emb, s_emb))

    def policy_map(self, head_out):
        return jax.image.resize(head_out, (31, 31), "bilinear")

    # ----- localisation -------------------------------------------------------------
    def _window(self):
        h = np.hanning(self.map_size)
        w = np.outer(h, h)
        return jnp.asarray(np.sqrt(w) if self.sqrt_window else w, jnp.float32)

    def localise(self, score, ltrb, box):
        """NanoTrack's box from one score map ``(16, 16)`` and ltrb ``(16, 16, 4)``.

        Returns ``(box (4,) cxcywh frame pixels, pscore at the chosen cell)``.
        """
        n = self.map_size
        pts = (jnp.arange(n, dtype=jnp.float32) - n // 2) * self.stride   # crop px from centre
        px, py = pts[None, :], pts[:, None]
        x1, y1 = px - ltrb[..., 0], py - ltrb[..., 1]
        x2, y2 = px + ltrb[..., 2], py + ltrb[..., 3]
        pw, ph = x2 - x1, y2 - y1
        w, h = box[2], box[3]
        scale_z = self.template_size / self.template_window(box)[2]
        # NanoTrack's Python divides by the target's size (in crop pixels); OpenCV 4.x's
        # C++ divides by sizeCal(targetPos[0], targetPos[1]), its position in the frame
        if self.penalty_ref == "position":
            ref = _size(box[0], box[1])
        else:
            ref = _size(w * scale_z, h * scale_z)
        s_c = _change(_size(pw, ph) / ref)
        r_c = _change((w / h) / (pw / ph))
        penalty = jnp.exp(-(r_c * s_c - 1.0) * self.penalty_k)
        pscore = penalty * score * (1.0 - self.window_influence) \
            + self._window() * self.window_influence
        best = jnp.argmax(pscore.reshape(-1))
        flat = lambda a: a.reshape(-1)[best]
        lr = flat(penalty) * flat(score) * self.lr
        cx = box[0] + 0.5 * (flat(x1) + flat(x2)) / scale_z
        cy = box[1] + 0.5 * (flat(y1) + flat(y2)) / scale_z
        nw = w * (1.0 - lr) + flat(pw) / scale_z * lr
        nh = h * (1.0 - lr) + flat(ph) / scale_z * lr
        nw, nh = jnp.maximum(nw, self.min_size), jnp.maximum(nh, self.min_size)
        return jnp.stack([cx, cy, nw, nh]), flat(pscore)

    def crop_windows(self, box, cfg):
        """The one search window ``evaluate_pool`` crops (``(1, 4)``); ``None`` for a
        subclass that replaces ``evaluate_pool`` or ``crop_search``."""
        del cfg
        if self._overrides(NanoTrackMatcher, "evaluate_pool", "crop_search"):
            return None
        return self.search_window(box)[None]

    def evaluate_pool(self, params, frame, box, pool, fill, cfg) -> PoolOut:
        """One 255 px search crop, every template through the head in one vmap.

        ``cfg``'s scale pyramid and shifted crops do not apply: NanoTrack regresses the
        box. ``peaks`` is the penalised, windowed score at the chosen cell (the value
        NanoTrack maximises, OpenCV's ``getTrackingScore()``); ``maps`` the raw
        foreground probability resized to 31×31.
        """
        del cfg
        s_emb = self.embed_search(params, self.crop_search(frame, self.search_window(box), fill))
        # the pool as one native batch (branch axis first): (N, 2, 64, C) -> (2, N, 64, C)
        kernels = jnp.moveaxis(pool.kernels, 0, 1)
        cls, ltrb = self.head_outputs(params, NanoTemplate(kernels), s_emb)   # (N, 16, 16, .)
        score = jax.nn.sigmoid(cls[..., 1] - cls[..., 0])
        boxes, peaks = jax.vmap(self.localise, in_axes=(0, 0, None))(score, ltrb, box)
        return PoolOut(jax.vmap(self.policy_map)(score), boxes, peaks)
