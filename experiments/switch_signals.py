"""Does any per-frame signal say when to leave the initial template?

    python experiments/switch_signals.py [--matcher xcorr_nano] [--sequences TRAIN]
        [--out reports/switch_signals_<matcher>.json]

Tracks each sequence with ``ml`` (the paper's pool: a template admitted every K frames)
and logs, every frame, each pool template's map peak and box and the box's IoU with the
ground truth. On those states it scores fixed switching rules by the IoU of the box each
picks, frame by frame (a greedy proxy: the trajectory is ``ml``'s, so a switch does not
change later frames):

- ``single``, ``ml`` (highest peak), ``oracle`` (best IoU; reads the ground truth);
- ``drop D``: the initial template unless its peak has fallen more than ``D`` below its
  peak on its first frame, then ``ml``'s pick (``dmax D``: below its running maximum);
- ``jump J``: the initial template unless its box's centre lies more than ``J`` box sizes
  (sqrt(w h)) from the tracker's box of the frame before while another template's lies
  within ``J / 2``; then the template whose box moved least;
- ``medoid``: the template whose box overlaps the other templates' boxes most;
- ``outvoted T``: with three or more templates, the initial template unless its box has
  IoU < ``T`` with every other template's box while two of those agree (IoU >= ``T``);
  then the others' medoid.

Fusion rules output a box instead of picking one (the box's IoU with the ground truth is
scored the same way):

- ``mean``: the mean of every template's box (centre and size, averaged);
- ``median``: their coordinate-wise median (centre and size);
- ``consensus T``: the mean of the initial template's box and the boxes with IoU >= ``T``
  with it (a template that has jumped elsewhere is left out).

Rules are compared with ``single`` per sequence (wins / losses by more than 0.01). Meant
for the training sequences, so that no rule is chosen on validation.
"""
import sys
from pathlib import Path

from common import ROOT, load_quietly, one_line_errors, split_args, write_json

import numpy as np
from tqdm import tqdm

from rdt_jax import metrics, tracker
from rdt_jax.api import Tracker

DROPS = (0.05, 0.1, 0.2, 0.5)
TAUS = (0.3, 0.5, 0.7)
JUMPS = (0.1, 0.3, 0.5)
CONSENSUS = (0.3, 0.5, 0.7)


def log_trajectory(t: Tracker, seq) -> dict:
    """Per frame after the first: ``peaks``, ``valid`` ``(T, N)``, ``ages`` ``(T, N)`` (after
    the frame's step: 1 on a template's first frame in use), ``boxes`` ``(T, N, 4)`` (x, y,
    w, h), ``ious`` ``(T, N)`` with the ground truth (NaN where it is missing), and
    ``track`` ``(T + 1, 4)``: the tracker's box, the initial box first."""
    frames = iter(seq)
    t.init(next(frames), seq.gt[0])
    rows = {k: [] for k in ("peaks", "valid", "ages", "boxes", "ious", "gt", "track")}
    rows["track"].append(np.asarray(seq.gt[0], np.float64))
    for i, frame in enumerate(frames, start=1):
        rows["track"].append(np.asarray(t.update(frame), np.float64))
        info = t.info
        bx = np.asarray(tracker.cxcywh_to_xywh(info.boxes), np.float64)
        iou = metrics.iou(bx, np.repeat(np.asarray(seq.gt[i], np.float64)[None], len(bx), 0))
        for k, v in (("peaks", info.peaks), ("valid", info.valid), ("ages", t.state.ages),
                     ("boxes", bx), ("ious", iou), ("gt", np.asarray(seq.gt[i], np.float64))):
            rows[k].append(np.asarray(v))
    return {k: np.array(v) for k, v in rows.items()}


def peak_drops(peaks: np.ndarray, valid: np.ndarray, ages: np.ndarray):
    """``(T, N)`` each template's peak minus its peak on its first frame in use (age 1),
    and minus its running maximum since then (negative when the peak falls; NaN before a
    slot's first use)."""
    T, N = peaks.shape
    first, top = np.full(N, np.nan), np.full(N, np.nan)
    d_first, d_max = np.full((T, N), np.nan), np.full((T, N), np.nan)
    for t in range(T):
        for s in range(N):
            if not valid[t, s]:
                continue
            if ages[t, s] == 1:
                first[s] = top[s] = peaks[t, s]
            top[s] = max(top[s], peaks[t, s])     # stays NaN before the first use
            d_first[t, s] = peaks[t, s] - first[s]
            d_max[t, s] = peaks[t, s] - top[s]
    return d_first, d_max


def pairwise_iou(boxes: np.ndarray) -> np.ndarray:
    """``(N, N)`` IoU (``metrics.iou``) of every pair of ``(N, 4)`` x, y, w, h boxes."""
    b = np.asarray(boxes, np.float64)
    i, j = np.meshgrid(np.arange(len(b)), np.arange(len(b)), indexing="ij")
    return metrics.iou(b[i.ravel()], b[j.ravel()]).reshape(len(b), len(b))


def jumps(boxes: np.ndarray, track: np.ndarray) -> np.ndarray:
    """``(T, N)`` distance of each template's box centre (``boxes`` ``(T, N, 4)``) from the
    centre of the tracker's box of the frame before (``track`` ``(T + 1, 4)``), in units of
    the template box's size sqrt(w h); all boxes x, y, w, h."""
    b = np.asarray(boxes, np.float64)
    prev = np.asarray(track, np.float64)[:-1, None]
    centre = b[..., :2] + b[..., 2:] / 2
    prev_centre = prev[..., :2] + prev[..., 2:] / 2
    size = np.sqrt(np.maximum(b[..., 2] * b[..., 3], 1e-12))
    return np.linalg.norm(centre - prev_centre, axis=-1) / size


def _medoid(m: np.ndarray) -> int:
    """Index of the row with the largest overlap with the others (ties: the first)."""
    m = m.copy()
    np.fill_diagonal(m, 0.0)
    return int(np.argmax(m.sum(1)))


def choices(log: dict) -> dict:
    """Template index each rule takes on every frame: ``{rule: (T,) int}``."""
    peaks, valid, ious, boxes = log["peaks"], log["valid"], log["ious"], log["boxes"]
    T = len(peaks)
    d_first, d_max = peak_drops(peaks, valid, log["ages"])
    ml = np.where(valid, peaks, -np.inf).argmax(1)
    out = {"single": np.zeros(T, int), "ml": ml,
           "oracle": np.where(valid, np.nan_to_num(ious, nan=-1.0), -2.0).argmax(1)}
    for d in DROPS:
        out[f"drop {d}"] = np.where(d_first[:, 0] < -d, ml, 0)
        out[f"dmax {d}"] = np.where(d_max[:, 0] < -d, ml, 0)
    if "track" in log:
        jump = np.where(valid, jumps(boxes, log["track"]), np.inf)
        others = jump.copy()
        others[:, 0] = np.inf
        for j in JUMPS:
            out[f"jump {j}"] = np.where((jump[:, 0] > j) & (others.min(1) < j / 2), others.argmin(1), 0)
    med = np.zeros(T, int)
    voted = {tau: np.zeros(T, int) for tau in TAUS}
    for t in range(T):
        idx = np.flatnonzero(valid[t])
        if len(idx) < 2 or idx[0] != 0:
            continue
        m = pairwise_iou(boxes[t, idx])
        med[t] = idx[_medoid(m)]
        if len(idx) < 3:
            continue
        others = m[1:, 1:].copy()
        np.fill_diagonal(others, 0.0)
        for tau in TAUS:
            if m[0, 1:].max() < tau and others.max() >= tau:
                voted[tau][t] = idx[1 + int(np.argmax(others.sum(1)))]   # the others' medoid
    out["medoid"] = med
    out.update({f"outvoted {tau}": v for tau, v in voted.items()})
    return out


def _to_centre(b: np.ndarray) -> np.ndarray:
    return np.concatenate([b[..., :2] + b[..., 2:] / 2, b[..., 2:]], -1)


def _to_corner(c: np.ndarray) -> np.ndarray:
    return np.concatenate([c[..., :2] - c[..., 2:] / 2, c[..., 2:]], -1)


def fusions(log: dict) -> dict:
    """Box each fusion rule outputs on every frame: ``{rule: (T, 4)}`` x, y, w, h."""
    boxes, valid = np.asarray(log["boxes"], np.float64), np.asarray(log["valid"], bool)
    c = _to_centre(boxes)
    T = len(boxes)
    out = {"mean": np.zeros((T, 4)), "median": np.zeros((T, 4))}
    out.update({f"consensus {tau}": np.zeros((T, 4)) for tau in CONSENSUS})
    for t in range(T):
        idx = np.flatnonzero(valid[t])
        if len(idx) == 0 or idx[0] != 0:           # no initial template: keep slot 0's box
            for v in out.values():
                v[t] = boxes[t, 0]
            continue
        out["mean"][t] = _to_corner(c[t, idx].mean(0))
        out["median"][t] = _to_corner(np.median(c[t, idx], 0))
        m = pairwise_iou(boxes[t, idx])[0]
        for tau in CONSENSUS:
            keep = idx[m >= tau]                    # always holds slot 0 (IoU 1 with itself)
            out[f"consensus {tau}"][t] = _to_corner(c[t, keep].mean(0))
    return out


def score(logs: dict) -> dict:
    """Per rule: the mean over sequences of the per-frame IoU the rule's picks give, the
    sequences where it beats / loses to ``single`` by more than 0.01, and the share of
    frames with two or more templates where it leaves the initial template."""
    per = {}
    for name, log in logs.items():
        iou = np.nan_to_num(log["ious"], nan=0.0)
        multi = log["valid"].sum(1) > 1
        for rule, c in choices(log).items():
            per.setdefault(rule, {})[name] = (float(iou[np.arange(len(c)), c].mean()),
                                              float((c != 0)[multi].mean()) if multi.any() else 0.0)
        if "gt" in log:
            gt = np.asarray(log["gt"], np.float64)
            for rule, b in fusions(log).items():
                fused = np.nan_to_num(metrics.iou(b, gt), nan=0.0)
                moved = np.abs(b - log["boxes"][:, 0]).max(1) > 1e-9
                per.setdefault(rule, {})[name] = (float(fused.mean()),
                                                  float(moved[multi].mean()) if multi.any() else 0.0)
    base = np.array([v[0] for v in per["single"].values()])
    res = {}
    for rule, seqs in per.items():
        x = np.array([v[0] for v in seqs.values()])
        res[rule] = {"iou": float(x.mean()), "wins": int((x - base > 0.01).sum()),
                     "losses": int((x - base < -0.01).sum()),
                     "switch": float(np.mean([v[1] for v in seqs.values()])),
                     "per_sequence": {k: v[0] for k, v in seqs.items()}}
    return res


@one_line_errors
def main():
    a, paths = split_args(__doc__)
    t = Tracker.from_pretrained(matcher=a.matcher, variant="ml")
    logs = {}
    for p in tqdm(paths, desc=f"{a.matcher} ml"):
        seq = load_quietly(p)
        logs[seq.name] = log_trajectory(t, seq)
    res = score(logs)
    print(f"{'rule':14s}  IoU     wins/losses vs single  leaves the initial template")
    for rule, r in res.items():
        print(f"{rule:14s}  {r['iou']:.4f}  {r['wins']:2d}/{r['losses']:2d}"
              f"                  {100 * r['switch']:5.1f} %")
    out = Path(a.out or ROOT / "reports" / f"switch_signals_{a.matcher}.json")
    write_json(out, {"matcher": a.matcher, "sequences": list(logs), "rules": res}, indent=1)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
