"""Checks of a given box (``x, y, w, h`` in pixels, top-left) against its image: numpy only,
so that the command line reports a bad box without importing JAX. ``rdt_jax.api``
re-exports them."""
from __future__ import annotations

import numpy as np

from rdt_jax.errors import InputError


def _fmt_box(b) -> str:
    return "(" + ", ".join(f"{float(v):g}" for v in b) + ")"


MIN_BOX_SIDE = 1e-3     # a given box's smallest side: 0.001 px, the boxes file's last decimal


def flat_target(img: np.ndarray, box: np.ndarray) -> bool:
    """Whether the part of RGB ``img`` under ``box`` (x, y, w, h) is one colour (every
    channel within 1 grey level): a template with nothing to match, which no matcher finds
    again (``ok`` then reads False and the box stays put). A box under 4 px a side is
    judged over 4 px about its centre on that side, as one pixel is always one colour."""
    hh, ww = img.shape[:2]
    w, h = max(float(box[2]), 4.0), max(float(box[3]), 4.0)
    cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
    x0, y0 = int(np.clip(np.floor(cx - w / 2), 0, ww - 1)), int(np.clip(np.floor(cy - h / 2), 0, hh - 1))
    x1 = int(np.clip(np.ceil(cx + w / 2), x0 + 1, ww))
    y1 = int(np.clip(np.ceil(cy + h / 2), y0 + 1, hh))
    patch = img[y0:y1, x0:x1].reshape(-1, img.shape[2])
    return bool(np.all(patch.max(0).astype(np.int16) - patch.min(0) <= 1))


def check_box(box, image_hw) -> np.ndarray:
    """Validate an ``(x, y, w, h)`` box: 4 finite numbers, positive size, overlapping the image."""
    if box is None:
        raise InputError("box must be 4 numbers (x, y, w, h), got None")
    if isinstance(box, np.ma.MaskedArray) and np.ma.is_masked(box):
        raise InputError(f"box has masked (missing) values: {np.ma.getdata(box).tolist()} "
                         f"with mask {np.ma.getmaskarray(box).tolist()}")
    if getattr(box, "dtype", None) == np.bool_ or (
            isinstance(box, (list, tuple)) and any(isinstance(v, (bool, np.bool_)) for v in box)):
        raise InputError(f"box must be 4 numbers (x, y, w, h), got booleans: {box!r}")
    try:
        b = np.asarray(box, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"box must be 4 numbers (x, y, w, h), got {box!r}") from None
    if b.shape != (4,):
        raise InputError(f"box must be 4 numbers (x, y, w, h), got {len(b)} values")
    if not np.all(np.isfinite(b)):
        raise InputError(f"box has NaN or infinite values: {_fmt_box(b)}")
    x, y, w, h = b
    if w <= 0 or h <= 0:
        raise InputError(f"box must have positive width and height, got w={w:g}, h={h:g}")
    if w < MIN_BOX_SIDE or h < MIN_BOX_SIDE:    # boxes files keep 3 decimals
        raise InputError(f"box width and height must be at least {MIN_BOX_SIDE:g} px, got "
                         f"w={w:g}, h={h:g}")
    hh, ww = image_hw
    if x >= ww or y >= hh or x + w <= 0 or y + h <= 0:
        raise InputError(f"box {_fmt_box(b)} lies outside the {ww}x{hh} image")
    with np.errstate(over="ignore"):
        b32 = b.astype(np.float32)
    if not np.all(np.isfinite(b32)):
        raise InputError(f"box values are too large: {_fmt_box(b)}")
    return b32
