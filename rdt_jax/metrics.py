"""OTB one-pass-evaluation metrics, computed exactly as the got10k toolkit does.

References (got10k toolkit): ``got10k/utils/metrics.py`` (``rect_iou``, ``center_error``)
and ``got10k/experiments/otb.py`` (``ExperimentOTB.report`` / ``_calc_curves``):

- the first predicted box is replaced by the ground truth of frame 0, and frame 0 is
  scored (so it always counts as a success);
- IoU = intersection / (union + eps), clipped to [0, 1]; eps = float64 machine epsilon
  (identical boxes give 1.0 unless tiny; the t = 1.0 point of the success curve is 0
  anyway, because the count is strict, so a perfect tracker's AUC is 20/21);
- centre = ``xy + (wh - 1) / 2`` (the -1 cancels in the error between two boxes);
- success curve at ``linspace(0, 1, 21)`` counting ``iou > t`` (strict), precision curve
  at ``0 .. 50`` px counting ``error <= t``; AUC (``success_score``) = mean of the 21-point
  curve; precision@20 = precision curve at 20 px;
- curves are averaged over sequences, each sequence weighing the same.

Absent targets: frames whose ground truth is invalid (NaN, w <= 0 or h <= 0, or flagged
by the dataset) are left out of both numerator and denominator. This is what got10k's
``ExperimentUAV123._calc_metrics`` does (it keeps rows without NaN); got10k's plain
``ExperimentOTB`` scores every frame. The OTB MATLAB toolkit (``calcSeqErrRobust.m``)
keeps such frames in the denominator, as overlap failures and precision successes (both
errors set to -1), and replaces a NaN or non-positive predicted box by the previous one.
All of these agree on a sequence whose boxes are all finite with w, h > 0 and x, y > 0,
for a tracker that never outputs NaN (ours does not); the OTB toolkit also counts a box
with x <= 0 or y <= 0 as invalid (OTB-100's Biker has one), which got10k and this module
score. A sequence whose only valid frame is frame 0 (init-only annotations) is not
scored: frame 0 is the given box. A NaN prediction on a valid frame scores as a
failure (NaN compares false), as in got10k.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Mapping, Optional, Sequence, Union

import numpy as np

__all__ = ["iou", "center_error", "success_curve", "precision_curve", "auc",
           "precision20", "SeqScore", "scored_mask", "evaluate_sequence", "aggregate",
           "IOU_THRESHOLDS", "CE_THRESHOLDS", "average_overlap"]

N_IOU = 21
N_CE = 51
IOU_THRESHOLDS = np.linspace(0, 1, N_IOU)   # (21,) overlap thresholds
CE_THRESHOLDS = np.arange(0, N_CE)          # (51,) centre-error thresholds, pixels


def _boxes(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != 4:
        raise ValueError(f"boxes must be (N, 4) x, y, w, h; got shape {a.shape}")
    return a


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection over union of ``(N, 4)`` ``x, y, w, h`` boxes -> ``(N,)`` in [0, 1].

    got10k ``rect_iou`` without bound: ``inter / (union + eps)`` clipped to [0, 1]; NaN in
    either box gives NaN.
    """
    a, b = _boxes(a), _boxes(b)
    if a.shape != b.shape:
        raise ValueError(f"box arrays differ in shape: {a.shape} vs {b.shape}")
    x1 = np.maximum(a[:, 0], b[:, 0])
    y1 = np.maximum(a[:, 1], b[:, 1])
    x2 = np.minimum(a[:, 0] + a[:, 2], b[:, 0] + b[:, 2])
    y2 = np.minimum(a[:, 1] + a[:, 3], b[:, 1] + b[:, 3])
    inter = np.maximum(x2 - x1, 0) * np.maximum(y2 - y1, 0)
    union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter
    return np.clip(inter / (union + np.finfo(float).eps), 0.0, 1.0)


def center_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance between box centres, ``(N, 4)`` x, y, w, h -> ``(N,)`` pixels.

    got10k ``center_error``: centre = ``xy + (wh - 1) / 2``.
    """
    a, b = _boxes(a), _boxes(b)
    if a.shape != b.shape:
        raise ValueError(f"box arrays differ in shape: {a.shape} vs {b.shape}")
    ca = a[:, :2] + (a[:, 2:] - 1) / 2
    cb = b[:, :2] + (b[:, 2:] - 1) / 2
    return np.sqrt(np.sum((ca - cb) ** 2, axis=-1))


def success_curve(ious: np.ndarray, n: int = N_IOU) -> np.ndarray:
    """Fraction of frames with ``iou > t`` (strict) for ``t`` in ``linspace(0, 1, n)``:
    ``(M,)`` IoUs -> ``(n,)``. Empty input -> NaN curve."""
    ious = np.asarray(ious, dtype=np.float64).reshape(-1, 1)
    thr = np.linspace(0, 1, n)[None, :]
    if ious.size == 0:
        return np.full(n, np.nan)
    return np.mean(np.greater(ious, thr), axis=0)


def precision_curve(errs: np.ndarray, n: int = N_CE) -> np.ndarray:
    """Fraction of frames with ``error <= t`` for ``t = 0, 1, ..., n - 1`` pixels:
    ``(M,)`` centre errors (pixels) -> ``(n,)``. Empty input -> NaN curve."""
    errs = np.asarray(errs, dtype=np.float64).reshape(-1, 1)
    thr = np.arange(0, n)[None, :]
    if errs.size == 0:
        return np.full(n, np.nan)
    return np.mean(np.less_equal(errs, thr), axis=0)


def auc(success: np.ndarray) -> float:
    """Area under the success curve as got10k reports it (``success_score``): the mean of
    the ``(21,)`` curve."""
    return float(np.mean(np.asarray(success, dtype=np.float64)))


def precision20(precision: np.ndarray) -> float:
    """Precision at 20 px: element 20 of the ``(51,)`` precision curve."""
    return float(np.asarray(precision, dtype=np.float64)[20])


@dataclass
class SeqScore:
    """Scores of one sequence.

    Attributes:
      auc: mean of ``success_curve`` (got10k ``success_score``), in [0, 1].
      precision20: ``precision_curve[20]``, in [0, 1].
      success_curve: ``(21,)`` success rate at ``linspace(0, 1, 21)``.
      precision_curve: ``(51,)`` precision at 0..50 px.
      ious: ``(N,)`` per-frame IoU; NaN on frames excluded from scoring.
      errors: ``(N,)`` per-frame centre error, pixels; NaN on excluded frames.
      n_scored: number of frames that entered the curves.
      name: sequence name, when given.
    """

    auc: float
    precision20: float
    success_curve: np.ndarray
    precision_curve: np.ndarray
    ious: np.ndarray
    errors: np.ndarray
    n_scored: int = 0
    name: str = ""

    @property
    def success_rate(self) -> float:
        """Success at IoU > 0.5 (curve element 10)."""
        return float(self.success_curve[N_IOU // 2])


def scored_mask(gt: np.ndarray, valid: Optional[np.ndarray] = None,
                first_given: bool = False) -> np.ndarray:
    """``(N,)`` bool: the frames that enter the curves, i.e. ground truth finite with
    w > 0 and h > 0, and ``valid`` where given.

    ``first_given``: frame 0's box is the given one (``replace_first``), so a sequence
    whose only usable frame is frame 0 (an init-only annotation, such as GOT-10k's test
    split) has nothing tracked to score: no frame is scored, instead of one certain
    success."""
    gt = _boxes(gt)
    with np.errstate(invalid="ignore"):
        usable = np.all(np.isfinite(gt), axis=1) & (gt[:, 2] > 0) & (gt[:, 3] > 0)
    if valid is not None:
        valid = np.asarray(valid, dtype=bool).reshape(-1)
        if valid.shape[0] != gt.shape[0]:
            raise ValueError(f"valid has {valid.shape[0]} entries for {gt.shape[0]} frames")
        usable &= valid
    if first_given and not usable[1:].any():
        usable[:] = False
    return usable


def evaluate_sequence(pred: np.ndarray, gt: np.ndarray, valid: Optional[np.ndarray] = None,
                      replace_first: bool = True, name: str = "") -> SeqScore:
    """Score one sequence's predictions like got10k's ``ExperimentOTB.report``.

    Args:
      pred: ``(N, 4)`` predicted ``x, y, w, h`` boxes, pixels (same convention as ``gt``).
      gt: ``(N, 4)`` ground truth ``x, y, w, h``, pixels.
      valid: ``(N,)`` bool; frames with False are excluded from the curves. ``None`` means
        "rows of ``gt`` that are finite with w > 0 and h > 0"; an explicit mask is further
        restricted the same way (an unusable box can never be scored).
      replace_first: set ``pred[0] = gt[0]`` before scoring, as got10k does (frame 0 is
        scored and always a success). ``pred`` is not modified.
      name: stored in the result.

    Returns:
      ``SeqScore``. With no valid frame (with ``replace_first``: none after frame 0) the
      curves and scores are NaN (``aggregate`` skips such sequences with a warning).
    """
    pred = _boxes(pred).copy()
    gt = _boxes(gt)
    if pred.shape != gt.shape:
        raise ValueError(f"{name or 'sequence'}: predictions {pred.shape} vs ground truth "
                         f"{gt.shape}")
    usable = scored_mask(gt, valid, first_given=replace_first)
    if replace_first and len(pred):
        pred[0] = gt[0]
    with np.errstate(invalid="ignore"):
        ious_all = iou(pred, gt)
        errs_all = center_error(pred, gt)
    ious_all[~usable] = np.nan
    errs_all[~usable] = np.nan
    succ = success_curve(ious_all[usable])
    prec = precision_curve(errs_all[usable])
    return SeqScore(auc=auc(succ), precision20=precision20(prec), success_curve=succ,
                    precision_curve=prec, ious=ious_all, errors=errs_all,
                    n_scored=int(usable.sum()), name=name)


def average_overlap(ious: Union[Sequence[np.ndarray], Mapping[str, np.ndarray]]) -> dict:
    """GOT-10k's metrics (``ExperimentGOT10k._evaluate``): average overlap ``ao`` and
    success rates ``sr50`` / ``sr75`` (IoU > 0.5 / > 0.75, strict), over every frame of
    every sequence pooled (each *frame* weighs the same, unlike ``aggregate``).

    Args:
      ious: per sequence, the IoUs of its tracked frames: valid frames after the given
        first box (``benchmark.tracked_ious``); a NaN IoU (a NaN prediction) counts as 0.

    Returns:
      dict with ``ao``, ``sr50``, ``sr75`` (NaN with no frame) and ``frames``. The toolkit
      also clips each box to the image first (``rect_iou(bound=...)``); these IoUs do not,
      so a box partly outside the frame scores a little lower here.
    """
    arrs = list(ious.values()) if isinstance(ious, Mapping) else list(ious)
    a = np.concatenate([np.asarray(x, np.float64).reshape(-1) for x in arrs]) if arrs else np.zeros(0)
    a = np.nan_to_num(a, nan=0.0)
    if not a.size:
        return {"ao": float("nan"), "sr50": float("nan"), "sr75": float("nan"), "frames": 0}
    return {"ao": float(a.mean()), "sr50": float(np.mean(a > 0.5)),
            "sr75": float(np.mean(a > 0.75)), "frames": int(a.size)}


def aggregate(scores: Union[Sequence[SeqScore], Mapping[str, SeqScore]]) -> dict:
    """Average per-sequence curves (each sequence weighs the same, whatever its length),
    as got10k's ``ExperimentOTB.report`` does for ``overall``.

    Args:
      scores: ``SeqScore`` list, or a ``{name: SeqScore}`` mapping.

    Returns:
      dict with ``auc`` (mean of the averaged success curve = mean of per-sequence AUCs),
      ``precision20`` (averaged precision curve at 20 px), ``success_rate`` (averaged
      success at IoU > 0.5), ``success_curve`` ``(21,)``, ``precision_curve`` ``(51,)``,
      ``n_sequences`` (sequences averaged) and ``skipped`` (names / indices of sequences
      with no frame to score, left out).
    """
    items = list(scores.items()) if isinstance(scores, Mapping) else \
        [(s.name or str(i), s) for i, s in enumerate(scores)]
    kept = [(k, s) for k, s in items if np.all(np.isfinite(s.success_curve))]
    skipped = [k for k, s in items if not np.all(np.isfinite(s.success_curve))]
    if skipped:
        warnings.warn(f"aggregate: {len(skipped)} sequence(s) with no frame to score (no valid "
                      f"ground truth after the first) left out: "
                      f"{', '.join(skipped)}", RuntimeWarning, stacklevel=2)
    if not kept:
        succ, prec = np.full(N_IOU, np.nan), np.full(N_CE, np.nan)
    else:
        succ = np.mean(np.stack([s.success_curve for _, s in kept]), axis=0)
        prec = np.mean(np.stack([s.precision_curve for _, s in kept]), axis=0)
    return {
        "auc": auc(succ),
        "precision20": precision20(prec),
        "success_rate": float(succ[N_IOU // 2]),
        "success_curve": succ,
        "precision_curve": prec,
        "n_sequences": len(kept),
        "skipped": skipped,
    }
