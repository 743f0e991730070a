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


def draw(frame_rgb: np.ndarray, box, gt=None, text: str = "") -> np.ndarray:
    """BGR copy of ``frame_rgb`` with the predicted box (red) and ground truth (green)."""
    img = swap_red_blue(np.asarray(frame_rgb))
    t = max(1, round(max(img.shape[:2]) / 300))
    if gt is not None and np.all(np.isfinite(gt)) and gt[2] > 0 and gt[3] > 0:
        x, y, w, h = [int(round(v)) for v in gt]
        cv2.rectangle(img, (x, y), (x + w, y + h), GT, t)
    x, y, w, h = [int(round(v)) for v in box]
    cv2.rectangle(img, (x, y), (x + w, y + h), PRED, t)
    if text:
        cv2.putText(img, text, (4, 14 * t), cv2.FONT_HERSHEY_SIMPLEX, 0.45 * t, (255, 255, 255), t)
    return img


def write_strip(seq, boxes, path: Path, gt=None, n: int = 6, height: int = 180, label: str = "") -> Path:
    """A row of ``n`` evenly spaced annotated frames, each ``height`` pixels high."""
    idx = np.linspace(0, len(boxes) - 1, n).round().astype(int)
    tiles = []
    for i in idx:
        img = draw(seq.frame(int(i)), boxes[i], gt[i] if gt is not None else None, f"#{i + 1}")
        s = height / img.shape[0]
        tiles.append(cv2.resize(img, (max(1, int(img.shape[1] * s)), height)))
    strip = np.concatenate(tiles, axis=1)
    if label:
        bar = np.zeros((22, strip.shape[1], 3), np.uint8)
        cv2.putText(bar, label + "  (red: tracker, green: ground truth)", (4, 15),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
        strip = np.concatenate([bar, strip], axis=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), strip):
        raise OSError(f"cannot write the image {path}")
    return path


def write_video(seq, boxes, path: Path, gt=None, fps: float = 25.0, label: str = "") -> Path:
    """An .mp4 (mp4v) of every frame with its boxes."""
    path.parent.mkdir(parents=True, exist_ok=True)
    first = seq.frame(0)
    h, w = first.shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    if not vw.isOpened():
        raise OSError(f"cannot write the video {path} (an .mp4 name in a writable folder)")
    try:
        for i in range(len(boxes)):
            interrupts.check()
            try:
                f = seq.frame(i)
            except Exception:
                continue
            vw.write(draw(f, boxes[i], gt[i] if gt is not None else None, f"#{i + 1} {label}"))
    finally:
        vw.release()
    return path
