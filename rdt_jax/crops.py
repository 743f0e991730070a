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


def window_inside(window: Array, frame_hw) -> Array:
    """True where ``crop(frame, window, n, fill)`` reads no pixel outside the frame, for
    any ``n``: its bilinear samples, and their right/lower neighbours, all lie inside.

    Conservative by a pixel (the samples run from ``cx - w/2 - 0.5`` to ``cx + w/2 - 0.5``
    in pixel-index coordinates, and the gather reads one more to the right and below), so
    float rounding cannot make it wrong; a non-finite window is never inside.
    """
    h_img, w_img = frame_hw
    cx, cy = window[..., 0], window[..., 1]
    hw, hh = jnp.abs(window[..., 2]) / 2, jnp.abs(window[..., 3]) / 2
    return ((cx - hw >= 1.5) & (cx + hw <= w_img - 1.5)
            & (cy - hh >= 1.5) & (cy + hh <= h_img - 1.5))


def padding_colour(frame: Array, windows: Array | None) -> Array:
    """The ``fill`` for crops of ``windows`` (``(K, 4)``): ``mean_colour(frame)`` when one
    of them reaches outside the frame, else zeros, which no such crop reads.

    Either way the crops are those ``mean_colour``'s fill gives, bit for bit; the mean
    (a pass over the whole frame, about 1 ms at 1280×720 on a CPU) is only computed when
    it is read (``lax.cond``: a real branch when tracking; under ``vmap`` both branches
    run and nothing is saved). ``windows=None`` (not known) always computes it.
    """
    if windows is None:
        return mean_colour(frame)
    inside = jnp.all(window_inside(windows, frame.shape[:2]))
    return jax.lax.cond(inside, lambda f: jnp.zeros((3,), jnp.float32), mean_colour, frame)
