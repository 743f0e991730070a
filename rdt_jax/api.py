"""The Python API: ``Tracker`` (got10k-style ``init``/``update``/``track``).

    from rdt_jax import Tracker
    t = Tracker.from_pretrained()          # best validated matcher and variant
    t.init(image, (x, y, w, h))            # image: (H, W, 3) uint8 RGB (color="bgr" for OpenCV)
    x, y, w, h = t.update(next_image)
"""
from __future__ import annotations

import dataclasses
import warnings
from importlib import resources
from pathlib import Path
from typing import Iterable, Optional, Sequence, Tuple

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from rdt_jax import datasets, matchers, policy, tracker, weights
from rdt_jax.boxes import MIN_BOX_SIDE, _fmt_box, check_box, flat_target  # noqa: F401 (re-exported)
from rdt_jax.config import TrackerConfig
from rdt_jax.errors import InputError, NotInitializedError, RandomWeightsWarning  # noqa: F401 (re-exported)

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


# Part of every fingerprint (the result caches' key): raised whenever a code change moves
# the boxes of an unchanged tracker, so that no cache serves boxes the code no longer gives.
# 2: the padding colour's float32 sum runs down the rows first (crops.mean_colour), which
# moves boxes by about 0.002 px where a crop leaves the frame, and trajectories with them.
BOXES_REVISION = 2
# Revision of the random stream of ``rand`` and ``sample`` (2: every ``init`` starts from
# the same key; 1: the stream went on from one sequence to the next).
RNG_REVISION = 2
# Revisions of one matcher's boxes, for changes that move its boxes only (its key gains the
# number, the other matchers' keys stay as they were). ncc 2: a flat template matches
# nothing, and the search crop is centred before the window sums (matchers/ncc.py).
MATCHER_REVISION = {"ncc": 2}


def _caller_level() -> int:
    """``stacklevel`` for a warning about the caller's call into the package: the first
    frame outside ``rdt_jax`` (the user's ``Tracker(...)``, ``from_pretrained``,
    ``from_weights``, or ``TrackerRDT.create``, got10k's ``RDTTracker`` ...)."""
    import os
    import sys
    here = os.path.dirname(os.path.abspath(__file__)) + os.sep
    f, level = sys._getframe(1), 1
    while f is not None and os.path.abspath(f.f_code.co_filename).startswith(here):
        f, level = f.f_back, level + 1
    return level


def _outside_source(cls: type) -> str:
    """Digest of the source of every class in ``cls``'s MRO defined outside ``rdt_jax``
    (each such class's whole module, so helpers in the same module count, not those of
    other modules it imports), or "" for the package's own matchers,
    whose changes are keyed by ``MATCHER_REVISION`` (a comment or a speed-up then leaves
    their caches alone)."""
    import hashlib
    import inspect
    import sys
    h, outside = hashlib.sha1(), False
    for k in cls.__mro__:
        mod = k.__module__ or ""
        if mod == "builtins" or mod == "rdt_jax" or mod.startswith("rdt_jax."):
            continue
        outside = True
        try:
            h.update(Path(inspect.getsourcefile(sys.modules[mod])).read_bytes())
        except (TypeError, OSError, KeyError):     # defined in a notebook or a REPL
            try:
                h.update(inspect.getsource(k).encode())
            except (TypeError, OSError):
                h.update(f"{mod}.{k.__qualname__}".encode())
    return h.hexdigest()[:12] if outside else ""


def as_rgb_uint8(image, color: str = "rgb") -> np.ndarray:
    """Validate an image and return it as ``(H, W, 3)`` uint8 RGB.

    Accepts ``(H, W)``, ``(H, W, 1)``, ``(H, W, 3)`` and ``(H, W, 4)`` arrays of uint8,
    uint16, bool, other integers or float, converted as frames read from files are
    (``datasets.to_uint8``: uint16 / 257, float in [0, 1] scaled to [0, 255], rounded;
    NaN becomes 0). Anything else raises ``InputError``.
    """
    if not isinstance(image, np.ndarray):
        raise InputError(f"image must be a numpy array, got {type(image).__name__}")
    a = image
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (3, 4)):
        raise InputError(f"image must have shape (H, W), (H, W, 1), (H, W, 3) or (H, W, 4); got {image.shape}")
    if a.shape[0] < 1 or a.shape[1] < 1:
        raise InputError(f"image is empty: shape {image.shape}")
    try:
        a = datasets.to_uint8(a)
    except TypeError:
        raise InputError(f"unsupported image dtype {image.dtype}") from None
    if color not in ("rgb", "bgr"):
        raise InputError(f"color must be 'rgb' or 'bgr', got {color!r}")
    # cv2's conversions: a 1280×720 frame's channel swap in about 0.2 ms, not 3-7 ms
    a = np.ascontiguousarray(a)
    if a.ndim == 2:
        return cv2.cvtColor(a, cv2.COLOR_GRAY2RGB)
    if a.shape[2] == 4:
        return cv2.cvtColor(a, cv2.COLOR_BGRA2RGB if color == "bgr" else cv2.COLOR_RGBA2RGB)
    return datasets.swap_red_blue(a) if color == "bgr" else a


def default_weights(matcher: str) -> Optional[Path]:
    """The shipped weights file for a matcher, if any."""
    p = WEIGHTS_DIR / f"{matcher}.npz"
    return p if p.is_file() else None


def default_policy(matcher: str) -> Optional[Path]:
    """The shipped policy weights for a matcher, if any."""
    p = WEIGHTS_DIR / f"policy_{matcher}.npz"
    return p if p.is_file() else None


# The best non-oracle variant of each matcher on the validation sequences (README,
# "Internal comparison"): a shipped policy is used by ``variant="rdt"`` but is the default
# only where it validated best.
BEST_VARIANT = {"nanotrack": "single", "ncc": "single", "xcorr": "ml", "xcorr_nano": "rdt", "ycnn": "ml"}


def is_shipped_file(path) -> bool:
    """``path`` is one of the shipped weights files (the file itself, or a copy of it)."""
    from rdt_jax import weights as weights_io
    try:
        p = weights_io.resolve(path)
        if not p.is_file():
            return False
        size = p.stat().st_size
        return any(f.samefile(p) or (f.stat().st_size == size and f.read_bytes() == p.read_bytes())
                   for f in WEIGHTS_DIR.glob("*.npz"))
    except (OSError, TypeError, ValueError):
        return False


def default_variant(matcher: str, policy: bool = False, shipped: bool = True) -> str:
    """The variant a tracker gets when none is named: ``rdt`` where a policy is given;
    else the matcher's best validated variant (``BEST_VARIANT``, ``ml`` for a matcher
    not listed). With ``shipped=False`` (a weights file of the user's, without a policy)
    that best variant is taken only if it needs no policy, since the shipped policy was
    trained on the shipped matcher's maps: ``ml`` in its place."""
    if policy:
        return "rdt"
    best = BEST_VARIANT.get(matcher, "ml")
    return "ml" if best == "rdt" and not shipped else best


def _default_matcher() -> str:
    """Best validated matcher shipped with the package (see README)."""
    for name in ("nanotrack", "xcorr", "ycnn"):
        if name in matchers.names():
            m = matchers.get(name)
            if hasattr(m, "pretrained_params") or default_weights(name):
                return name
    return "ncc"


def weights_matcher(path) -> Optional[str]:
    """The matcher a weights file was saved for (its ``__meta__``), or None: no file, or
    one without that record (``Tracker`` then reports what is wrong with it)."""
    if not path:
        return None
    try:
        return weights.load(path)[0].get("matcher")
    except InputError:
        return None


def weights_has_policy(path) -> bool:
    """Whether a weights file holds policy parameters (False: no file, or unreadable)."""
    try:
        return weights.load(path)[2] is not None
    except InputError:
        return False


def _policy_net(meta: dict, path) -> policy.PolicyNet:
    """The policy network a weights file's policy was trained with (its ``policy_kwargs``)."""
    try:
        return policy.PolicyNet(**(meta.get("policy_kwargs") or {}))
    except TypeError as e:
        raise InputError(f"weights file {path}: policy options do not fit ({e})") from None


def matcher_for(name: str, path=None) -> matchers.Matcher:
    """The matcher ``name``, rebuilt with the constructor arguments its weights file
    (``path``, else the shipped one) stores, so a file trained with non-default options
    (e.g. ``xcorr_nano`` with ``head_kind="dw"``) loads into the network it was trained on."""
    p = weights.resolve(path) if path else default_weights(name)
    kw = {}
    if p is not None and p.is_file():
        try:
            meta, m_params, _ = weights.load(p)
        except InputError:
            meta, m_params = {}, None       # reported with its reason by _load_params
        shipped = default_weights(name)
        if m_params is None and meta and shipped is not None and p != shipped:
            # a policy-only file: the matcher is the shipped one, so are its options
            return matcher_for(name, shipped)
        if meta.get("matcher") == name:
            kw = {k: tuple(v) if isinstance(v, list) else v
                  for k, v in (meta.get("matcher_kwargs") or {}).items()}
    try:
        return matchers.get(name, **kw)
    except TypeError as e:
        raise InputError(f"weights file {p}: matcher options do not fit {name!r} ({e})") from None


class _Frames:
    """What ``Tracker`` and ``MultiTracker`` share around their steps: the frame on the
    device (``_on_device``), the size-change warning (``_check_size``) and ``track``'s loop
    (``_track``)."""

    _size: Optional[Tuple[int, int]] = None
    _SIZE_NOTE = "the box keeps its pixel coordinates"
    _ROW = (4,)           # the shape of one frame's boxes (-1: the number of targets)

    def _on_device(self, img: np.ndarray) -> jax.Array:
        """``img`` as a JAX array, without copying it where the backend allows.

        An ``ALIGN``-byte aligned frame (the loaders' and ``color="bgr"``'s are) is passed
        as it is: on the CPU backend the array then shares its memory. Any other frame is
        first copied into a buffer this tracker keeps and reuses (about 0.2 ms at
        1280×720, where ``jnp.asarray``'s copy takes 0.5-0.8 ms). Either way the caller
        must wait for the step that reads it to finish before the memory is written again:
        ``init`` and ``update`` do.
        """
        if not datasets.is_aligned(img):
            buf = getattr(self, "_frame_buf", None)
            if buf is None or buf.shape != img.shape:
                buf = self._frame_buf = datasets.aligned_empty(img.shape, img.dtype)
            np.copyto(buf, img)
            img = buf
        return jax.device_put(img)

    def _check_size(self, img: np.ndarray) -> None:
        if img.shape[:2] != self._size:
            since = "at init" if not getattr(self, "_size_changed", False) else "(the previous frames)"
            warnings.warn(f"frame size changed from {self._size[1]}x{self._size[0]} {since} to "
                          f"{img.shape[1]}x{img.shape[0]}; {self._SIZE_NOTE} "
                          "(resize frames before tracking, or init again)", stacklevel=_caller_level())
            self._size, self._size_changed = img.shape[:2], True

    def _track(self, frames: Iterable, first, gt) -> np.ndarray:
        """``track``'s loop: ``init`` on the first frame, ``update`` on the others (with
        ``gt``'s row, for ``oracle`` only); the first row is ``first`` as given."""
        if self.config.variant != "oracle":
            gt = None
        if gt is not None and hasattr(frames, "__len__") and len(gt) < len(frames):
            raise InputError(f"gt has {len(gt)} rows for {len(frames)} frames")
        out = []
        for i, frame in enumerate(frames):
            if i == 0:
                self.init(frame, first)
                out.append(np.asarray(first, np.float64).reshape(self._ROW))
            else:
                if gt is not None and i >= len(gt):
                    raise InputError(f"gt has {len(gt)} rows; frame {i} has none")
                out.append(np.asarray(self.update(frame, gt[i] if gt is not None else None), np.float64))
        return np.stack(out) if out else np.zeros((0,) + tuple(max(d, 0) for d in self._ROW))


class Tracker(_Frames):
    """RDT tracker over any registered matcher.

    Args:
      matcher: registry name (``ncc``, ``ycnn``, ``xcorr``, ``xcorr_nano``, ``nanotrack``) or
        instance; default: the matcher ``weights`` was saved for, else ``ncc``.
      variant: ``rdt`` (policy), ``ml`` (highest peak), ``rand``, ``single``; ``oracle``
        needs ground truth (``update(image, gt_box=...)``) and is a diagnostic only.
      config: a ``TrackerConfig``; keyword overrides go to ``config.replace``.
      weights: path of a weights file (matcher and/or policy parameters).
      color: channel order of the images you pass: ``rgb`` (default) or ``bgr`` (OpenCV).
      seed: PRNG seed (random init of unshipped networks, ``rand``/``sample``). Every
        ``init`` starts the random choices from the same key, so a sequence's boxes do not
        depend on which sequences this tracker tracked before it.
    """

    def __init__(self, matcher=None, variant: Optional[str] = None,
                 config: Optional[TrackerConfig] = None, weights: Optional[str] = None,
                 color: str = "rgb", seed: int = 0, params: Optional[tracker.Params] = None,
                 policy_weights: Optional[str] = None, **overrides):
        if config is not None and not isinstance(config, TrackerConfig):
            raise InputError(f"config must be a TrackerConfig, got {type(config).__name__}")
        cfg = config or TrackerConfig()
        if variant is not None:
            overrides["variant"] = variant
        try:
            cfg = cfg.replace(**overrides) if overrides else cfg
        except (TypeError, ValueError) as e:
            raise InputError(str(e)) from None
        self.config = cfg
        if matcher is None:
            matcher = weights_matcher(weights) or "ncc"
        self.matcher = matcher if isinstance(matcher, matchers.Matcher) else matcher_for(matcher, weights)
        if not cfg.keep_initial and getattr(self.matcher, "ref_quality", False):
            raise InputError(f"{self.matcher.name}'s reference head scores templates against the "
                             "initial one, which keep_initial=False lets the pool discard")
        if not isinstance(color, str) or color.lower() not in ("rgb", "bgr"):
            raise InputError(f"color must be 'rgb' or 'bgr', got {color!r}")
        self.color = color.lower()
        # jax.random.PRNGKey keeps 32 bits (without x64): larger seeds would repeat smaller ones
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2 ** 32:
            raise InputError(f"seed must be an integer in [0, 2**32), not {seed!r}")
        self.seed = int(seed)
        self.weights_note = ""
        rng = jax.random.PRNGKey(seed)
        self._rng, k_m, k_p = jax.random.split(rng, 3)
        self.policy_net = policy.PolicyNet()   # _load_params replaces it from the policy file
        self.params = params or self._load_params(weights, k_m, k_p, policy_weights)
        if not cfg.keep_initial and cfg.variant == "rdt" and self.policy_net.n_extra:
            raise InputError(f"this policy reads slot 0 as the initial template (n_extra="
                             f"{self.policy_net.n_extra}), which keep_initial=False lets the pool "
                             "discard")
        self.state: Optional[tracker.TrackerState] = None
        self.info: Optional[tracker.StepInfo] = None

    # ----- construction -------------------------------------------------------------
    @classmethod
    def from_pretrained(cls, matcher: Optional[str] = None, variant: Optional[str] = None,
                        **kw) -> "Tracker":
        """The shipped weights; the default matcher is the best validated one. With
        ``weights=`` a file, ``from_weights``'s rule: the file's matcher (unless ``matcher``
        names one), and variant ``rdt`` for a file holding a policy."""
        if kw.get("weights"):
            return cls.from_weights(kw.pop("weights"), matcher=matcher, variant=variant, **kw)
        kw.pop("weights", None)
        name = matcher or _default_matcher()
        if variant is None:     # a policy file asks for the variant that reads it
            variant = default_variant(name, policy=bool(kw.get("policy_weights")))
        return cls(matcher=name, variant=variant, **kw)

    @classmethod
    def from_weights(cls, weights: str, matcher: Optional[str] = None,
                     variant: Optional[str] = None, **kw) -> "Tracker":
        """A weights file's tracker: the matcher the file was saved for (unless ``matcher``
        names one) and variant ``rdt`` for a file holding a policy; else, for a shipped
        file (or a copy of one), the variant ``from_pretrained`` gives that matcher, and for
        any other file the matcher's best variant that needs no policy
        (``default_variant(..., shipped=False)``: ``single`` for nanotrack and ncc, ``ml``
        for the others); unless ``variant`` names one. The rule of ``rdt --weights``,
        got10k and VOT."""
        from rdt_jax import weights as weights_io      # the argument shadows the module
        unreadable = None
        try:        # one read for both defaults (the rules of weights_matcher, weights_has_policy)
            meta, _, policy_params = weights_io.load(weights)
        except InputError as e:
            meta, policy_params, unreadable = {}, None, e
        name = matcher or meta.get("matcher")
        if name is None:
            if not weights_io.resolve(weights).is_file():
                raise weights_io.not_found(weights)
            if unreadable is not None and not weights_io.is_foreign_npz(weights):
                raise unreadable            # corrupt, or not an .npz file at all
            raise InputError(f"weights file {weights} does not say which matcher it is for: "
                             "name the matcher")
        if variant is None:
            variant = default_variant(name, policy=policy_params is not None
                                      or bool(kw.get("policy_weights")), shipped=is_shipped_file(weights))
        return cls(matcher=name, variant=variant, weights=weights, **kw)

    def _load_params(self, path, k_m, k_p, policy_path=None) -> tracker.Params:
        m = self.matcher
        m_params, p_params, p_file = None, None, None
        random = []                      # what was initialised at random (warned once)
        given = path is not None
        path = weights.resolve(path) if path else default_weights(m.name)
        if given and hasattr(m, "pretrained_params") and weights.is_foreign_npz(path):
            try:                                     # the matcher's own converted file
                m_params = m.pretrained_params(path)
            except ValueError as e:
                raise InputError(str(e)) from None
            self.weights_note = f"weights {path}"
            path = None
        if path is not None:
            meta, m_params, p_params = weights.load(path)
            if meta.get("matcher") not in (None, m.name):
                raise InputError(f"weights file {path} is for matcher {meta['matcher']!r}, not {m.name!r}")
            if p_params is not None:   # the policy network as that file's policy was trained
                self.policy_net = _policy_net(meta, path)
                p_file = path
            self.weights_note = f"weights {path}"
        if m_params is None:
            shipped = default_weights(m.name) if given else None
            if hasattr(m, "pretrained_params"):
                m_params = m.pretrained_params()
                self.weights_note += ("; " if self.weights_note else "") + f"{m.name} pretrained weights"
            elif shipped is not None and m.learned:    # a policy-only file: the shipped matcher
                m_params = weights.load(shipped)[1]
                try:
                    if m_params is None:
                        raise InputError("it holds no matcher parameters")
                    weights.check_like(shipped, m.export_params(m.init_params(k_m)), m_params, "matcher")
                except InputError as e:
                    raise InputError(f"weights file {path} holds no matcher parameters, and the shipped "
                                     f"{m.name} weights do not fit this matcher ({e})") from None
                self.weights_note += f"; matcher weights {shipped.name}"
            else:
                ref = m.init_params(k_m)
                m_params = ref
                if m.learned:
                    random.append(f"{m.name} with RANDOM weights (none shipped)")
                    self.weights_note += ("; " if self.weights_note else "") + random[-1]
        elif m.learned and path is not None:   # (a converted foreign file was checked by its loader)
            try:
                like = m.export_params(m.init_params(k_m))
            except (TypeError, ValueError) as e:   # options the network cannot be built with
                raise InputError(f"weights file {path}: matcher options do not fit {m.name!r} ({e})") from None
            weights.check_like(path, like, m_params, "matcher")
        policy_path = weights.resolve(policy_path) if policy_path else (
            None if p_params is not None else default_policy(m.name))
        if policy_path is not None and self.config.variant == "rdt":
            meta, _, p_params = weights.load(policy_path)
            self.policy_net = _policy_net(meta, policy_path)
            if p_params is None:
                raise InputError(f"weights file {policy_path} holds no policy parameters")
            if meta.get("matcher") not in (None, m.name):
                raise InputError(f"policy file {policy_path} was trained for matcher "
                                 f"{meta['matcher']!r}, not {m.name!r}")
            p_file = policy_path
            self.weights_note += ("; " if self.weights_note else "") + f"policy {policy_path.name}"
        ref_p = policy.init_policy(k_p, self.policy_net)
        if p_params is not None:
            weights.check_like(p_file, ref_p, p_params, "policy")
        elif self.config.variant == "rdt":
            p_params = ref_p
            random.append("policy with RANDOM weights (none shipped)")
            self.weights_note += ("; " if self.weights_note else "") + random[-1]
        if random:
            warnings.warn(f"{'; '.join(random)}: the boxes mean nothing; pass weights= (or "
                          "policy_weights=)", RandomWeightsWarning, stacklevel=_caller_level())
        to_j = lambda t: jax.tree_util.tree_map(jnp.asarray, t) if t is not None else None
        return tracker.Params(to_j(m_params), to_j(p_params))

    # ----- tracking -----------------------------------------------------------------
    def init(self, image, box: Sequence[float]) -> None:
        """Start tracking ``box`` = ``(x, y, w, h)`` (pixels, top-left) in ``image``. A bad
        image or box raises ``InputError`` and leaves no target (``update`` then asks for
        ``init``), never the previous one."""
        self.state, self.info = None, None
        img = as_rgb_uint8(image, self.color)
        b = check_box(box, img.shape[:2])
        lo = self.config.min_size
        if min(b[2], b[3]) < lo:
            warnings.warn(f"box {b[2]:g}x{b[3]:g} is smaller than min_size ({lo:g} px): the boxes "
                          f"from the first update on are at least {lo:g} px a side", stacklevel=_caller_level())
        if flat_target(img, b):
            warnings.warn(f"box {_fmt_box(b)} covers a flat, one-colour region: there is nothing "
                          "to match, so ok will read False and the box stay put; start on a frame "
                          "where the target shows", stacklevel=_caller_level())
        self._size, self._size_changed = img.shape[:2], False
        k = jax.random.split(self._rng)[1]   # the same key at every init: order-independent
        self.state = tracker.init_state(self.params, self._on_device(img), jnp.asarray(b), k,
                                        self.matcher, self.config)
        jax.block_until_ready(self.state)   # the frame's memory may be the caller's (_on_device)
        self.info = None

    def update(self, image, gt_box: Optional[Sequence[float]] = None) -> Tuple[float, float, float, float]:
        """Track one frame; returns ``(x, y, w, h)`` floats. ``gt_box`` only for ``oracle``."""
        if self.state is None:
            raise NotInitializedError("call init(image, box) before update(image)")
        img = as_rgb_uint8(image, self.color)
        self._check_size(img)
        gt = None
        if self.config.variant == "oracle":
            if gt_box is None:
                raise InputError("variant 'oracle' picks templates by ground truth: pass gt_box")
            try:
                g = np.asarray(gt_box, np.float32).reshape(-1)
            except (TypeError, ValueError):
                raise InputError(f"gt_box must be 4 numbers (x, y, w, h), got {gt_box!r}") from None
            if g.shape != (4,):
                raise InputError(f"gt_box must be 4 numbers (x, y, w, h), got {g.size} values")
            gt = jnp.asarray(np.nan_to_num(g))      # NaN: a frame without ground truth
        self.state, box, self.info = tracker.step(self.params, self.state, self._on_device(img),
                                                  self.matcher, self.config, gt, self.policy_net)
        jax.block_until_ready((self.state, self.info))   # before the frame's memory is reused
        return tuple(float(v) for v in np.asarray(box))

    def warm_up(self, image) -> None:
        """Compile the step for ``image``'s size now, leaving the tracker as it was: the
        first ``update`` at each frame size otherwise pays the compilation (seconds), which
        a caller timing each update (a benchmark toolkit) would count as tracking."""
        if self.state is None:
            raise NotInitializedError("call init(image, box) before warm_up(image)")
        img = as_rgb_uint8(image, self.color)
        gt = jnp.zeros(4, jnp.float32) if self.config.variant == "oracle" else None
        out = tracker.step(self.params, self.state, self._on_device(img), self.matcher,
                           self.config, gt, self.policy_net)
        jax.block_until_ready(out)

    def track(self, frames: Iterable, box: Sequence[float], gt: Optional[np.ndarray] = None) -> np.ndarray:
        """Track a whole sequence; returns ``(N, 4)`` boxes, the first being ``box``. ``gt``
        (read by ``oracle`` only, which needs a row per frame)."""
        return self._track(frames, box, gt)

    def fingerprint(self) -> str:
        """Short hash of everything that decides the boxes: matcher, config, policy net and
        every parameter's bytes (the key of result caches)."""
        import hashlib
        import json
        m = self.matcher
        try:     # the name alone for a default-built matcher (keeps existing cache keys)
            mkey = m.name if m == type(m)() else repr(m)
        except Exception:   # noqa: BLE001 - a matcher class without defaults
            mkey = repr(m)
        key = {"matcher": mkey, "config": self.config.to_dict(), "policy": repr(self.policy_net),
               "seed": self.seed, "revision": BOXES_REVISION}
        if m.name in MATCHER_REVISION:
            key["matcher_revision"] = MATCHER_REVISION[m.name]
        inherited = {n: MATCHER_REVISION[n] for n in (getattr(k, "name", None) for k in type(m).__mro__[1:])
                     if n in MATCHER_REVISION and n != m.name}
        if inherited:      # a subclass of a revised matcher (none of the shipped ones is)
            key["inherited_revisions"] = inherited
        source = _outside_source(type(m))
        if source:          # a matcher from outside the package: an edit of its code recomputes
            key["matcher_source"] = source
        if self.config.variant == "rand" or self.config.sample:
            key["rng_revision"] = RNG_REVISION   # keeps the deterministic variants' keys
        h = hashlib.sha1(json.dumps(key, sort_keys=True).encode())
        for leaf in jax.tree_util.tree_leaves(self.params):
            a = np.asarray(leaf)
            h.update(str((a.shape, a.dtype)).encode())
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()[:12]

    @property
    def description(self) -> str:
        return f"matcher={self.matcher.name} variant={self.config.variant}" + (
            f" ({self.weights_note})" if self.weights_note else "")


_tracker_mod = tracker     # MultiTracker's ``tracker`` argument shadows the module's name


class MultiTracker(_Frames):
    """Several targets in one video, tracked by one compiled call per frame.

        from rdt_jax import MultiTracker
        mt = MultiTracker.from_pretrained()     # the arguments of Tracker / from_pretrained
        mt.init(image, [(x, y, w, h), (x2, y2, w2, h2)])
        boxes = mt.update(next_image)           # (M, 4) float64, one row per target

    Each target has its own pool, policy choices and box, as a ``Tracker`` tracking it
    alone would: every target starts from the tracker's seed (so under ``rand`` two
    targets given the same box make the same draws). One compiled call
    (``tracker.step_many``) tracks every target of a frame. ``batch`` picks how
    (``tracker.batch_mode``): ``"map"``, the default on a CPU, runs the single-target step
    for one target after another inside that call; ``"vmap"`` batches the targets. Its
    default on an accelerator follows the rollouts' rule (``reinforce.rollout_mode``),
    unmeasured for this step; on a CPU ``vmap`` measured 2.5-2.9x slower for
    xcorr_nano, whose step's ``lax.cond`` branches it computes both of. Either way a
    target's boxes are a ``Tracker``'s up to float rounding: identical for ncc and
    xcorr_nano, while nanotrack's differ by about 1e-4 px after the first updates and
    then drift apart, as any change of rounding makes trajectories do. The step compiles
    once per number of targets and frame size (``warm_up`` compiles it ahead); ``init``
    with other boxes starts over. ``info`` is the last frame's ``StepInfo`` with a
    leading target axis.

    Targets can come and go mid-video: ``add(image, box)`` starts one more on the frame
    just tracked (or on a first frame: ``add`` needs no ``init``) and returns its id,
    ``remove(target_id)`` stops one. ``ids`` names the rows ``update`` returns: after
    ``init`` they are 0 .. M-1 in its order, and each ``add`` takes the next number. An
    added target gets the boxes a ``Tracker`` started on that frame gives (admitting
    templates every ``K`` of its own frames). A number of targets not seen before
    compiles the step once more. ``info`` is ``None`` after ``add`` and ``remove``,
    until the next ``update``.
    """

    _SIZE_NOTE = "the boxes keep their pixel coordinates"
    _ROW = (-1, 4)

    def __init__(self, *args, tracker: Optional["Tracker"] = None, batch: str = "auto", **kw):
        try:
            self.batch = _tracker_mod.batch_mode(batch)
        except ValueError as e:
            raise InputError(str(e)) from None
        if tracker is not None and (args or kw):
            raise InputError("give MultiTracker either a tracker= or Tracker's arguments, not both")
        self.tracker = tracker if tracker is not None else Tracker(*args, **kw)
        self.state = None    # tracker.TrackerState, a leading target axis on every leaf
        self.info = None     # tracker.StepInfo of the last update, likewise (None after add/remove)
        self._ids: list = []
        self._next_id = 0

    @classmethod
    def from_pretrained(cls, *args, batch: str = "auto", **kw) -> "MultiTracker":
        """``Tracker.from_pretrained``'s tracker, for several targets."""
        return cls(tracker=Tracker.from_pretrained(*args, **kw), batch=batch)

    @classmethod
    def from_weights(cls, *args, batch: str = "auto", **kw) -> "MultiTracker":
        """``Tracker.from_weights``'s tracker, for several targets."""
        return cls(tracker=Tracker.from_weights(*args, **kw), batch=batch)

    @property
    def config(self) -> TrackerConfig:
        return self.tracker.config

    @property
    def description(self) -> str:
        return self.tracker.description

    def __len__(self) -> int:
        """The number of targets (0 before ``init`` or ``add``, and once all are removed)."""
        return len(self._ids)

    @property
    def ids(self) -> Tuple[int, ...]:
        """The target ids, in the order of ``update``'s rows."""
        return tuple(self._ids)

    def _start(self, img: np.ndarray, boxes: np.ndarray, ids):
        """``tracker.init_states`` for ``(M, 4)`` checked ``boxes`` (targets ``ids``) on
        the RGB ``img``."""
        t = self.tracker
        lo = t.config.min_size
        small = [i for i, r in zip(ids, boxes) if min(r[2], r[3]) < lo]
        if small:
            warnings.warn(f"target(s) {', '.join(map(str, small))} smaller than min_size ({lo:g} px): "
                          f"their boxes from the first update on are at least {lo:g} px a side",
                          stacklevel=_caller_level())
        flat = [i for i, r in zip(ids, boxes) if flat_target(img, r)]
        if flat:
            warnings.warn(f"target(s) {', '.join(map(str, flat))} cover a flat, one-colour region: "
                          "there is nothing to match, so they will read not ok and stay put",
                          stacklevel=_caller_level())
        k = jax.random.split(t._rng)[1]       # Tracker.init's key, for every target
        state = tracker.init_states(t.params, self._on_device(img), jnp.asarray(boxes), k,
                                    t.matcher, t.config)
        jax.block_until_ready(state)
        return state

    def init(self, image, boxes) -> None:
        """Start tracking ``boxes``: ``(M, 4)`` rows of ``(x, y, w, h)`` (pixels, top-left),
        ``M`` >= 1. A bad image or box raises ``InputError`` naming the target, and leaves
        no targets."""
        t = self.tracker
        self.state, self.info, self._ids, self._size, self._next_id = None, None, [], None, 0
        img = as_rgb_uint8(image, t.color)
        if isinstance(boxes, (str, bytes, dict)) or not hasattr(boxes, "__iter__") \
                or (isinstance(boxes, np.ndarray) and boxes.ndim == 0):
            raise InputError(f"boxes must be a list of (x, y, w, h) boxes, got {boxes!r}")
        rows = list(boxes)          # rows of unequal lengths: check_box names the target
        if not rows:
            raise InputError("boxes is empty: give at least one (x, y, w, h) box")
        if all(np.ndim(r) == 0 for r in rows):
            raise InputError(f"boxes must be (M, 4), one (x, y, w, h) row per target; got "
                             f"{len(rows)} numbers (wrap one box in a list: [box])")
        checked = []
        for i, b in enumerate(rows):
            try:
                checked.append(check_box(b, img.shape[:2]))
            except InputError as e:
                raise InputError(f"target {i}: {e}") from None
        b = np.stack(checked)
        self._size, self._size_changed = img.shape[:2], False
        self.state = self._start(img, b, range(len(b)))
        self._ids, self._next_id = list(range(len(b))), len(b)

    def add(self, image, box: Sequence[float]) -> int:
        """Start tracking one more target, ``box`` ``(x, y, w, h)`` on ``image``: the frame
        the others were last tracked on (their next ``update`` and its are on the same
        frame), or the first frame of a tracker with no targets yet. Returns its id. A bad
        image or box raises ``InputError`` and leaves the targets as they were."""
        img = as_rgb_uint8(image, self.tracker.color)
        b = check_box(box, img.shape[:2])
        if self.state is None:
            self._size, self._size_changed = img.shape[:2], False
            self.state = self._start(img, b[None], [self._next_id])
        else:
            self._check_size(img)
            one = self._start(img, b[None], [self._next_id])
            self.state = jax.tree_util.tree_map(lambda a, c: jnp.concatenate([a, c]), self.state, one)
        self.info = None
        tid = self._next_id
        self._ids.append(tid)
        self._next_id += 1
        return tid

    def remove(self, target_id: int) -> None:
        """Stop tracking the target ``target_id`` (one of ``ids``); the others keep their
        pools and order. An unknown id raises ``InputError``."""
        if (isinstance(target_id, (bool, np.bool_)) or not isinstance(target_id, (int, np.integer))
                or target_id not in self._ids):
            raise InputError(f"no target {target_id!r}; the targets are {list(self._ids)}")
        i = self._ids.index(target_id)
        keep = np.delete(np.arange(len(self._ids)), i)
        del self._ids[i]
        self.state = (jax.tree_util.tree_map(lambda x: x[keep], self.state) if self._ids else None)
        self.info = None

    def _gt(self, gt_boxes):
        if self.tracker.config.variant != "oracle":
            return None
        if gt_boxes is None:
            raise InputError("variant 'oracle' picks templates by ground truth: pass gt_boxes")
        try:
            g = np.nan_to_num(np.asarray(gt_boxes, np.float32))
        except (TypeError, ValueError):
            raise InputError(f"gt_boxes must be ({len(self)}, 4) numbers, got {gt_boxes!r}") from None
        if g.shape != (len(self), 4):
            raise InputError(f"gt_boxes must be ({len(self)}, 4), got shape {g.shape}")
        return jnp.asarray(g)

    def update(self, image, gt_boxes=None) -> np.ndarray:
        """Track one frame; returns ``(M, 4)`` float64 ``(x, y, w, h)`` rows, one per
        target in the order of ``ids`` (``init``'s order, then each ``add``'s).
        ``gt_boxes`` (``(M, 4)``, the same order) only for ``oracle``. With every target
        removed it returns ``(0, 4)``."""
        t = self.tracker
        if self._size is None:
            raise NotInitializedError("call init(image, boxes) before update(image)")
        img = as_rgb_uint8(image, t.color)
        self._check_size(img)
        if self.state is None:          # every target removed
            self.info = None
            return np.zeros((0, 4), np.float64)
        gt = self._gt(gt_boxes)
        self.state, boxes, self.info = tracker.step_many(t.params, self.state, self._on_device(img),
                                                         t.matcher, t.config, gt, t.policy_net,
                                                         self.batch)
        jax.block_until_ready((self.state, self.info))
        return np.asarray(boxes, np.float64)

    def warm_up(self, image) -> None:
        """Compile the step for ``image``'s size and this number of targets now, leaving
        the tracker as it was (``Tracker.warm_up``)."""
        t = self.tracker
        if self._size is None:
            raise NotInitializedError("call init(image, boxes) or add(image, box) before warm_up(image)")
        if self.state is None:          # every target removed: nothing to compile
            return
        img = as_rgb_uint8(image, t.color)
        gt = jnp.zeros((len(self), 4), jnp.float32) if t.config.variant == "oracle" else None
        out = tracker.step_many(t.params, self.state, self._on_device(img), t.matcher, t.config,
                                gt, t.policy_net, self.batch)
        jax.block_until_ready(out)

    def track(self, frames: Iterable, boxes, gt: Optional[np.ndarray] = None) -> np.ndarray:
        """Track every target through ``frames``; returns ``(N, M, 4)``, the first row being
        ``boxes``. ``gt``: ``(N, M, 4)``, read by ``oracle`` only."""
        return self._track(frames, boxes, gt)
