"""Run a tracker over sequences and score it (OTB one-pass evaluation).

I/O, timing and progress bars live here, at the edge; the numerical core is
``tracker.step`` and ``metrics``.
"""
from __future__ import annotations

import json
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, List, Optional

import numpy as np

from rdt_jax import datasets, metrics


@dataclass
class RunResult:
    """One tracked sequence: ``boxes`` ``(N, 4)`` x, y, w, h; ``times`` ``(N - 1,)`` seconds
    of tracker time per update (image decoding excluded); ``bad_frames`` unreadable ones."""

    name: str
    boxes: np.ndarray
    times: np.ndarray
    bad_frames: List[int]

    @property
    def fps(self) -> float:
        """Frames per second of tracker time, the first update (compilation) excluded."""
        t = self.times[1:] if len(self.times) > 1 else self.times
        return float(len(t) / t.sum()) if len(t) and t.sum() > 0 else float("nan")


def first_valid_box(seq) -> np.ndarray:
    if not seq.valid[0]:
        raise datasets.DatasetError(f"{seq.name}: the first frame has no valid ground-truth box")
    return np.asarray(seq.gt[0], np.float64)


def run_sequence(tracker, seq, init_box: Optional[np.ndarray] = None, start: int = 0,
                 use_gt: bool = False, on_frame: Optional[Callable[[int], None]] = None) -> RunResult:
    """Track ``seq`` from frame ``start`` (default: its ground truth at ``start``).

    A frame that cannot be decoded is skipped with a warning and the last box repeated.
    ``use_gt`` passes the ground truth to ``update`` (the ``oracle`` diagnostic only).
    """
    box = np.asarray(init_box if init_box is not None else seq.gt[start], np.float64)
    n = len(seq)
    boxes = np.zeros((n - start, 4))
    boxes[0] = box
    times, bad = [], []
    first = seq.frame(start)
    tracker.init(first, box)
    last = box
    for i in range(start + 1, n):
        try:
            img = seq.frame(i)
        except datasets.FrameError as e:
            warnings.warn(f"{seq.name}: frame {i}: {e}; keeping the last box")
            bad.append(i)
            boxes[i - start] = last
            continue
        except IndexError:  # a video shorter than its header says (truncated file)
            warnings.warn(f"{seq.name}: the stream ends at frame {i}, not {n}; stopping there")
            boxes = boxes[: i - start]
            break
        t0 = time.perf_counter()
        gt = seq.gt[i] if use_gt else None
        last = np.asarray(tracker.update(img, gt) if use_gt else tracker.update(img))
        times.append(time.perf_counter() - t0)
        boxes[i - start] = last
        if on_frame:
            on_frame(i)
    return RunResult(seq.name, boxes, np.asarray(times), bad)


def write_boxes(path: Path, boxes: np.ndarray) -> None:
    """One ``x,y,w,h`` line per frame (atomic write)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    np.savetxt(tmp, boxes, fmt="%.3f", delimiter=",")
    tmp.replace(path)


def read_boxes(path: Path) -> np.ndarray:
    return datasets.parse_boxes(path)


def summarize(results: List[RunResult], seqs, machine: str = "") -> dict:
    """Scores per sequence and averaged (each sequence weighs the same)."""
    per = {}
    scores = []
    for r, s in zip(results, seqs):
        sc = metrics.evaluate_sequence(r.boxes, s.gt[: len(r.boxes)], s.valid[: len(r.boxes)])
        scores.append(sc)
        per[r.name] = {"auc": float(sc.auc), "precision20": float(sc.precision20),
                       "fps": r.fps, "frames": int(len(r.boxes))}
    agg = metrics.aggregate(scores) if scores else {}
    all_t = np.concatenate([r.times[1:] for r in results if len(r.times) > 1] or [np.zeros(0)])
    return {
        "auc": float(agg.get("auc", float("nan"))),
        "precision20": float(agg.get("precision20", float("nan"))),
        "fps": float(len(all_t) / all_t.sum()) if all_t.size and all_t.sum() > 0 else float("nan"),
        "success_curve": [float(v) for v in agg.get("success_curve", [])],
        "precision_curve": [float(v) for v in agg.get("precision_curve", [])],
        "sequences": per,
        "machine": machine,
    }


def write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(obj, indent=2))
    tmp.replace(path)
