"""Deterministic synthetic tracking sequences: a textured target on a textured background.

``make_sequence(seed, ...)`` precomputes only the trajectory and a few small textures
(milliseconds); frames are rendered on demand by ``frame(i)``, deterministically from
``(seed, i)`` whatever the order of calls. The object offers the same interface as
``datasets.Sequence`` (``name``, ``gt``, ``valid``, ``frame(i)``, ``len``, iteration,
``size``), so evaluators and trackers accept it.

Geometry: ``gt`` is ``(N, 4)`` float64 ``x, y, w, h`` in 0-based continuous pixel
coordinates where pixel ``(r, c)`` covers ``[c, c+1) x [r, r+1)``; the target is rendered
with exact, anti-aliased coverage of that rectangle. When the target is partly outside the
frame, ``gt`` is the visible part (box clipped to the frame); when less than one pixel of
it is visible in width or height, ``gt`` is NaN and ``valid`` False. Occluded frames stay
valid (OTB convention: an occluded target keeps its box); ``visibility`` says how much
of the target is visible. ``write_sequence`` writes these values unchanged (no +1).
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional, Union

import cv2
import numpy as np

__all__ = ["SyntheticOptions", "SyntheticSequence", "make_sequence", "write_sequence"]

MOTIONS = ("static", "walk", "bounce")
_NOISE_PAD = 32


@dataclass(frozen=True)
class SyntheticOptions:
    """Challenges of a synthetic sequence (all off by default except a random walk).

    Attributes:
      motion: ``"static"``, ``"walk"`` (smooth random walk, reflected at the borders) or
        ``"bounce"`` (constant velocity, bouncing off the borders).
      speed: typical target speed, pixels / frame.
      target_size: initial ``(w, h)`` pixels; None draws each side in [24, 56].
      scale_change: amplitude of the log-scale oscillation (0.4 -> scale in [0.67, 1.49]);
        scale is 1 on frame 0. ``True`` means 0.4.
      occlusion: a textured patch passes over the target around 35 % of the sequence.
      distractor: a look-alike (same texture, slight colour shift) moves independently,
        drawn behind the target.
      illumination: amplitude of a global, slightly coloured gain change (0.5 -> gain
        0.5..1.5), gain 1 on frame 0. ``True`` means 0.4.
      blur: peak length (pixels) of a motion-blur kernel along the target's motion,
        applied to the whole frame around 50 % of the sequence. ``True`` means 9.
      leave_view: the target leaves the frame through a random side (fully out from
        65 % to 75 % of the sequence) and comes back.
      noise: std of per-frame Gaussian sensor noise, grey levels.
      name: sequence name; default ``synthetic_<seed>``.
    """

    motion: str = "walk"
    speed: float = 3.0
    target_size: Optional[tuple[float, float]] = None
    scale_change: float = 0.0
    occlusion: bool = False
    distractor: bool = False
    illumination: float = 0.0
    blur: float = 0.0
    leave_view: bool = False
    noise: float = 2.0
    name: Optional[str] = None

    def __post_init__(self):
        for key, default in (("scale_change", 0.4), ("illumination", 0.4), ("blur", 9.0)):
            v = getattr(self, key)
            if isinstance(v, bool):
                object.__setattr__(self, key, default if v else 0.0)
            elif float(v) < 0:
                raise ValueError(f"{key} must be >= 0, got {v}")
            else:
                object.__setattr__(self, key, float(v))
        if self.motion not in MOTIONS:
            raise ValueError(f"unknown motion {self.motion!r}; choose from {', '.join(MOTIONS)}")
        if self.speed < 0:
            raise ValueError("speed must be >= 0")


# --------------------------------------------------------------------------- helpers

def _smooth_texture(rng: np.random.Generator, h: int, w: int, cells: tuple[int, ...],
                    mean: np.ndarray, contrast: float, chroma: float = 0.4) -> np.ndarray:
    """Random smooth colour texture ``(h, w, 3)`` float32: octaves of bicubic-upsampled
    noise (``cells``: cell sizes in pixels, the first weighs most), a luminance pattern
    plus ``chroma`` times a colour pattern, mean ``mean`` (3,), std about ``contrast``."""
    acc = np.zeros((h, w, 3), np.float32)
    for k, c in enumerate(cells):
        lo = rng.standard_normal((h // c + 3, w // c + 3, 4)).astype(np.float32)
        lo = lo[:, :, :1] + chroma * lo[:, :, 1:]
        up = cv2.resize(lo, ((w // c + 3) * c, (h // c + 3) * c), interpolation=cv2.INTER_CUBIC)
        acc += up[c:c + h, c:c + w] / (1.0 + k)
    acc -= acc.mean(axis=(0, 1), keepdims=True)
    acc *= contrast / (acc.std() + 1e-6)
    return np.clip(acc + mean.astype(np.float32), 0, 255)


def _ramp(t: np.ndarray, a: float, b: float) -> np.ndarray:
    """Smooth step 0 -> 1 between frames ``a`` and ``b``."""
    if b <= a:
        return (t >= a).astype(np.float64)
    u = np.clip((t - a) / (b - a), 0, 1)
    return 0.5 - 0.5 * np.cos(np.pi * u)


def _paste(img: np.ndarray, tex: np.ndarray, box: np.ndarray) -> None:
    """Composite ``tex`` scaled onto ``box`` (x, y, w, h, corner coordinates) of float32
    ``img`` in place, with exact fractional coverage of the box's edge pixels."""
    H, W = img.shape[:2]
    x, y, w, h = (float(v) for v in box)
    if not (w > 0 and h > 0):
        return
    x0, y0 = max(math.floor(x), 0), max(math.floor(y), 0)
    x1, y1 = min(math.ceil(x + w), W), min(math.ceil(y + h), H)
    if x1 <= x0 or y1 <= y0:
        return
    th, tw = tex.shape[:2]
    sx, sy = w / tw, h / th
    # OpenCV puts pixel centres on integers: source extent [-.5, tw-.5] -> [x-.5, x+w-.5].
    m = np.array([[sx, 0, 0.5 * sx + x - 0.5 - x0], [0, sy, 0.5 * sy + y - 0.5 - y0]])
    patch = cv2.warpAffine(tex, m, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)
    cx = np.arange(x0, x1, dtype=np.float32)
    cy = np.arange(y0, y1, dtype=np.float32)
    ax = np.clip(np.minimum(cx + 1, x + w) - np.maximum(cx, x), 0, 1)
    ay = np.clip(np.minimum(cy + 1, y + h) - np.maximum(cy, y), 0, 1)
    alpha = (ay[:, None] * ax[None, :])[:, :, None]
    region = img[y0:y1, x0:x1]
    region += alpha * (patch - region)


def _inter_area(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection areas of ``(N, 4)`` x, y, w, h boxes (NaN-safe: NaN -> 0)."""
    w = np.minimum(a[:, 0] + a[:, 2], b[:, 0] + b[:, 2]) - np.maximum(a[:, 0], b[:, 0])
    h = np.minimum(a[:, 1] + a[:, 3], b[:, 1] + b[:, 3]) - np.maximum(a[:, 1], b[:, 1])
    return np.nan_to_num(np.maximum(w, 0) * np.maximum(h, 0))


def _trajectory(rng: np.random.Generator, n: int, W: int, H: int, sizes: np.ndarray,
                motion: str, speed: float, start: Optional[np.ndarray] = None) -> np.ndarray:
    """``(n, 2)`` centres (pixels) kept inside the frame by reflection (box half-size
    margin)."""
    lo = sizes / 2.0
    hi = np.array([W, H], np.float64) - sizes / 2.0
    # a box larger than the frame is pinned to the frame centre on that axis
    fixed = hi < lo
    lo = np.where(fixed, np.array([W, H]) / 2.0, lo)
    hi = np.where(fixed, np.array([W, H]) / 2.0, hi)
    if start is None:
        start = lo[0] + rng.uniform(0.25, 0.75, 2) * (hi[0] - lo[0])
    c = np.empty((n, 2))
    c[0] = np.clip(start, lo[0], hi[0])
    if motion == "static" or speed == 0:
        c[:] = c[0]
        return np.clip(c, lo, hi)
    ang = rng.uniform(0, 2 * np.pi)
    v = speed * np.array([np.cos(ang), np.sin(ang)])
    rho = 0.9
    kicks = rng.standard_normal((n, 2)) * speed * math.sqrt(1 - rho ** 2)
    for t in range(1, n):
        if motion == "walk":
            v = rho * v + kicks[t]
        p = c[t - 1] + v
        for k in range(2):
            if p[k] < lo[t, k]:
                p[k] = min(2 * lo[t, k] - p[k], hi[t, k])
                v[k] = abs(v[k])
            elif p[k] > hi[t, k]:
                p[k] = max(2 * hi[t, k] - p[k], lo[t, k])
                v[k] = -abs(v[k])
        c[t] = p
    return c


def _to_box(centres: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    return np.concatenate([centres - sizes / 2.0, sizes], axis=1)


# --------------------------------------------------------------------------- sequence

class SyntheticSequence:
    """A synthetic sequence rendered on demand.

    Attributes:
      name: sequence name.
      seed: the generator seed.
      options: the ``SyntheticOptions`` used.
      gt: ``(N, 4)`` float64 visible target box ``x, y, w, h`` (pixels, 0-based corner
        coordinates), NaN where the target is out of view.
      valid: ``(N,)`` bool, False where the target is out of view.
      boxes: ``(N, 4)`` the full (unclipped) target box.
      visibility: ``(N,)`` fraction of the target's area that is visible (in the frame and
        not under the occluder), in [0, 1].
      distractor_boxes, occluder_boxes: ``(N, 4)`` or None.
    """

    def __init__(self, seed: int, n_frames: int, size: tuple[int, int],
                 options: SyntheticOptions):
        if n_frames < 1:
            raise ValueError("n_frames must be >= 1")
        W, H = int(size[0]), int(size[1])
        if W < 8 or H < 8:
            raise ValueError("size must be at least 8 x 8 pixels")
        self.seed = int(seed)
        self.options = options
        self.name = options.name or f"synthetic_{self.seed}"
        self._size = (W, H)
        n = int(n_frames)
        # One stream per component, so switching a challenge on changes only that
        # challenge: the target, its path and the background stay the same.
        def stream(k: int) -> np.random.Generator:
            return np.random.default_rng([self.seed, k])

        rng = stream(0)
        t = np.arange(n, dtype=np.float64)

        # size and scale
        if options.target_size is None:
            base = rng.uniform(24, 56, 2)
        else:
            base = np.asarray(options.target_size, np.float64).reshape(2)
        cycles = rng.uniform(0.5, 1.5)
        log_s = options.scale_change * np.sin(2 * np.pi * cycles * t / max(n, 2))
        sizes = base[None, :] * np.exp(log_s)[:, None]

        centres = _trajectory(rng, n, W, H, sizes, options.motion, options.speed)
        if options.leave_view:
            side = int(stream(1).integers(4))
            out = centres.copy()
            k, far = (0, side == 1) if side < 2 else (1, side == 3)
            lim = W if k == 0 else H
            out[:, k] = (lim + 0.75 * sizes[:, k] + 2) if far else (-0.75 * sizes[:, k] - 2)
            alpha = _ramp(t, 0.55 * n, 0.65 * n) - _ramp(t, 0.75 * n, 0.85 * n)
            centres = (1 - alpha)[:, None] * centres + alpha[:, None] * out
        self.boxes = _to_box(centres, sizes)

        # visible part of the box
        frame_box = np.tile([0.0, 0.0, W, H], (n, 1))
        x0 = np.maximum(self.boxes[:, 0], 0)
        y0 = np.maximum(self.boxes[:, 1], 0)
        x1 = np.minimum(self.boxes[:, 0] + self.boxes[:, 2], W)
        y1 = np.minimum(self.boxes[:, 1] + self.boxes[:, 3], H)
        self.valid = ((x1 - x0) >= 1) & ((y1 - y0) >= 1)
        inside_rows = ((self.boxes[:, 0] >= 0) & (self.boxes[:, 1] >= 0)
                       & (self.boxes[:, 0] + self.boxes[:, 2] <= W)
                       & (self.boxes[:, 1] + self.boxes[:, 3] <= H))
        # rows fully inside keep the exact box (x1 - x0 would add rounding noise)
        self.gt = np.where(inside_rows[:, None], self.boxes,
                           np.stack([x0, y0, x1 - x0, y1 - y0], axis=1))
        self.gt[~self.valid] = np.nan

        # target texture at 1.5x the initial size (magnified only beyond scale 1.5)
        rt = stream(2)
        tex_wh = np.ceil(1.5 * base).astype(int) + 1
        self._tex = _smooth_texture(rt, int(tex_wh[1]), int(tex_wh[0]), (8, 4, 2),
                                    rt.uniform(40, 215, 3), 50.0, chroma=0.8)
        self._bg = _smooth_texture(rt, H, W, (48, 16, 6), rt.uniform(70, 185, 3), 35.0)

        self.distractor_boxes = None
        self._dtex = None
        if options.distractor:
            dstart = np.array([W, H]) - centres[0]  # start on the opposite side
            rd = stream(3)
            dc = _trajectory(rd, n, W, H, sizes, "bounce", max(options.speed, 1.0), dstart)
            self.distractor_boxes = _to_box(dc, sizes)
            self._dtex = np.clip(self._tex * rd.uniform(0.9, 1.1, 3).astype(np.float32),
                                 0, 255)

        self.occluder_boxes = None
        self._otex = None
        occluded = np.zeros(n)
        if options.occlusion:
            tc = int(round(0.35 * (n - 1)))
            osize = np.array([1.3 * sizes[tc, 0], 1.6 * sizes[tc, 1]])
            ro = stream(4)
            direction = 1.0 if ro.uniform() < 0.5 else -1.0
            span = sizes[tc, 0] + osize[0]
            vx = direction * span / max(0.2 * n, 1.0)  # crosses the target in ~20 % of n
            oc = np.stack([centres[tc, 0] + vx * (t - tc), np.full(n, centres[tc, 1])], 1)
            self.occluder_boxes = _to_box(oc, np.tile(osize, (n, 1)))
            self._otex = _smooth_texture(ro, int(np.ceil(osize[1])) + 1,
                                         int(np.ceil(osize[0])) + 1, (10, 4),
                                         ro.uniform(60, 200, 3), 30.0)
            vis_box = np.stack([x0, y0, np.maximum(x1 - x0, 0), np.maximum(y1 - y0, 0)], 1)
            occluded = _inter_area(vis_box, self.occluder_boxes)
        area = self.boxes[:, 2] * self.boxes[:, 3]
        inside = _inter_area(self.boxes, frame_box)
        self.visibility = np.clip((inside - occluded) / area, 0, 1)

        # photometric schedules
        ph = 2 * np.pi * t / max(n, 2)
        tint = stream(5).uniform(0.7, 1.0, 3)
        self._gain = 1 + options.illumination * np.sin(ph)[:, None] * tint[None, :]
        self._gain = np.clip(self._gain, 0.15, 3.0).astype(np.float32)
        bump = _ramp(t, 0.4 * n, 0.5 * n) - _ramp(t, 0.5 * n, 0.6 * n)
        self._blur = options.blur * bump
        vel = np.gradient(centres, axis=0) if n > 1 else np.zeros((n, 2))
        self._blur_angle = np.arctan2(vel[:, 1], vel[:, 0])
        # Sensor noise: one field drawn once; each frame takes a crop at a random offset
        # and flip (a fresh full-frame Gaussian draw per frame costs ~5 ms).
        self._noise = None
        if options.noise > 0:
            self._noise = stream(6).standard_normal(
                (H + _NOISE_PAD, W + _NOISE_PAD, 3), dtype=np.float32) * options.noise

    # -- interface shared with datasets.Sequence
    def __len__(self) -> int:
        return len(self.gt)

    @property
    def size(self) -> tuple[int, int]:
        """``(W, H)`` of every frame, pixels."""
        return self._size

    @property
    def init_box(self) -> np.ndarray:
        """``(4,)`` ground truth of the first frame."""
        return self.gt[0].copy()

    def frame(self, i: int) -> np.ndarray:
        """Render frame ``i`` (0-based; negative counts from the end) as uint8 RGB
        ``(H, W, 3)``; deterministic in ``(seed, i)``."""
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"{self.name}: frame {i} out of range 0..{n - 1}")
        i = i % n
        img = self._bg.copy()
        if self.distractor_boxes is not None:
            _paste(img, self._dtex, self.distractor_boxes[i])
        _paste(img, self._tex, self.boxes[i])
        if self.occluder_boxes is not None:
            _paste(img, self._otex, self.occluder_boxes[i])
        length = self._blur[i]
        if length >= 1.5:
            k = int(math.ceil(length)) | 1
            kern = np.zeros((k, k), np.float32)
            c, r = k // 2, (length - 1) / 2
            dx, dy = r * math.cos(self._blur_angle[i]), r * math.sin(self._blur_angle[i])
            cv2.line(kern, (int(round(c - dx)), int(round(c - dy))),
                     (int(round(c + dx)), int(round(c + dy))), 1.0, 1)
            img = cv2.filter2D(img, -1, kern / kern.sum(), borderType=cv2.BORDER_REFLECT)
        img *= self._gain[i]
        if self._noise is not None:
            H, W = img.shape[:2]
            oy, ox, flip = np.random.default_rng([self.seed, 7, i]).integers(
                0, [_NOISE_PAD + 1, _NOISE_PAD + 1, 4])
            nz = self._noise[oy:oy + H, ox:ox + W]
            img += nz[::-1 if flip & 1 else 1, ::-1 if flip & 2 else 1]
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)

    def __iter__(self) -> Iterator[np.ndarray]:
        """Frames in order (uint8 RGB ``(H, W, 3)``)."""
        for i in range(len(self)):
            yield self.frame(i)

    def __repr__(self) -> str:
        on = [f.name for f in dataclasses.fields(self.options)
              if f.name not in ("name", "noise", "speed", "target_size")
              and getattr(self.options, f.name) not in (False, 0.0, None, "walk")]
        return (f"SyntheticSequence(name={self.name!r}, n={len(self)}, size={self.size}, "
                f"options={on})")


def make_sequence(seed: int, n_frames: int = 100, size: tuple[int, int] = (320, 240),
                  **options) -> SyntheticSequence:
    """Build a deterministic synthetic sequence (frames rendered lazily).

    Args:
      seed: everything (textures, trajectory, noise) derives from it.
      n_frames: number of frames N.
      size: ``(W, H)`` frame size, pixels.
      **options: fields of ``SyntheticOptions`` (``motion``, ``speed``, ``target_size``,
        ``scale_change``, ``occlusion``, ``distractor``, ``illumination``, ``blur``,
        ``leave_view``, ``noise``, ``name``); unknown names raise ``TypeError``.

    Returns:
      ``SyntheticSequence`` with ``gt`` ``(N, 4)`` x, y, w, h, ``valid`` ``(N,)``.
    """
    return SyntheticSequence(seed, n_frames, size, SyntheticOptions(**options))


def _fmt(v: float) -> str:
    if not np.isfinite(v):
        return "NaN"
    s = f"{v:.4f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def write_sequence(seq, out_dir: Union[str, os.PathLike], ext: str = "jpg",
                   quality: int = 95) -> Path:
    """Write any sequence (``frame(i)``, ``gt``, ``len``) as an OTB-layout folder:
    ``out_dir/img/0001.jpg ...`` and ``out_dir/groundtruth_rect.txt`` (comma-separated
    ``x,y,w,h`` as in ``seq.gt``, NaN rows written as ``NaN,NaN,NaN,NaN``).

    Args:
      seq: the sequence.
      out_dir: folder to create (parents too); existing files are overwritten.
      ext: ``"jpg"`` or ``"png"`` (lossless).
      quality: JPEG quality, 0-100.

    Returns:
      ``Path(out_dir)``, loadable with ``datasets.load_otb`` / ``load_sequence``.
    """
    out = Path(out_dir)
    img_dir = out / "img"
    img_dir.mkdir(parents=True, exist_ok=True)
    ext = ext.lower().lstrip(".")
    if ext not in ("jpg", "jpeg", "png"):
        raise ValueError(f"ext must be jpg or png, got {ext!r}")
    n = len(seq)
    digits = max(4, len(str(n)))
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if ext in ("jpg", "jpeg") else []
    for i in range(n):
        f = img_dir / f"{i + 1:0{digits}d}.{ext}"
        if not cv2.imwrite(str(f), np.ascontiguousarray(seq.frame(i)[:, :, ::-1]), params):
            raise OSError(f"cannot write {f}")
    gt = np.asarray(seq.gt, dtype=np.float64)
    lines = [",".join(_fmt(v) for v in row) for row in gt]
    (out / "groundtruth_rect.txt").write_text("\n".join(lines) + "\n")
    return out


def write_smoke_sequences(root: Union[str, os.PathLike], seeds=(1, 2), n_frames: int = 30) -> Path:
    """Small sequences ``syn<seed>`` (128×96, a 24×24 target) written under ``root``: the
    training sequences of ``experiments/configs/policy_smoke.py``, written by ``make smoke``
    and the tests. Returns ``Path(root)``."""
    root = Path(root)
    for s in seeds:
        write_sequence(make_sequence(s, n_frames=n_frames, size=(128, 96), target_size=(24, 24),
                                     name=f"syn{s}"), root / f"syn{s}")
    return root
