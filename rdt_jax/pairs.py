"""Training pairs for the matching networks: (template, search, 31×31 Gaussian target).

Pure numpy / OpenCV on the host (no JAX), so pair generation runs in a background thread
beside the jitted training step.

Geometry follows the matcher being trained (``Geometry.from_matcher``): the template crop
is ``matcher.template_window(box)`` resampled to ``template_size``, the search crop is
``matcher.search_window(box, scale)`` (shifted) resampled to ``search_size``, both with
point-sampled bilinear interpolation and the frame's mean colour outside the frame,
exactly as ``crops.crop`` does while tracking (tested against it).

Sources (mixed per pair with the weights of ``PairOptions``):

- ``sequence``: template from frame t of a training sequence, search from frame
  ``t + Δ`` (``|Δ| <= max_gap``, either direction) around that frame's ground truth, with
  the search window randomly scaled (log-uniform in ``[1/scale_jitter, scale_jitter]``)
  and shifted so the target falls anywhere on the map (uniform over ``shift_jitter`` of the
  map's span) or, with ``center_prob``, near the centre as in tracking.
- ``still``: a random patch (not the annotated target) of a still image -- frames of the
  training sequences and the sample images shipped with matplotlib -- as the "target",
  and a randomly warped copy of the image (rotation, scale, shear, translation) as the
  search image, so every frame yields many distinct pairs.
- synthetic sequences (``synthetic.make_sequence``) enter as extra ``sequence`` sources.

Augmentation: colour jitter (per-crop brightness, contrast, saturation, per-channel gain),
grayscale (both crops), horizontal flips (both crops), blur (Gaussian or motion), random
erasing and pasted distractors (patches of other images) in the search crop, and a small
fraction of negative pairs (template of another image, all-zero target).

Determinism: pair ``i`` of batch ``step`` draws from ``np.random.default_rng([seed,
step, i])`` only, so a batch depends on ``(seed, step)`` alone, whatever thread made it
and whenever: resuming at step k reproduces the uninterrupted run exactly.

To keep the frames in memory, every annotated frame is stored once as a *region*: the
window ``(cx, cy, 2R·w, 2R·h)`` around its ground truth resampled to ``P×P``, with its
mean colour; crops are then one affine warp of that region. ``P = 2R × px_per_box`` (the
scale of the matcher's crops) capped at ``load_sources(max_region=256)``: the cap binds for
matchers with large crops (``xcorr_nano``: about 35 of the 64 pixels per target side its
crops have, so its training crops are upsampled about 1.8×; ``ycnn``: 53 of 60), not for
``xcorr`` or ``ncc``. Regions cover every window the sampler
can ask for; outside a region the frame's mean colour is used, as it is outside a frame.
"""
from __future__ import annotations

import dataclasses
import math
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import cv2
import numpy as np

from rdt_jax import datasets, metrics

__all__ = ["Geometry", "PairOptions", "Batch", "RegionCache", "StillSet", "PairSampler",
           "gaussian_map", "box_iou_np", "target_cell", "load_sources", "matplotlib_stills"]


# --------------------------------------------------------------------------- geometry

@dataclasses.dataclass(frozen=True)
class Geometry:
    """The matcher's crop geometry (see ``matchers.base.Matcher``)."""

    template_size: int
    search_size: int
    map_size: int
    template_context: float
    search_factor: float
    map_span: float

    @classmethod
    def from_matcher(cls, m) -> "Geometry":
        return cls(int(m.template_size), int(m.search_size), int(m.map_size),
                   float(m.template_context), float(m.search_factor), float(m.map_span))

    def template_window(self, box: np.ndarray) -> np.ndarray:
        """``(cx, cy, w, h)`` -> template window, as ``Matcher.template_window``."""
        s = 1.0 + self.template_context
        return np.array([box[0], box[1], box[2] * s, box[3] * s])

    def search_window(self, box: np.ndarray, scale: float = 1.0) -> np.ndarray:
        """``(cx, cy, w, h)`` -> search window, as ``Matcher.search_window``."""
        f = self.search_factor * scale
        return np.array([box[0], box[1], box[2] * f, box[3] * f])

    @property
    def px_per_box(self) -> float:
        """Pixels per target side in the finer of the two crops."""
        return max(self.template_size / (1.0 + self.template_context),
                   self.search_size / self.search_factor)


def target_cell(target_xy: np.ndarray, window: np.ndarray, geo: Geometry) -> np.ndarray:
    """Map coordinates ``(col, row)`` (cells, continuous) of a frame point in a search window.

    Inverse of ``Matcher.peak_offset``: offset ``(p - centre) / size`` in units of the
    crop's side, ``cell = (offset / map_span + 0.5) · (map_size - 1)``.
    """
    off = (np.asarray(target_xy, np.float64) - window[:2]) / window[2:]
    return (off / geo.map_span + 0.5) * (geo.map_size - 1)


def box_iou_np(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two centre-form boxes ``(cx, cy, w, h)`` (``metrics.iou`` of their x, y, w, h)."""
    def xywh(c):
        c = np.asarray(c, np.float64)
        return np.concatenate([c[:2] - c[2:] / 2, c[2:]])
    return float(metrics.iou(xywh(a), xywh(b))[0])


def scale_height(window: np.ndarray, wh: np.ndarray, geo: Geometry, power: float) -> float:
    """``min(m, 1/m) ** power``, ``m`` the search window's side over
    ``search_factor`` times the target's (``wh``): 1 when the target fills the search crop
    as the template's box fills the template, less when it is seen larger or smaller."""
    m = math.sqrt(float(window[2] * window[3])) / (
        geo.search_factor * math.sqrt(float(wh[0] * wh[1])))
    return float(min(m, 1.0 / m) ** power)


def gaussian_map(cell_xy: np.ndarray, n: int, sigma: float) -> np.ndarray:
    """``(n, n)`` float32 Gaussian of std ``sigma`` cells centred at ``(col, row)``, peak 1."""
    g = np.arange(n, dtype=np.float32)
    gx = np.exp(-0.5 * ((g - cell_xy[0]) / sigma) ** 2)
    gy = np.exp(-0.5 * ((g - cell_xy[1]) / sigma) ** 2)
    return (gy[:, None] * gx[None, :]).astype(np.float32)


def _warp(img: np.ndarray, a: np.ndarray, size: int, fill) -> np.ndarray:
    """Resample ``img`` to ``(size, size, 3)`` float32 by the affine map ``a`` (2×3) from
    output continuous coordinates (pixel j covers [j, j+1)) to source continuous
    coordinates, bilinear, ``fill`` outside."""
    m = a.astype(np.float64).copy()
    # continuous -> cv2 index coordinates on both sides: src_idx = A (dst_idx + .5) - .5
    m[:, 2] = m[:, 2] + 0.5 * (m[:, 0] + m[:, 1]) - 0.5
    out = cv2.warpAffine(img, m, (size, size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_CONSTANT,
                         borderValue=tuple(float(v) for v in fill))
    return out.astype(np.float32)


def _window_affine(window: np.ndarray, size: int) -> np.ndarray:
    """Affine from crop coordinates (``size`` px) to frame coordinates of ``window``."""
    cx, cy, w, h = window
    return np.array([[w / size, 0.0, cx - w / 2], [0.0, h / size, cy - h / 2]])


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a ∘ b`` for 2×3 affines (apply b first)."""
    a3 = np.vstack([a, [0, 0, 1]])
    b3 = np.vstack([b, [0, 0, 1]])
    return (a3 @ b3)[:2]


def _invert(a: np.ndarray) -> np.ndarray:
    return cv2.invertAffineTransform(a.astype(np.float64))


# --------------------------------------------------------------------------- options

@dataclasses.dataclass(frozen=True)
class PairOptions:
    """How pairs are drawn (every field is a config value, ``experiments/configs``)."""

    sigma: float = 1.5               # Gaussian target std, map cells
    max_gap: int = 100               # |Δ| frames between template and search frame
    scale_jitter: float = 1.25       # search window scale, log-uniform in [1/s, s]
    shift_jitter: float = 0.9        # target uniform over this fraction of the map span
    center_prob: float = 0.3         # near the centre (std 0.1 of the span), as tracking; else uniform
    p_sequence: float = 0.6          # source weights (normalised)
    p_still: float = 0.4
    p_negative: float = 0.05         # template from another image, target all zero
    # misaligned templates (off by default): with probability ``p_misalign`` a sequence
    # pair's template is cropped from a box shifted by up to ``misalign_shift`` target sides
    # (and rescaled by up to ``misalign_scale``), and its target peaks where that crop's
    # content sits in the search frame with height IoU(shifted box, true box), so a
    # template cut from a drifted box answers with a lower peak (what ``ml`` compares)
    p_misalign: float = 0.0
    misalign_shift: float = 0.5
    misalign_scale: float = 1.25
    # |Δ| cap for misaligned pairs (0: ``max_gap``): a small cap pits recently cut, drifted
    # templates (which match the current frame's appearance) against the initial one
    misalign_gap: int = 0
    # scale-aware targets (off by default): each target's height is multiplied by
    # min(m, 1/m) ** scale_power, m the search window's side over the side that shows the
    # target at the template's scale (the scale jitter, over a still pair's warp scale), so
    # the peak falls with the scale mismatch the tracker's scale search compares (2: the
    # IoU of two concentric boxes of that size ratio)
    scale_power: float = 0.0
    # reference templates (off by default): each pair also carries the true box's crop at
    # another frame of its sequence, |Δ| ≤ ``max_gap`` from the template's (at the
    # template's own frame with probability ``p_ref_self``; a still pair's own template),
    # as the pool's initial template is to a later one (``XCorrNanoMatcher(ref_quality)``)
    with_ref: bool = False
    p_ref_self: float = 0.25
    # augmentation
    colour_jitter: float = 0.25      # brightness / contrast / saturation amplitude
    p_gray: float = 0.1
    p_flip: float = 0.5
    p_blur: float = 0.2
    p_erase: float = 0.3
    p_distractor: float = 0.3
    # still pairs' warp
    rotate_deg: float = 15.0
    warp_scale: float = 1.15
    shear: float = 0.1
    augment: bool = True             # False: clean pairs (validation)


# --------------------------------------------------------------------------- sources

def _xywh_to_c(b: np.ndarray) -> np.ndarray:
    return np.array([b[0] + b[2] / 2, b[1] + b[3] / 2, b[2], b[3]], np.float64)


class RegionCache:
    """Every annotated frame of some sequences, as a region around its ground truth.

    Attributes:
      regions: ``(F, P, P, 3)`` uint8, frame ``k``'s window ``(cx, cy, 2R w, 2R h)``.
      boxes: ``(F, 4)`` float64 ground truth ``(cx, cy, w, h)``, frame pixels.
      fills: ``(F, 3)`` float32 mean colour of each whole frame.
      seq_start, seq_len: ``(S,)`` int, frames of sequence ``s`` are
        ``seq_start[s] : seq_start[s] + seq_len[s]`` (valid frames only, in order).
      frame_index: ``(F,)`` the frame's index in its sequence.
      names: sequence names.
      radius: R (half-extent in target sides); size: P.
    """

    def __init__(self, regions, boxes, fills, seq_start, seq_len, frame_index, names,
                 radius: float, size: int):
        self.regions = regions
        self.boxes = boxes
        self.fills = fills
        self.seq_start = np.asarray(seq_start, np.int64)
        self.seq_len = np.asarray(seq_len, np.int64)
        self.frame_index = np.asarray(frame_index, np.int64)
        self.names = list(names)
        self.radius = float(radius)
        self.size = int(size)

    def __len__(self) -> int:
        return len(self.boxes)

    @staticmethod
    def region_of(frame: np.ndarray, box_c: np.ndarray, radius: float, size: int):
        """``(P, P, 3)`` uint8 region and ``(3,)`` fill of one frame (point-sampled)."""
        fill = frame.reshape(-1, 3).mean(0).astype(np.float32)
        win = np.array([box_c[0], box_c[1], 2 * radius * box_c[2], 2 * radius * box_c[3]])
        reg = _warp(frame, _window_affine(win, size), size, fill)
        return np.clip(reg + 0.5, 0, 255).astype(np.uint8), fill

    @classmethod
    def build(cls, sequences: Sequence, radius: float, size: int, max_frames: int = 0,
              threads: int = 2) -> "RegionCache":
        """Decode every valid frame of ``sequences`` once (``threads`` decoders)."""
        jobs = []
        seq_start, seq_len, names = [], [], []
        for seq in sequences:
            idx = [i for i in range(len(seq)) if seq.valid[i]]
            if max_frames:
                idx = idx[:max_frames]
            seq_start.append(len(jobs))
            seq_len.append(len(idx))
            names.append(seq.name)
            jobs += [(seq, i) for i in idx]
        regions = np.zeros((len(jobs), size, size, 3), np.uint8)
        boxes = np.zeros((len(jobs), 4))
        fills = np.zeros((len(jobs), 3), np.float32)

        def work(k):
            seq, i = jobs[k]
            b = _xywh_to_c(seq.gt[i])
            regions[k], fills[k] = cls.region_of(seq.frame(i), b, radius, size)
            boxes[k] = b

        with ThreadPoolExecutor(max(1, threads)) as ex:
            list(ex.map(work, range(len(jobs))))
        return cls(regions, boxes, fills, seq_start, seq_len, [j[1] for j in jobs], names,
                   radius, size)

    def crop(self, k: int, window: np.ndarray, size: int, pre: Optional[np.ndarray] = None,
             flip: bool = False) -> np.ndarray:
        """Crop ``window`` (frame pixels, centre form) of frame ``k`` to ``size``.

        ``pre`` (2×3) maps frame coordinates before the lookup (unused for sequences).
        ``flip`` mirrors the crop horizontally.
        """
        b = self.boxes[k]
        r, p = self.radius, self.size
        # frame -> region coordinates
        to_reg = np.array([[p / (2 * r * b[2]), 0.0, -(b[0] - r * b[2]) * p / (2 * r * b[2])],
                           [0.0, p / (2 * r * b[3]), -(b[1] - r * b[3]) * p / (2 * r * b[3])]])
        a = _window_affine(window, size)
        if flip:
            a = _compose(a, np.array([[-1.0, 0.0, size], [0.0, 1.0, 0.0]]))
        if pre is not None:
            a = _compose(pre, a)
        return _warp(self.regions[k], _compose(to_reg, a), size, self.fills[k])


class StillSet:
    """Still images (uint8 RGB, longest side at most ``max_side``) for random-patch pairs."""

    def __init__(self, images: List[np.ndarray]):
        self.images = images
        self.fills = [im.reshape(-1, 3).mean(0).astype(np.float32) for im in images]

    def __len__(self) -> int:
        return len(self.images)

    @staticmethod
    def shrink(img: np.ndarray, max_side: int) -> np.ndarray:
        s = max_side / max(img.shape[:2])
        if s >= 1:
            return np.ascontiguousarray(img)
        return cv2.resize(img, (max(8, round(img.shape[1] * s)), max(8, round(img.shape[0] * s))),
                          interpolation=cv2.INTER_AREA)

    @classmethod
    def from_sequences(cls, sequences: Sequence, every: int = 10, max_side: int = 320,
                       extra: Sequence[np.ndarray] = (), threads: int = 2) -> "StillSet":
        jobs = [(s, i) for s in sequences for i in range(0, len(s), max(1, every))]

        def work(j):
            s, i = j
            return cls.shrink(s.frame(i), max_side)

        with ThreadPoolExecutor(max(1, threads)) as ex:
            imgs = list(ex.map(work, jobs))
        imgs += [cls.shrink(np.asarray(e, np.uint8), max_side) for e in extra]
        return cls(imgs)


def matplotlib_stills() -> List[np.ndarray]:
    """Real photographs shipped inside matplotlib's sample data (``grace_hopper.jpg``)."""
    out = []
    try:
        import matplotlib
        d = Path(matplotlib.get_data_path()) / "sample_data"
        for name in ("grace_hopper.jpg",):
            p = d / name
            if p.is_file():
                out.append(datasets.read_frame(p))
    except Exception:  # pragma: no cover - optional extra images
        pass
    return out


# --------------------------------------------------------------------------- batches

@dataclasses.dataclass
class Batch:
    """One batch of pairs (host numpy arrays).

    templates: ``(B, T, T, 3)`` float32 in [0, 255]; searches: ``(B, S, S, 3)``;
    targets: ``(B, m, m)`` float32 Gaussian maps (all zero for negatives);
    cells: ``(B, 2)`` true ``(col, row)`` map coordinates (NaN for negatives);
    heights: ``(B,)`` peak of each target map (1, the template's IoU when misaligned, 0
    for negatives; times ``scale_height`` when ``scale_power`` > 0);
    cell_px: ``(B, 2)`` frame pixels per map cell along x and y (for peak errors in pixels);
    box_wh: ``(B, 2)`` target size in frame pixels;
    refs: ``(B, T, T, 3)`` reference templates (``PairOptions.with_ref``; else None).
    """

    templates: np.ndarray
    searches: np.ndarray
    targets: np.ndarray
    cells: np.ndarray
    cell_px: np.ndarray
    box_wh: np.ndarray
    heights: Optional[np.ndarray] = None
    refs: Optional[np.ndarray] = None

    def arrays(self) -> dict:
        """The arrays the jitted step sees (``refs`` only when drawn)."""
        out = {"templates": self.templates, "searches": self.searches, "targets": self.targets}
        if self.refs is not None:
            out["refs"] = self.refs
        return out


class PairSampler:
    """Draws deterministic batches from a ``RegionCache`` and a ``StillSet``."""

    def __init__(self, geo: Geometry, opts: PairOptions, cache: Optional[RegionCache],
                 stills: Optional[StillSet], seed: int = 0):
        self.geo = geo
        self.opts = opts
        self.cache = cache if cache is not None and len(cache) else None
        self.stills = stills if stills is not None and len(stills) else None
        self.seed = int(seed)
        if self.cache is None and self.stills is None:
            raise ValueError("PairSampler needs sequences or stills")
        if self.cache is not None:
            w = np.sqrt(np.maximum(self.cache.seq_len - 1, 0).astype(np.float64))
            self._seq_p = w / w.sum() if w.sum() > 0 else None
        else:
            self._seq_p = None
        ps = opts.p_sequence if self._seq_p is not None else 0.0
        pt = opts.p_still if self.stills is not None else 0.0
        if ps + pt <= 0:
            ps = 1.0 if self._seq_p is not None else 0.0
            pt = 1.0 - ps
        self._p_seq = ps / (ps + pt)

    # ----- public
    def batch(self, step: int, size: int) -> Batch:
        """Batch ``step`` of ``size`` pairs; a pure function of ``(seed, step, size)``."""
        g = self.geo
        out = [self.pair(np.random.default_rng([self.seed, int(step), i])) for i in range(size)]
        t = np.stack([o[0] for o in out])
        s = np.stack([o[1] for o in out])
        cells = np.stack([o[2] for o in out])
        heights = np.array([o[5] if np.all(np.isfinite(c)) else 0.0
                            for o, c in zip(out, cells)], np.float32)
        targets = np.stack([
            h * gaussian_map(c, g.map_size, self.opts.sigma) if np.all(np.isfinite(c))
            else np.zeros((g.map_size, g.map_size), np.float32) for c, h in zip(cells, heights)])
        refs = np.stack([o[6] for o in out]) if self.opts.with_ref else None
        return Batch(t, s, targets, cells.astype(np.float32),
                     np.stack([o[3] for o in out]).astype(np.float32),
                     np.stack([o[4] for o in out]).astype(np.float32), heights, refs)

    def pair(self, rng: np.random.Generator):
        """One pair: ``(template, search, cell (2,), cell_px (2,), box_wh (2,), height)``,
        plus the reference template when ``with_ref`` (drawn last: the rest of the stream
        is the same either way)."""
        o, g = self.opts, self.geo
        use_seq = self._seq_p is not None and rng.uniform() < self._p_seq
        flip = o.augment and rng.uniform() < o.p_flip
        height = 1.0
        seq_at = None
        if use_seq:
            misalign = o.augment and o.p_misalign > 0 and rng.uniform() < o.p_misalign
            tmpl, search, tgt, win, wh, height, seq_at = self._sequence_pair(rng, flip, misalign)
        else:
            tmpl, search, tgt, win, wh = self._still_pair(rng, flip)
        clean = tmpl
        cell = target_cell(tgt, win, g)
        if flip:
            cell[0] = (g.map_size - 1) - cell[0]
        if o.augment and rng.uniform() < o.p_negative:
            tmpl = self._random_patch(rng, g.template_size)
            cell = np.array([np.nan, np.nan])
        if o.augment:
            tmpl, search = self._augment(rng, tmpl, search, cell)
        cell_px = win[2:] * g.map_span / (g.map_size - 1)
        if o.scale_power > 0:
            height *= scale_height(win, wh, g, o.scale_power)
        if not o.with_ref:
            return tmpl, search, cell, cell_px, wh, float(height)
        return tmpl, search, cell, cell_px, wh, float(height), \
            self._reference(rng, seq_at, clean, flip)

    def _reference(self, rng, seq_at, clean: np.ndarray, flip: bool) -> np.ndarray:
        """The reference template: the true box at another frame of the pair's sequence
        (``seq_at = (s, t)``), or the pair's own unaugmented, aligned template."""
        o, c, g = self.opts, self.cache, self.geo
        if seq_at is None:
            return clean
        s, r = seq_at
        if rng.uniform() >= o.p_ref_self:
            r = int(np.clip(r + int(rng.integers(-o.max_gap, o.max_gap + 1)), 0,
                            int(c.seq_len[s]) - 1))
        k = int(c.seq_start[s] + r)
        return c.crop(k, g.template_window(c.boxes[k]), g.template_size, flip=flip)

    # ----- sources
    def _search_window(self, rng, box: np.ndarray) -> np.ndarray:
        """A jittered search window for a target at ``box`` (centre form)."""
        o, g = self.opts, self.geo
        sc = math.exp(rng.uniform(-1, 1) * math.log(max(o.scale_jitter, 1.0)))
        win = g.search_window(box, sc)
        half = 0.5 * g.map_span
        if rng.uniform() < o.center_prob:
            off = np.clip(rng.normal(0, 0.2 * half, 2), -half * o.shift_jitter, half * o.shift_jitter)
        else:
            off = rng.uniform(-1, 1, 2) * half * o.shift_jitter
        win[:2] = box[:2] - off * win[2:]      # target sits at offset `off` of the crop's side
        return win

    def _sequence_pair(self, rng, flip, misalign: bool = False):
        c, g, o = self.cache, self.geo, self.opts
        s = int(rng.choice(len(self._seq_p), p=self._seq_p))
        n = int(c.seq_len[s])
        t = int(rng.integers(n))
        gap = o.misalign_gap if (misalign and o.misalign_gap > 0) else o.max_gap
        d = int(rng.integers(-gap, gap + 1)) if n > 1 else 0
        u = int(np.clip(t + d, 0, n - 1))
        kt, ku = int(c.seq_start[s] + t), int(c.seq_start[s] + u)
        bt, bu = c.boxes[kt], c.boxes[ku].copy()
        height = 1.0
        if misalign:
            # the template is cut from a drifted box; its content sits at the same
            # relative offset from the target in the search frame
            rel = rng.uniform(-1, 1, 2) * o.misalign_shift
            sc = math.exp(rng.uniform(-1, 1) * math.log(max(o.misalign_scale, 1.0)))
            tb = np.concatenate([bt[:2] + rel * bt[2:], bt[2:] * sc])
            height = box_iou_np(tb, bt)
            bu[:2] = bu[:2] + rel * bu[2:]
        else:
            tb = bt
        tmpl = c.crop(kt, g.template_window(tb), g.template_size, flip=flip)
        win = self._search_window(rng, bu)
        search = c.crop(ku, win, g.search_size, flip=flip)
        return tmpl, search, bu[:2], win, bu[2:], height, (s, t)

    def _random_box(self, rng, img_hw) -> np.ndarray:
        h_img, w_img = img_hw
        side = rng.uniform(0.06, 0.3) * min(h_img, w_img) * 1.3
        ar = math.exp(rng.uniform(-1, 1) * math.log(2.0))
        w, h = side * math.sqrt(ar), side / math.sqrt(ar)
        w, h = min(w, 0.8 * w_img), min(h, 0.8 * h_img)
        cx = rng.uniform(w / 2, w_img - w / 2)
        cy = rng.uniform(h / 2, h_img - h / 2)
        return np.array([cx, cy, max(w, 6.0), max(h, 6.0)])

    def _still_pair(self, rng, flip):
        st, g, o = self.stills, self.geo, self.opts
        if st is None:
            return self._cache_patch_pair(rng, flip)
        k = int(rng.integers(len(st)))
        img, fill = st.images[k], st.fills[k]
        box = self._random_box(rng, img.shape[:2])
        tmpl_a = _window_affine(g.template_window(box), g.template_size)
        if flip:
            tmpl_a = _compose(tmpl_a, np.array([[-1.0, 0, g.template_size], [0, 1.0, 0]]))
        tmpl = _warp(img, tmpl_a, g.template_size, fill)
        # warp W: original -> warped image, about the box centre
        ang = math.radians(rng.uniform(-o.rotate_deg, o.rotate_deg))
        sc = math.exp(rng.uniform(-1, 1) * math.log(max(o.warp_scale, 1.0)))
        sh = rng.uniform(-o.shear, o.shear)
        lin = sc * np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]]) \
            @ np.array([[1.0, sh], [0.0, 1.0]])
        move = rng.normal(0, 0.3, 2) * box[2:]
        c = box[:2]
        wm = np.hstack([lin, (c + move - lin @ c)[:, None]])
        new_c = c + move
        new_wh = box[2:] * sc
        win = self._search_window(rng, np.concatenate([new_c, box[2:]]))
        a = _window_affine(win, g.search_size)
        if flip:
            a = _compose(a, np.array([[-1.0, 0, g.search_size], [0, 1.0, 0]]))
        search = _warp(img, _compose(_invert(wm), a), g.search_size, fill)
        return tmpl, search, new_c, win, new_wh

    def _cache_patch_pair(self, rng, flip):
        # no stills: a random patch of a cached region, seen at another frame's jitter
        return self._sequence_pair(rng, flip)[:5]

    def _random_patch(self, rng, size: int) -> np.ndarray:
        """A crop of some other image (negatives and distractors)."""
        if self.stills is not None and (self.cache is None or rng.uniform() < 0.5):
            k = int(rng.integers(len(self.stills)))
            img = self.stills.images[k]
            box = self._random_box(rng, img.shape[:2])
            return _warp(img, _window_affine(self.geo.template_window(box), size), size,
                         self.stills.fills[k])
        c = self.cache
        k = int(rng.integers(len(c)))
        b = c.boxes[k].copy()
        b[:2] += rng.uniform(-1, 1, 2) * b[2:] * (c.radius - 1)
        return c.crop(k, self.geo.template_window(b), size)

    # ----- augmentation
    def _colour(self, rng, x: np.ndarray) -> np.ndarray:
        a = self.opts.colour_jitter
        gain = 1 + rng.uniform(-a, a) + rng.uniform(-a / 3, a / 3, 3)
        bias = rng.uniform(-a, a) * 60
        mean = x.mean()
        contrast = 1 + rng.uniform(-a, a)
        gray = x.mean(-1, keepdims=True)
        sat = 1 + rng.uniform(-a, a)
        x = gray + (x - gray) * sat
        x = (x - mean) * contrast + mean
        return np.clip(x * gain + bias, 0, 255)

    def _blur(self, rng, x: np.ndarray) -> np.ndarray:
        if rng.uniform() < 0.5:
            s = rng.uniform(0.5, 2.0)
            return cv2.GaussianBlur(x, (0, 0), s)
        k = int(rng.integers(3, 10)) | 1
        kern = np.zeros((k, k), np.float32)
        ang = rng.uniform(0, np.pi)
        c = k // 2
        dx, dy = c * math.cos(ang), c * math.sin(ang)
        cv2.line(kern, (int(round(c - dx)), int(round(c - dy))),
                 (int(round(c + dx)), int(round(c + dy))), 1.0, 1)
        return cv2.filter2D(x, -1, kern / kern.sum(), borderType=cv2.BORDER_REFLECT)

    def _augment(self, rng, tmpl, search, cell):
        o, g = self.opts, self.geo
        tmpl = self._colour(rng, tmpl)
        search = self._colour(rng, search)
        if rng.uniform() < o.p_gray:
            tmpl = np.repeat(tmpl.mean(-1, keepdims=True), 3, -1)
            search = np.repeat(search.mean(-1, keepdims=True), 3, -1)
        if rng.uniform() < o.p_blur:
            search = self._blur(rng, search)
        if rng.uniform() < o.p_blur * 0.5:
            tmpl = self._blur(rng, tmpl)
        S = g.search_size
        # target position in search pixels (for keeping distractors off it)
        if np.all(np.isfinite(cell)):
            tpix = (cell / (g.map_size - 1) - 0.5) * g.map_span * S + S / 2
        else:
            tpix = np.array([-1e9, -1e9])
        tsz = S / g.search_factor          # nominal target side in search pixels
        if rng.uniform() < o.p_distractor:
            d = int(np.clip(tsz * rng.uniform(0.7, 1.3), 8, S // 2))
            patch = self._random_patch(rng, g.template_size)
            patch = cv2.resize(patch, (d, d), interpolation=cv2.INTER_LINEAR)
            for _ in range(10):
                xy = rng.uniform(0, S - d, 2)
                if np.linalg.norm(xy + d / 2 - tpix) > 0.8 * tsz:
                    x0, y0 = int(xy[0]), int(xy[1])
                    search = search.copy()
                    search[y0:y0 + d, x0:x0 + d] = patch
                    break
        if rng.uniform() < o.p_erase:
            eh, ew = (rng.uniform(0.1, 0.4, 2) * S).astype(int) + 1
            y0, x0 = int(rng.integers(0, S - eh + 1)), int(rng.integers(0, S - ew + 1))
            search = search.copy()
            search[y0:y0 + eh, x0:x0 + ew] = rng.uniform(0, 255, 3).astype(np.float32) \
                if rng.uniform() < 0.5 else rng.uniform(0, 255, (eh, ew, 3)).astype(np.float32)
        return tmpl.astype(np.float32), search.astype(np.float32)


# --------------------------------------------------------------------------- loading

def region_radius(geo: Geometry, opts: PairOptions) -> float:
    """Half-extent R (target sides) a region needs so every sampled window fits."""
    s = max(opts.scale_jitter, 1.0)
    search = 0.5 * geo.search_factor * s * (1.0 + geo.map_span * max(opts.shift_jitter, 0.5))
    tmpl = 0.5 * (1.0 + geo.template_context)
    if opts.p_misalign > 0:      # misaligned pairs move both windows by up to misalign_shift
        shift = max(opts.misalign_shift, 0.0)
        search += shift
        tmpl = tmpl * max(opts.misalign_scale, 1.0) + shift
    return max(search, tmpl) + 0.05


def load_sources(paths: Sequence, geo: Geometry, opts: PairOptions, max_region: int = 256,
                 still_every: int = 10, synthetic: int = 0, synthetic_frames: int = 60,
                 max_frames: int = 0, extra_stills: bool = True, threads: int = 2,
                 seed: int = 0, cache_dir=None) -> Tuple[Optional[RegionCache], Optional[StillSet]]:
    """Load sequences (paths) plus ``synthetic`` generated ones into a cache and stills.

    The region side P is ``2R × px_per_box`` pixels, capped at ``max_region``. With
    ``cache_dir``, the decoded regions and stills are kept there (keyed by everything they
    depend on) and memory-mapped by the next run, which then starts in seconds.
    """
    import hashlib
    import json
    radius = region_radius(geo, opts)
    size = int(min(max_region, math.ceil(2 * radius * geo.px_per_box)))
    key = hashlib.sha1(json.dumps([[str(Path(p).resolve()) for p in paths], radius, size,
                                   still_every, synthetic, synthetic_frames, max_frames,
                                   extra_stills, seed, opts.p_still > 0, 1]).encode()).hexdigest()[:16]
    if cache_dir is not None:
        d = Path(cache_dir) / key
        if (d / "done").is_file():
            m = np.load(d / "meta.npz", allow_pickle=False)
            cache = None
            if (d / "regions.npy").is_file():
                cache = RegionCache(np.load(d / "regions.npy", mmap_mode="r"), m["boxes"],
                                    m["fills"], m["seq_start"], m["seq_len"], m["frame_index"],
                                    [str(n) for n in m["names"]], float(m["radius"]), int(m["size"]))
            stills = None
            if (d / "stills.npz").is_file():
                z = np.load(d / "stills.npz")
                stills = StillSet([z[f"s{i}"] for i in range(len(z.files))])
            return cache, stills
        cache, stills = load_sources(paths, geo, opts, max_region, still_every, synthetic,
                                     synthetic_frames, max_frames, extra_stills, threads, seed)
        d.mkdir(parents=True, exist_ok=True)
        if cache is not None:
            np.save(d / "regions.npy", cache.regions)
            np.savez(d / "meta.npz", boxes=cache.boxes, fills=cache.fills,
                     seq_start=cache.seq_start, seq_len=cache.seq_len,
                     frame_index=cache.frame_index, names=np.asarray(cache.names),
                     radius=cache.radius, size=cache.size)
        else:
            np.savez(d / "meta.npz")
        if stills is not None:
            np.savez(d / "stills.npz", **{f"s{i}": im for i, im in enumerate(stills.images)})
        (d / "done").write_text(key)
        return cache, stills
    from rdt_jax import synthetic as synth
    seqs = []
    for p in paths:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", datasets.DatasetWarning)
            seqs.append(datasets.load_sequence(p))
    for k in range(synthetic):
        r = np.random.default_rng([seed, 99, k])
        seqs.append(synth.make_sequence(
            10_000 + 97 * seed + k, n_frames=synthetic_frames, size=(320, 240),
            scale_change=float(r.uniform(0, 0.3)), illumination=float(r.uniform(0, 0.4)),
            distractor=bool(r.uniform() < 0.3), occlusion=bool(r.uniform() < 0.2),
            blur=float(r.uniform(0, 6)), noise=float(r.uniform(0, 6)),
            speed=float(r.uniform(1, 5))))
    cache = RegionCache.build(seqs, radius, size, max_frames=max_frames, threads=threads) \
        if seqs else None
    real = [s for s in seqs[: len(paths)]]
    stills = None
    if opts.p_still > 0 and (real or extra_stills):
        stills = StillSet.from_sequences(real, every=still_every,
                                         extra=matplotlib_stills() if extra_stills else (),
                                         threads=threads)
        if not len(stills):
            stills = None
    return cache, stills
