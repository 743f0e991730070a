"""Annotated frames: an image strip and an .mp4 with predicted (and ground-truth) boxes."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from rdt_jax import interrupts
from rdt_jax.datasets import swap_red_blue

PRED = (0, 0, 255)   # BGR red
GT = (0, 200, 0)     # BGR green


def draw(frame_rgb: np.ndarray, box, gt=None, text: str = "", scale: float = 1.0) -> np.ndarray:
    """BGR copy of ``frame_rgb`` with the predicted box (red) and ground truth (green);
    ``box`` may be ``(M, 4)``, one box per target, each numbered (a row with no area, a
    target not started yet, is left out). ``scale`` resizes the
    frame first (the boxes with it), so that lines and text keep their width on a frame
    shown larger than it is."""
    img = swap_red_blue(np.asarray(frame_rgb))
    if scale != 1.0:
        size = (max(1, int(round(img.shape[1] * scale))), max(1, int(round(img.shape[0] * scale))))
        img = cv2.resize(img, size, interpolation=cv2.INTER_LINEAR if scale > 1 else cv2.INTER_AREA)
    t = max(1, round(max(img.shape[:2]) / 300))
    if gt is not None and np.all(np.isfinite(gt)) and gt[2] > 0 and gt[3] > 0:
        x, y, w, h = [int(round(v * scale)) for v in gt]
        cv2.rectangle(img, (x, y), (x + w, y + h), GT, t)
    many = np.ndim(box) == 2
    for k, b in enumerate(np.reshape(box, (-1, 4))):
        if not (np.all(np.isfinite(b)) and b[2] > 0 and b[3] > 0):
            continue              # a target not started yet (0,0,0,0): nothing to draw
        x, y, w, h = [int(round(v * scale)) for v in b]
        cv2.rectangle(img, (x, y), (x + w, y + h), PRED, t)
        if many:
            cv2.putText(img, str(k + 1), (x + 2, max(y - 3, 10 * t)), cv2.FONT_HERSHEY_SIMPLEX,
                        0.4 * t, PRED, t)
    if text:
        size = fit_text(text, img.shape[1] - 8, 0.45 * t, t)
        cv2.putText(img, text, (4, 14 * t), cv2.FONT_HERSHEY_SIMPLEX, size, (255, 255, 255), t)
    return img


def fit_text(text: str, width: int, size: float, thickness: int, smallest: float = 0.25) -> float:
    """The font scale, at most ``size``, at which ``text`` is at most ``width`` pixels wide
    (never below ``smallest``: a caption too long even then runs off the frame)."""
    wide = lambda s: cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, s, thickness)[0][0]
    while size > smallest and wide(size) > width:
        size = max(smallest, size * min(0.95, width / max(wide(size), 1)))   # widths round: step down
    return size


def write_strip(seq, boxes, path: Path, gt=None, n: int = 6, height: int = 180, label: str = "") -> Path:
    """A row of ``n`` evenly spaced annotated frames (fewer for a shorter sequence, each
    frame once; an unreadable one is left out), each ``height`` pixels high, drawn at that
    size."""
    m = min(len(boxes), len(seq), len(gt) if gt is not None else len(boxes))
    if m < 1:
        raise ValueError("write_strip: no frame with a box to draw")
    idx = np.unique(np.linspace(0, m - 1, min(n, m)).round().astype(int))
    tiles, drawn_idx = [], []
    for i in idx:
        try:
            f = seq.frame(int(i))
        except Exception:   # noqa: BLE001 - an unreadable frame is left out, as in write_video
            continue
        drawn_idx.append(i)
        tile = draw(f, boxes[i], gt[i] if gt is not None else None, f"#{i + 1}",
                    scale=height / f.shape[0])
        tiles.append(cv2.resize(tile, (tile.shape[1], height)) if tile.shape[0] != height else tile)
    if not tiles:
        raise OSError(f"cannot write the image {path}: none of the frames it shows can be read")
    strip = np.concatenate(tiles, axis=1)
    if label:
        bar = np.zeros((22, strip.shape[1], 3), np.uint8)
        drawn = gt is not None and np.isfinite(np.asarray(gt, np.float64)[drawn_idx]).any()
        text = label + ("  (red: tracker, green: ground truth)" if drawn else "  (red: tracker)")
        cv2.putText(bar, text, (4, 15), cv2.FONT_HERSHEY_SIMPLEX,
                    fit_text(text, strip.shape[1] - 8, 0.45, 1), (255, 255, 255), 1)
        strip = np.concatenate([bar, strip], axis=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), strip):
        raise OSError(f"cannot write the image {path}")
    return path


def write_video(seq, boxes, path: Path, gt=None, fps: float = 25.0, label: str = "") -> Path:
    """An .mp4 (mp4v) of every frame with its boxes. Frames are padded to even sides
    (the encoder drops an odd last row or column); a later frame of another size is padded
    or cropped to the first readable one's (unreadable frames are left out)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    first = None
    for i in range(len(boxes)):
        try:
            first = seq.frame(i)
            break
        except Exception:   # noqa: BLE001 - an unreadable frame is left out below too
            continue
    if first is None:
        raise OSError(f"cannot write the video {path}: no frame of {seq.name} can be read")
    h, w = first.shape[:2]
    H, W = h + h % 2, w + w % 2
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (W, H))
    if not vw.isOpened():
        raise OSError(f"cannot write the video {path} (an .mp4 name in a writable folder)")
    try:
        for i in range(len(boxes)):
            interrupts.check()
            try:
                f = seq.frame(i)
            except Exception:
                continue
            img = draw(f, boxes[i], gt[i] if gt is not None else None, f"#{i + 1} {label}")
            canvas = np.zeros((H, W, 3), np.uint8)
            ch, cw = min(H, img.shape[0]), min(W, img.shape[1])
            canvas[:ch, :cw] = img[:ch, :cw]
            vw.write(canvas)
    finally:
        vw.release()
    return path
