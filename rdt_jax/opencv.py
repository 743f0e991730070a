"""OpenCV-style tracker: ``TrackerRDT.create()``, ``init(frame, box)``, ``ok, box = update(frame)``.

A drop-in for loops written for ``cv2.TrackerKCF`` / ``cv2.TrackerNano``::

    import cv2
    from rdt_jax import TrackerRDT

    cap = cv2.VideoCapture("clip.mp4")
    ok, frame = cap.read()                       # BGR uint8, as OpenCV decodes it
    tracker = TrackerRDT.create()                # best shipped matcher (see README)
    tracker.init(frame, (x, y, w, h))
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        found, (x, y, w, h) = tracker.update(frame)   # ints, like cv2.Rect

Frames are BGR (OpenCV's channel order) unless ``color="rgb"`` is passed; any input the
Python API accepts (grayscale, BGRA, 16-bit, float) works, and bad input raises
``rdt_jax.InputError``.

Lost target: ``update`` returns ``ok = False`` when the chosen template's evidence is
weak, read from ``Tracker.info`` after each step:

- ``peak`` = ``info.peaks[info.chosen]``, the chosen template's confidence-map peak, is
  below ``peak_threshold``. The default is per matcher (``DEFAULT_PEAK_THRESHOLDS``):
  the highest peak at which 95 % of the frames where the shipped matcher is on the target
  still read ok, measured on the training sequences (``experiments/ok_threshold.py``);
  0.5 for a matcher not calibrated. They were measured with each matcher's shipped
  weights and default variant; another variant or weights file (``weights=``) may want
  its own (``peak_threshold=``; the script measures any). Or
- only if ``score_threshold`` is given: the policy is in use (variant ``rdt`` with
  *trained* policy weights) and its sigmoid score of the chosen template
  ``info.scores[info.chosen]`` is below ``score_threshold``. Not by default: REINFORCE
  trains the scores' ratios (pi), not their level, and a softmax policy's logits are
  free to shift (the shipped ncc policy scores every template about 0 while it tracks;
  the shipped nanotrack and ``xcorr_nano`` policies use a softmax). A randomly
  initialised policy is never consulted.

This is a heuristic: the tracker keeps tracking either way (the box returned with
``ok = False`` is its best guess, and tracking may recover), exactly as an OpenCV loop
expects. ``last_peak`` and ``last_score`` expose the two numbers of the last update.
"""
from __future__ import annotations

from typing import Optional, Tuple

import numpy as np

from rdt_jax.api import Tracker

# The highest peak at which 95 % of the frames where each shipped matcher (its default
# variant) is on the target (IoU >= 0.2) still read ok, on the 24 training sequences
# (``python experiments/ok_threshold.py``; docs/robustness.md has its rates on both splits).
DEFAULT_PEAK_THRESHOLDS = {"nanotrack": 0.963, "ncc": 0.72, "xcorr": 0.146, "xcorr_nano": 0.205}
GENERIC_PEAK_THRESHOLD = 0.5      # other matchers (ycnn, plug-ins): not calibrated


def _threshold(name: str, v) -> float:
    import math
    from rdt_jax.errors import InputError
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {v!r}") from None
    if isinstance(v, bool) or math.isnan(f):
        raise InputError(f"{name} must be a number, got {v!r}")
    return f


def default_peak_threshold(matcher: str) -> float:
    """The peak below which ``TrackerRDT`` calls ``matcher``'s target lost by default."""
    return float(DEFAULT_PEAK_THRESHOLDS.get(matcher, GENERIC_PEAK_THRESHOLD))


class TrackerRDT:
    """OpenCV-style wrapper around ``rdt_jax.Tracker``.

    Args:
      matcher: matcher name (``ncc``, ``ycnn``, ``xcorr``, ``xcorr_nano``, ``nanotrack``); None = the best
        shipped one (``Tracker.from_pretrained``).
      variant: ``rdt`` | ``ml`` | ``rand`` | ``single``; None = the default for the matcher.
      peak_threshold: ``ok`` is False when the chosen template's map peak is below this;
        None = ``DEFAULT_PEAK_THRESHOLDS`` for the matcher (0.5 for others).
      score_threshold: if given, ``ok`` is also False when a trained policy's score of
        the chosen template is below this (ignored without a trained policy; default None:
        the policy's scores are not read).
      color: channel order of the frames you pass, ``"bgr"`` (default) or ``"rgb"``.
      **kw: passed to ``Tracker`` (``weights``, ``seed``, ``TrackerConfig`` fields such as
        ``interval`` or ``pool_size``).
    """

    def __init__(self, matcher: Optional[str] = None, variant: Optional[str] = None,
                 peak_threshold: Optional[float] = None, score_threshold: Optional[float] = None,
                 color: str = "bgr", **kw):
        if variant == "oracle":
            from rdt_jax.errors import InputError
            raise InputError("variant 'oracle' needs ground truth; not available in TrackerRDT")
        if kw.get("weights"):
            self.tracker = Tracker.from_weights(kw.pop("weights"), matcher=matcher,
                                                variant=variant, color=color, **kw)
        else:
            self.tracker = Tracker.from_pretrained(matcher=matcher, variant=variant,
                                                   color=color, **kw)
        name = self.tracker.matcher.name
        self.peak_threshold = (_threshold("peak_threshold", peak_threshold) if peak_threshold is not None
                               else default_peak_threshold(name))
        self.score_threshold = None if score_threshold is None else _threshold("score_threshold",
                                                                              score_threshold)
        self.uses_policy = (self.score_threshold is not None
                            and self.tracker.config.variant == "rdt"
                            and self.tracker.params.policy is not None
                            and "policy with RANDOM" not in self.tracker.weights_note)
        self.last_peak: float = float("nan")
        self.last_score: float = float("nan")
        self.box: Optional[Tuple[float, float, float, float]] = None

    @classmethod
    def create(cls, matcher: Optional[str] = None, variant: Optional[str] = None,
               **kw) -> "TrackerRDT":
        """Like ``cv2.TrackerKCF.create()``; arguments as for the constructor."""
        return cls(matcher=matcher, variant=variant, **kw)

    def init(self, frame, box) -> None:
        """Start tracking ``box`` = ``(x, y, w, h)`` (pixels, top-left) in ``frame``."""
        self.box, self.last_peak, self.last_score = None, float("nan"), float("nan")  # until it succeeds
        self.tracker.init(frame, box)
        self.box = tuple(float(v) for v in np.asarray(box, np.float64).reshape(-1))

    def update(self, frame) -> Tuple[bool, Tuple[int, int, int, int]]:
        """Track one frame: ``(ok, (x, y, w, h))`` with integer pixels (w, h >= 1).

        ``ok`` is False when the target is judged lost (see the module docstring); the
        box is then the tracker's best guess.
        """
        box = self.tracker.update(frame)
        self.box = box
        info = self.tracker.info
        a = int(info.chosen)
        self.last_peak = float(info.peaks[a])
        self.last_score = float(info.scores[a])
        ok = bool(np.isfinite(self.last_peak) and self.last_peak >= self.peak_threshold)
        if self.uses_policy:
            ok = ok and bool(self.last_score >= self.score_threshold)
        return ok, self.int_box(box)

    @staticmethod
    def int_box(box) -> Tuple[int, int, int, int]:
        """Round ``(x, y, w, h)`` to ints the way ``cv2.Rect`` holds them (w, h >= 1)."""
        x, y, w, h = (float(v) for v in box)
        x0, y0 = int(round(x)), int(round(y))
        return x0, y0, max(1, int(round(x + w)) - x0), max(1, int(round(y + h)) - y0)

    @property
    def description(self) -> str:
        return self.tracker.description
