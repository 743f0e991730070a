"""Run a tracker over sequences and score it (OTB one-pass evaluation).

I/O, timing and progress bars live here, at the edge; the numerical core is
``tracker.step`` and ``metrics``.
"""
from __future__ import annotations

import contextlib
import json
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, List, Optional, Sequence

import numpy as np

from rdt_jax import datasets, interrupts


@dataclass
class RunResult:
    """One tracked sequence: ``boxes`` ``(N, 4)`` x, y, w, h; ``times`` seconds of tracker
    time per update (image decoding excluded), one per decoded frame after the first (so
    fewer than ``N - 1`` when frames were unreadable); ``bad_frames`` the unreadable ones."""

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


@contextlib.contextmanager
def _named_warnings(prefix: str, on: bool):
    """When ``on``, the warnings raised in the block are raised again with ``prefix`` (the
    sequence and frame, which the tracker cannot name)."""
    if not on:
        yield
        return
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield
    for w in caught:
        warnings.warn(f"{prefix}{w.message}", w.category)


def run_sequence(tracker, seq, init_box: Optional[np.ndarray] = None, start: int = 0,
                 use_gt: bool = False, on_frame: Optional[Callable[[int], None]] = None) -> RunResult:
    """Track ``seq`` from frame ``start`` (default: its ground truth at ``start``).

    ``tracker``: a ``Tracker``, or a ``MultiTracker`` with ``init_box`` ``(M, 4)``, whose
    ``boxes`` are then ``(N, M, 4)`` (``use_gt``, with one target's ground truth, is for a
    ``Tracker`` only).

    A frame that cannot be decoded is skipped with a warning and the last box repeated.
    A frame of another size than the one before is tracked; the tracker's warning about it
    is raised again naming the sequence and frame, and its update's time (a compilation
    for the new size) is left out of ``times``. ``use_gt`` passes the ground truth to ``update`` (the ``oracle`` diagnostic only).
    """
    box = np.asarray(init_box if init_box is not None else seq.gt[start], np.float64)
    n = len(seq)
    boxes = np.zeros((n - start,) + box.shape)
    boxes[0] = box
    times, bad = [], []
    first = seq.frame(start)
    tracker.init(first, box)
    last, size = box, first.shape[:2]
    for i in range(start + 1, n):
        interrupts.check()      # a Ctrl-C under interrupts.deferred() stops here
        try:
            img = seq.frame(i)
        except datasets.FrameError as e:
            warnings.warn(f"{seq.name}: frame {i + 1}: {e}; keeping the last box")
            bad.append(i)
            boxes[i - start] = last
            continue
        except IndexError:  # a video shorter than its header says (truncated file)
            warnings.warn(f"{seq.name}: the stream ends after frame {i}, not {n}; stopping there")
            boxes = boxes[: i - start]
            break
        resized = img.shape[:2] != size
        t0 = time.perf_counter()
        gt = seq.gt[i] if use_gt else None
        with _named_warnings(f"{seq.name}: frame {i + 1}: ", resized):
            last = np.asarray(tracker.update(img, gt) if use_gt else tracker.update(img))
        if resized:         # a step compiled for the new size: not a time fps should count
            size = img.shape[:2]
        else:
            times.append(time.perf_counter() - t0)
        boxes[i - start] = last
        if on_frame:
            on_frame(i)
    return RunResult(seq.name, boxes, np.asarray(times), bad)


def run_targets(tracker, seq, boxes: np.ndarray, starts: Sequence[int],
                on_frame: Optional[Callable[[int], None]] = None,
                ends: Optional[Sequence[Optional[int]]] = None) -> RunResult:
    """Track targets that start (and stop) on frames of their own: target ``k``
    (``boxes[k]``, ``(x, y, w, h)``) from frame ``starts[k]`` on, with a ``MultiTracker``'s
    ``add``, through frame ``ends[k]`` (inclusive; None: to the end), after which it is
    ``remove``d. Returns ``(N, M, 4)`` boxes in ``boxes``' order, ``(0, 0, 0, 0)`` before a
    target's start and after its end. A start frame that cannot be decoded moves that
    target's start to the next one that can (with a warning), since its box was drawn on an
    image the tracker never sees; a target that never starts (the stream ended first, or
    before a readable frame came) is warned about and keeps its zeros. ``times`` leave out
    compilation: a new number of targets compiles the step again, and that is done
    (``warm_up``) outside the timed updates."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    starts = [int(s) for s in starts]
    n = len(seq)
    ends = [None] * len(starts) if ends is None else [None if e is None else int(e) for e in ends]
    if len(starts) != len(boxes) or len(ends) != len(boxes):
        raise ValueError(f"{len(boxes)} boxes, {len(starts)} start frames and {len(ends)} end frames")
    bad_start = [s for s in starts if not 0 <= s < n]
    if bad_start:
        raise ValueError(f"start frame {bad_start[0]} is outside the sequence's frames 0..{n - 1}")
    bad_end = [(s, e) for s, e in zip(starts, ends) if e is not None and not s <= e < n]
    if bad_end:
        raise ValueError(f"end frame {bad_end[0][1]} is not in the target's frames {bad_end[0][0]}..{n - 1}")
    out = np.zeros((n, len(boxes), 4))
    pending = sorted(range(len(boxes)), key=lambda k: (starts[k], k))
    columns = []                      # the column of each row update returns
    ids = {}                          # column -> the MultiTracker's id of that target
    times, bad = [], []
    last = None
    fewer = False                     # targets were removed since the last update
    for i in range(n):
        interrupts.check()
        gone = [k for k in columns if ends[k] is not None and ends[k] < i]
        for k in gone:                # tracked through its last frame: stop it
            tracker.remove(ids[k])
            columns.remove(k)
        if gone:
            last = out[i - 1, columns] if columns else None
            fewer = True
        missed = [k for k in pending if ends[k] is not None and ends[k] < i]
        for k in missed:              # its frames passed before a readable one came
            pending.remove(k)
            warnings.warn(f"{seq.name}: target {k + 1} never started (no readable frame among its "
                          f"frames {starts[k] + 1}-{ends[k] + 1}, counted from 1); its boxes are 0,0,0,0")
        if i > 0 and not columns and not pending:
            break                     # every target has ended: the rest reads zeros, unread
        try:
            img = seq.frame(i)
        except datasets.FrameError as e:
            late = [k for k in pending if starts[k] <= i and (ends[k] is None or ends[k] > i)]
            note = (f"; target(s) {', '.join(str(k + 1) for k in late)} start on the next frame"
                    if late and i < n - 1 else "")
            warnings.warn(f"{seq.name}: frame {i + 1}: {e}; keeping the last box{note}")
            bad.append(i)
            if last is not None:
                out[i, columns] = last
            continue
        except IndexError:
            warnings.warn(f"{seq.name}: the stream ends after frame {i}, not {n}; stopping there")
            out = out[:i]
            break
        if columns:
            if fewer:
                tracker.warm_up(img)      # the step for fewer targets, compiled untimed
                fewer = False
            t0 = time.perf_counter()
            last = np.asarray(tracker.update(img))
            times.append(time.perf_counter() - t0)
            out[i, columns] = last
        added = False
        while pending and starts[pending[0]] <= i:
            k = pending.pop(0)
            ids[k] = tracker.add(img, boxes[k])
            columns.append(k)
            out[i, k] = boxes[k]
            last = out[i, columns]
            added = True
            fewer = False             # the warm-up below compiles this number of targets
        if added and i < n - 1:
            tracker.warm_up(img)          # the step for this many targets, compiled untimed
        if on_frame and i > 0:
            on_frame(i)
    if pending:
        warnings.warn(f"{seq.name}: target(s) {', '.join(str(k + 1) for k in pending)} never "
                      f"started (no readable frame from their start on); their boxes are 0,0,0,0")
    return RunResult(seq.name, out, np.asarray(times), bad)


def write_boxes(path: Path, boxes: np.ndarray) -> None:
    """One ``x,y,w,h`` line per frame (atomic write); ``(N, M, 4)`` boxes of ``M`` targets
    give ``M`` such groups per line, target after target."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    boxes = np.asarray(boxes)
    np.savetxt(tmp, boxes.reshape(len(boxes), -1) if boxes.ndim == 3 else boxes, fmt="%.3f",
               delimiter=",")
    tmp.replace(path)


def read_boxes(path: Path) -> np.ndarray:
    return datasets.parse_boxes(path)


def strict_json(obj):
    """``obj`` with every non-finite float (a score with nothing to score) as ``None``, so
    that it dumps as strict JSON (``null``; ``json.dumps`` writes ``NaN``, which strict
    readers refuse). Dicts, lists and tuples are walked; numpy scalars become Python's."""
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def write_json(path: Path, obj) -> None:
    """Write ``obj`` (``strict_json``) to ``path`` atomically, creating its folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(strict_json(obj), indent=2, allow_nan=False))
    tmp.replace(path)
