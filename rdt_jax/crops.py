"""Bilinear crops of a frame, padded with the frame's mean colour outside the image."""
from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def crop(frame: Array, window: Array, out_size: int, fill: Array) -> Array:
    """Resample the window ``(cx, cy, w, h)`` of ``frame`` to ``(out_size, out_size, 3)``.

    Args:
      frame: ``(H, W, 3)`` float32 (any range; RGB in [0, 255] inside the package) or
        uint8 (the gathered pixels are converted to float32; the output is float32).
      window: ``(4,)`` centre ``(cx, cy)`` and size ``(w, h)`` in frame pixels, with pixel
        ``i`` covering ``[i, i + 1)`` so pixel centres sit at ``i + 0.5``.
      out_size: output side in pixels (static).
      fill: ``(3,)`` colour used outside the frame (the frame's mean colour).

    Output pixel ``j`` samples the frame at ``x0 + (j + 0.5) * w / out_size``: the crop
    covers exactly the window, whatever its aspect ratio (non-square windows are stretched).
    """
    h_img, w_img = frame.shape[0], frame.shape[1]
    cx, cy, w, h = window[0], window[1], window[2], window[3]
    t = (jnp.arange(out_size, dtype=jnp.float32) + 0.5) / out_size - 0.5
    xs = cx + t * w - 0.5           # continuous pixel-index coordinates
    ys = cy + t * h - 0.5
    x0 = jnp.floor(xs)
    y0 = jnp.floor(ys)
    fx = (xs - x0)[None, :, None]
    fy = (ys - y0)[:, None, None]
    x0 = x0.astype(jnp.int32)
    y0 = y0.astype(jnp.int32)

    def gather(yi, xi):
        inside = ((yi >= 0) & (yi < h_img))[:, None] & ((xi >= 0) & (xi < w_img))[None, :]
        v = frame[jnp.clip(yi, 0, h_img - 1)[:, None], jnp.clip(xi, 0, w_img - 1)[None, :]]
        return jnp.where(inside[..., None], v, fill)

    top = gather(y0, x0) * (1 - fx) + gather(y0, x0 + 1) * fx
    bot = gather(y0 + 1, x0) * (1 - fx) + gather(y0 + 1, x0 + 1) * fx
    return top * (1 - fy) + bot * fy


def mean_colour(frame: Array) -> Array:
    """``(3,)`` float32 mean colour of an ``(H, W, 3)`` frame (the padding colour).

    Summed down the rows of the ``(H, W * 3)`` view first, then over the columns of each
    channel: the same value as ``frame.reshape(-1, 3).mean(0)`` (float32 rounding aside),
    about 4x faster on a CPU, where the strided reduction over ``(H * W, 3)`` cost about
    4 ms a 1280×720 frame.
    """
    h, w, c = frame.shape
    cols = frame.reshape(h, w * c).astype(jnp.float32).sum(0)
    return cols.reshape(w, c).sum(0) / (h * w)
