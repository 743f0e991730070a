"""OTB benchmark protocols (OPE, TRE, SRE), per-attribute scores and a result cache.

Numpy only (no JAX): the peers' light virtual environment imports it too.

Protocols, as the OTB toolkit (``tracker_benchmark_v1.0``) defines them:

- ``ope``: one run from the first frame, initialised with its ground truth.
- ``tre`` (``splitSeqTRE.m``): 20 runs, each from a start frame to the end of the sequence,
  initialised with the ground truth there. Candidate starts are the frames with a usable
  ground-truth box (all of x, y, w, h > 0 and finite, as the toolkit requires); of those,
  only the ones leaving at least 20 frames to the end; the chosen candidate indices are
  ``[floor(1 : E/19 : E), E]`` (MATLAB, 1-based; E = number of candidates), so the first
  start is the first usable frame and the last one is 20 frames from the end. A
  sequence with fewer than 20 frames after its first usable box gets the OPE run only.
  The toolkit also drops the frames its own ``initOmit/<seq>.txt`` lists (8 OTB-2013
  sequences, Girl among them); those are not applied here (docs/benchmark.md).
- ``sre`` (``shiftInitBB.m``): 12 runs from the first frame with a perturbed initial box:
  ``left``/``right``/``up``/``down`` move the box by ``ceil(0.1 w)`` / ``ceil(0.1 h)``;
  ``topLeft``/``topRight``/``bottomLeft``/``bottomRight`` move that corner outwards by
  ``round(0.1 w)``, ``round(0.1 h)`` (the opposite corner stays, so the box grows);
  ``scale_8/9/11/12`` scale w and h by 0.8/0.9/1.1/1.2 about the centre (rounded). The box
  is then clipped to the image (1-based pixel convention of the toolkit). Rounding is
  MATLAB's (halves away from zero).

Scoring (``genPerfMat.m``): each run is scored like OPE (its first box replaced by the
ground truth of its start frame, frames without a usable ground truth left out as
got10k's UAV123 scoring does, where the MATLAB toolkit counts them: see ``metrics``); within a sequence the per-threshold success counts of all runs are summed
and divided by the total number of scored frames (longer runs weigh more), and the curves
are then averaged over sequences (each sequence weighs the same).
"""
from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import time
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Mapping, Optional, Sequence

import numpy as np

from rdt_jax import metrics

PROTOCOLS = ("ope", "tre", "sre")
TRE_SEGMENTS = 20
TRE_MIN_LEN = 20
SRE_SHIFTS = ("left", "right", "up", "down", "topLeft", "topRight", "bottomLeft",
              "bottomRight", "scale_8", "scale_9", "scale_11", "scale_12")
_SRE_RATIO = {"scale_8": 0.8, "scale_9": 0.9, "scale_11": 1.1, "scale_12": 1.2}
# the paper's 8 attributes (OTB abbreviations of otb_attributes.csv) -> names
ATTRIBUTES = {
    "BC": "background clutter", "IV": "illumination variation", "IPR": "in-plane rotation",
    "LR": "low resolution", "OCC": "occlusion", "OPR": "out-of-plane rotation",
    "OV": "out of view", "SV": "scale variation",
}


class BenchmarkError(ValueError):
    """Bad benchmark input (unknown protocol, unreadable attribute or result file)."""


def matlab_round(x):
    """MATLAB ``round``: halves away from zero (numpy rounds halves to even)."""
    x = np.asarray(x, np.float64)
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


# ----------------------------------------------------------------------------- protocols
def usable_boxes(gt: np.ndarray, valid: Optional[np.ndarray] = None) -> np.ndarray:
    """``(N,)`` bool: ground truth the OTB toolkit accepts as a start (x, y, w, h > 0, finite)."""
    gt = np.asarray(gt, np.float64).reshape(-1, 4)
    with np.errstate(invalid="ignore"):
        ok = np.all(np.isfinite(gt), axis=1) & np.all(gt > 0, axis=1)
    if valid is not None:
        ok &= np.asarray(valid, bool).reshape(-1)
    return ok


def tre_starts(gt: np.ndarray, valid: Optional[np.ndarray] = None, n_seg: int = TRE_SEGMENTS,
               min_len: int = TRE_MIN_LEN) -> np.ndarray:
    """0-based start frames of the TRE runs (``splitSeqTRE.m``): int, sorted, ``n_seg`` of
    them once 19 or more candidates exist (fewer, with repeats, on short sequences, as
    the toolkit does), or ``[first usable]`` when no start leaves ``min_len`` frames.
    Raises ``BenchmarkError`` when no frame has a usable box."""
    n = len(np.asarray(gt).reshape(-1, 4))
    idx = np.flatnonzero(usable_boxes(gt, valid))            # candidate frames, 0-based
    if idx.size == 0:
        raise BenchmarkError("no frame has a usable ground-truth box to start from")
    ok = np.flatnonzero(n - idx >= min_len)                  # seq.len - Idx(i) + 1 >= minNum
    if ok.size == 0:
        return idx[:1].copy()
    e = int(ok[-1]) + 1                                      # endSegIdx, 1-based
    step = e / (n_seg - 1)
    k = np.arange(0, int(math.floor((e - 1) / step + 1e-10)) + 1)
    one_based = np.concatenate([np.floor(1 + k * step), [e]]).astype(int)
    return idx[one_based - 1]


def sre_box(box, kind: str, image_size) -> np.ndarray:
    """One SRE initial box (``shiftInitBB.m``): ``box`` x, y, w, h; ``image_size`` (W, H)."""
    r = np.asarray(box, np.float64).reshape(4).copy()
    img_w, img_h = image_size
    br_x, br_y = r[0] + r[2] - 1, r[1] + r[3] - 1
    if kind in _SRE_RATIO:
        cx, cy = r[0] + r[2] / 2, r[1] + r[3] / 2
        w, h = _SRE_RATIO[kind] * r[2], _SRE_RATIO[kind] * r[3]
        r = matlab_round([cx - w / 2, cy - h / 2, w, h])
    elif kind == "left":
        r[0] -= math.ceil(0.1 * r[2])
    elif kind == "right":
        r[0] += math.ceil(0.1 * r[2])
    elif kind == "up":
        r[1] -= math.ceil(0.1 * r[3])
    elif kind == "down":
        r[1] += math.ceil(0.1 * r[3])
    elif kind in ("topLeft", "topRight", "bottomLeft", "bottomRight"):
        if kind in ("topLeft", "bottomLeft"):
            r[0] = matlab_round(r[0] - 0.1 * r[2])
        else:
            br_x = matlab_round(br_x + 0.1 * r[2])
        if kind in ("topLeft", "topRight"):
            r[1] = matlab_round(r[1] - 0.1 * r[3])
        else:
            br_y = matlab_round(br_y + 0.1 * r[3])
        r[2], r[3] = br_x - r[0] + 1, br_y - r[1] + 1
    else:
        raise BenchmarkError(f"unknown SRE shift {kind!r}; choose from {', '.join(SRE_SHIFTS)}")
    r[0] = max(r[0], 1.0)
    r[1] = max(r[1], 1.0)
    if r[0] + r[2] - 1 > img_w:
        r[2] = img_w - r[0] + 1
    if r[1] + r[3] - 1 > img_h:
        r[3] = img_h - r[1] + 1
    return r


def sre_boxes(box, image_size) -> np.ndarray:
    """``(12, 4)`` SRE initial boxes in ``SRE_SHIFTS`` order."""
    return np.stack([sre_box(box, k, image_size) for k in SRE_SHIFTS])


@dataclass(frozen=True)
class Run:
    """One tracker run: from frame ``start`` to the end, initialised with ``init_box``."""

    start: int
    init_box: tuple
    label: str


def protocol_runs(protocol: str, seq) -> List[Run]:
    """The runs a protocol makes on ``seq`` (anything with ``gt``, ``valid``, ``size``)."""
    protocol = check_protocol(protocol)
    gt, valid = np.asarray(seq.gt, np.float64), np.asarray(seq.valid, bool)
    if protocol == "ope":
        first = np.flatnonzero(valid)
        if first.size == 0 or first[0] != 0:
            raise BenchmarkError(f"{seq.name}: the first frame has no valid ground-truth box")
        return [Run(0, tuple(gt[0]), "ope")]
    if protocol == "tre":
        return [Run(int(s), tuple(gt[s]), f"tre{i:02d}@{int(s)}")
                for i, s in enumerate(tre_starts(gt, valid))]
    if not valid[0]:
        raise BenchmarkError(f"{seq.name}: the first frame has no valid ground-truth box")
    boxes = sre_boxes(gt[0], seq.size)
    return [Run(0, tuple(b), k) for k, b in zip(SRE_SHIFTS, boxes)]


def check_protocol(protocol: str) -> str:
    p = str(protocol).lower()
    if p not in PROTOCOLS:
        raise BenchmarkError(f"unknown protocol {protocol!r}; choose from {', '.join(PROTOCOLS)}")
    return p


# ----------------------------------------------------------------------------- scoring
def _run_frames(boxes, run: Run, gt: np.ndarray, valid: np.ndarray):
    """A run's boxes with the ground truth and validity of the frames they cover."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)[: len(gt) - run.start]
    return boxes, gt[run.start: run.start + len(boxes)], valid[run.start: run.start + len(boxes)]


def score_runs(run_boxes: Sequence[np.ndarray], runs: Sequence[Run], gt: np.ndarray,
               valid: np.ndarray, name: str = "") -> metrics.SeqScore:
    """One sequence's score over all its runs, pooled as ``genPerfMat.m`` does: every
    run's per-frame IoUs and centre errors (first box = ground truth of its start) go into
    one set of curves."""
    gt = np.asarray(gt, np.float64)
    valid = np.asarray(valid, bool)
    ious, errs = [], []
    for boxes, run in zip(run_boxes, runs):
        boxes, g, v = _run_frames(boxes, run, gt, valid)
        sc = metrics.evaluate_sequence(boxes, g, v)
        ok = metrics.scored_mask(g, v, first_given=True)
        ious.append(np.nan_to_num(sc.ious[ok], nan=-1.0))  # NaN prediction -> failure
        errs.append(np.nan_to_num(sc.errors[ok], nan=np.inf))
    iou_all = np.concatenate(ious) if ious else np.zeros(0)
    err_all = np.concatenate(errs) if errs else np.zeros(0)
    succ = metrics.success_curve(iou_all)
    prec = metrics.precision_curve(err_all)
    return metrics.SeqScore(auc=metrics.auc(succ), precision20=metrics.precision20(prec),
                            success_curve=succ, precision_curve=prec, ious=iou_all,
                            errors=err_all, n_scored=int(iou_all.size), name=name)


def tracked_ious(run_boxes: Sequence[np.ndarray], runs: Sequence[Run], gt: np.ndarray,
                 valid: np.ndarray) -> np.ndarray:
    """Every run's IoUs on its valid frames after its start (the given box left out, as
    GOT-10k scores), concatenated; NaN where the prediction is NaN. The input of
    ``metrics.average_overlap``."""
    gt = np.asarray(gt, np.float64)
    valid = np.asarray(valid, bool)
    out = []
    for boxes, run in zip(run_boxes, runs):
        boxes, g, v = _run_frames(boxes, run, gt, valid)
        ok = metrics.scored_mask(g, v, first_given=True)
        ok[:1] = False
        with np.errstate(invalid="ignore"):
            out.append(metrics.iou(boxes[ok], g[ok]))
    return np.concatenate(out) if out else np.zeros(0)


# ----------------------------------------------------------------------------- attributes
def load_attributes(path) -> Dict[str, set]:
    """``{sequence: {abbreviation, ...}}`` from a CSV with a ``sequence`` column and one
    0/1 column per attribute (the header of ``otb_attributes.csv``)."""
    path = Path(path)
    if not path.is_file():
        raise BenchmarkError(f"attribute file not found: {path}")
    out: Dict[str, set] = {}
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:    # -sig: a BOM is not data
            rows = list(csv.reader(f))
    except (UnicodeDecodeError, csv.Error) as e:
        raise BenchmarkError(f"{path}: not a UTF-8 CSV file ({e})") from None
    if not rows or not rows[0] or rows[0][0].strip().lower() != "sequence":
        raise BenchmarkError(f"{path}: the first column of the header must be 'sequence'")
    head = [h.strip() for h in rows[0]]
    for k, row in enumerate(rows[1:], start=2):
        if not row or not row[0].strip():
            continue
        if len(row) != len(head):
            raise BenchmarkError(f"{path}:{k}: {len(row)} fields, the header has {len(head)}")
        try:
            flags = [float(v) for v in row[1:]]
        except ValueError:
            flags = None
        if flags is None or any(v not in (0.0, 1.0) for v in flags):
            raise BenchmarkError(f"{path}:{k}: attribute flags must be 0 or 1")
        out[row[0].strip()] = {a for a, v in zip(head[1:], flags) if v}
    return out


def attribute_scores(scores: Mapping[str, metrics.SeqScore], attrs: Mapping[str, set],
                     which: Iterable[str] = tuple(ATTRIBUTES)) -> Dict[str, dict]:
    """Per attribute, the aggregate (``metrics.aggregate``) over the scored sequences that
    have it, plus ``sequences`` (their names); attributes no scored sequence has get
    ``n_sequences`` 0 and NaN scores."""
    out = {}
    for a in which:
        names = [s for s in scores if a in attrs.get(s, set())]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            agg = metrics.aggregate({s: scores[s] for s in names})
        agg["sequences"] = names
        out[a] = agg
    return out


# ----------------------------------------------------------------------------- results
@dataclass
class SeqResult:
    """A tracker's runs on one sequence under one protocol."""

    tracker: str
    protocol: str
    sequence: str
    runs: List[Run]
    boxes: List[np.ndarray]
    times: List[np.ndarray] = field(default_factory=list)
    key: str = ""

    def timed_updates(self) -> List[np.ndarray]:
        """Each run's update times that count towards fps: slot 0 (the init frame) and the
        first update (compilation, for ours) left out, as ``RunResult.fps`` does; a run
        with a single update keeps it."""
        out = []
        for t in self.times:
            u = np.asarray(t[1:], np.float64)
            out.append(u[1:] if len(u) > 1 else u)
        return out

    @property
    def n_updates(self) -> int:
        return int(sum(len(u) for u in self.timed_updates()))

    @property
    def seconds(self) -> float:
        return float(sum(u.sum() for u in self.timed_updates()))

    def score(self, seq) -> metrics.SeqScore:
        return score_runs(self.boxes, self.runs, seq.gt, seq.valid, self.sequence)

    def tracked_ious(self, seq) -> np.ndarray:
        return tracked_ious(self.boxes, self.runs, seq.gt, seq.valid)


def _safe(name: str) -> str:
    bad = set('/\\:*?"<>|') | {os.sep}
    return "".join("_" if c in bad or ord(c) < 32 else c for c in name) or "_"


class ResultCache:
    """Results on disk: ``ROOT/<tracker>/<protocol>/<sequence>.npz``, one file per
    (tracker, protocol, sequence), holding the runs, boxes, times and the tracker's
    config ``key``; a file with another key is stale (recomputed)."""

    def __init__(self, root):
        self.root = Path(root)

    def path(self, tracker: str, protocol: str, sequence: str) -> Path:
        return self.root / _safe(tracker) / check_protocol(protocol) / f"{_safe(sequence)}.npz"

    def load(self, tracker: str, protocol: str, sequence: str, key: Optional[str] = None,
             digest: Optional[str] = None, legacy_digest: Optional[str] = None) -> Optional[SeqResult]:
        """The cached result, or None when absent, unreadable (empty, truncated, parts that
        disagree), made with another key (``key=None`` accepts any) or on another sequence
        of the same name (``digest``, from ``sequence_digest``; None accepts any; a result
        cached with the earlier digest is compared with ``legacy_digest``,
        ``sequence_digest(seq, 1)``, and refused without it)."""
        p = self.path(tracker, protocol, sequence)
        if not p.is_file():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                return self._read(z, tracker, protocol, sequence, key, digest, legacy_digest)
        except (OSError, EOFError, ValueError, KeyError, TypeError, json.JSONDecodeError,
                zipfile.BadZipFile):
            return None

    @staticmethod
    def _read(z, tracker, protocol, sequence, key, digest, legacy_digest=None) -> Optional[SeqResult]:
        meta = json.loads(str(z["meta"]))
        if not isinstance(meta, dict):
            return None
        if key is not None and meta.get("key") != key:
            return None
        if digest is not None:
            # a result cached with the earlier digest (boxes only) is checked against that one
            want = digest if meta.get("digest_revision", 1) >= 2 else legacy_digest
            if want is None or meta.get("sequence_digest") != want:
                return None
        lens = z["lengths"].astype(int)
        tl = z["time_lengths"].astype(int)
        n_runs = len(z["starts"])
        if (len(lens) != n_runs or len(tl) != n_runs or len(z["init_boxes"]) != n_runs
                or len(meta.get("labels", ())) != n_runs or int(lens.sum()) != len(z["boxes"])
                or int(tl.sum()) != len(z["times"])):
            return None                 # a file whose parts do not agree: recomputed
        cut = np.cumsum(lens)[:-1]
        boxes = np.split(z["boxes"], cut) if len(lens) else []
        times = np.split(z["times"], np.cumsum(tl)[:-1]) if len(tl) else []
        runs = [Run(int(s), tuple(map(float, b)), str(l))
                for s, b, l in zip(z["starts"], z["init_boxes"], meta["labels"])]
        return SeqResult(tracker, protocol, sequence, runs, boxes, times, meta.get("key", ""))

    def save(self, r: SeqResult, digest: Optional[str] = None) -> Path:
        p = self.path(r.tracker, r.protocol, r.sequence)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(p.name + ".tmp.npz")
        meta = {"key": r.key, "labels": [u.label for u in r.runs], "tracker": r.tracker,
                "sequence_digest": digest, "digest_revision": DIGEST_REVISION,
                "written": time.strftime("%Y-%m-%d %H:%M:%S")}
        np.savez(tmp, meta=json.dumps(meta),
                 starts=np.array([u.start for u in r.runs], np.int64),
                 init_boxes=np.array([u.init_box for u in r.runs], np.float64).reshape(-1, 4),
                 lengths=np.array([len(b) for b in r.boxes], np.int64),
                 boxes=(np.concatenate(r.boxes) if r.boxes else np.zeros((0, 4))),
                 time_lengths=np.array([len(t) for t in r.times], np.int64),
                 times=(np.concatenate(r.times) if r.times else np.zeros(0)))
        tmp.replace(p)
        return p

    def trackers(self) -> List[str]:
        return sorted(d.name for d in self.root.iterdir() if d.is_dir()) if self.root.is_dir() else []


class _DecodedOnce:
    """A sequence whose frames are decoded once and kept (TRE and SRE revisit every frame
    up to 20 times), when they fit in ``limit`` bytes; otherwise decoded on each visit."""

    def __init__(self, seq, limit: float = 1.5e9):
        self._seq, self._frames = seq, {}
        w, h = seq.size
        self._keep = len(seq) * w * h * 3 <= limit

    def __getattr__(self, k):
        return getattr(self._seq, k)

    def __len__(self):
        return len(self._seq)

    def frame(self, i: int):
        if not self._keep:
            return self._seq.frame(i)
        if i not in self._frames:
            self._frames[i] = self._seq.frame(i)
        return self._frames[i]


def run_protocol(tracker, seq, protocol: str, name: str = "", key: str = "",
                 use_gt: bool = False, on_run: Optional[Callable[[int], None]] = None) -> SeqResult:
    """Every run of ``protocol`` on ``seq`` with ``tracker`` (``init``/``update``)."""
    from rdt_jax import evaluation
    runs = protocol_runs(protocol, seq)
    if len(runs) > 1:
        seq = _DecodedOnce(seq)
    boxes, times = [], []
    for i, run in enumerate(runs):
        r = evaluation.run_sequence(tracker, seq, init_box=np.asarray(run.init_box), start=run.start,
                                    use_gt=use_gt)
        boxes.append(r.boxes)
        times.append(np.concatenate([[0.0], r.times]))     # slot 0: the init frame
        if on_run:
            on_run(i)
    return SeqResult(name, check_protocol(protocol), seq.name, runs, boxes, times, key)


DIGEST_REVISION = 2   # 2: the frame files too; 1 (results cached before 2026-12-20): boxes only


def sequence_digest(seq, revision: int = DIGEST_REVISION) -> str:
    """What tells two sequences of the same name apart in the cache, or one sequence before
    and after its images changed: the length, the ground truth, and each frame file's name
    and size (a video's size), as a short hash. File times are left out, so a copied
    dataset keeps its results. ``revision=1`` is the earlier digest (length and ground truth
    only), which results cached before the frames were covered carry."""
    h = hashlib.sha1(str(len(seq)).encode())
    gt = getattr(seq, "gt", None)
    if gt is not None:
        h.update(np.ascontiguousarray(np.asarray(gt, np.float64)).tobytes())
    if revision < 2:
        return h.hexdigest()[:16]
    frames = getattr(seq, "frames", None)
    files = [f for f in frames if isinstance(f, (str, Path))] if isinstance(frames, (list, tuple)) else []
    if not files and isinstance(getattr(seq, "path", None), (str, Path)):
        files = [seq.path]               # a video file
    for f in files:
        try:
            size = Path(f).stat().st_size
        except (OSError, TypeError):
            size = -1
        h.update(f"{Path(f).name}:{size};".encode())
    return h.hexdigest()[:16]


def cached_run(cache: ResultCache, make_tracker: Callable[[], object], seq, protocol: str,
               name: str, key: str, force: bool = False, use_gt: bool = False,
               on_run: Optional[Callable[[int], None]] = None):
    """``(SeqResult, was_cached)``: the cached result for (name, protocol, seq) with this
    ``key`` on this very sequence (``sequence_digest``), or a fresh run (saved) when
    absent, stale or ``force``."""
    if not force:
        r = cached_result(cache, seq, protocol, name, key)
        if r is not None:
            return r, True
    r = run_protocol(make_tracker(), seq, protocol, name, key, use_gt, on_run)
    cache.save(r, sequence_digest(seq))
    return r, False


def cached_result(cache: ResultCache, seq, protocol: str, name: str, key: str):
    """The cached ``SeqResult`` for (name, protocol, seq) made with ``key`` on this very
    sequence (its digest, or the older digest a result was saved with), else None."""
    return cache.load(name, protocol, seq.name, key, sequence_digest(seq), sequence_digest(seq, 1))


def fps_of(results: Iterable[SeqResult]) -> float:
    """Updates per second of tracker time over results (``SeqResult.timed_updates``: the
    init frame and the first update of each run out)."""
    n, t = 0, 0.0
    for r in results:
        n += r.n_updates
        t += r.seconds
    return n / t if t > 0 else float("nan")


# ----------------------------------------------------------------------------- external
def read_otb_results(folder, sequences: Optional[Iterable[str]] = None) -> Dict[str, Dict[str, np.ndarray]]:
    """Published results in OTB format: ``folder/<Tracker>/<Sequence>.txt`` (or
    ``<Sequence>_<Tracker>.txt`` / ``<tracker>_<Sequence>.txt``), one x, y, w, h line per
    frame (comma, tab or space separated) -> ``{tracker: {sequence: (N, 4) boxes}}``.
    OPE results only; files that do not parse raise ``BenchmarkError``."""
    from rdt_jax import datasets
    folder = Path(folder)
    if not folder.is_dir():
        raise BenchmarkError(f"results folder not found: {folder}")
    want = set(sequences) if sequences is not None else None
    out: Dict[str, Dict[str, np.ndarray]] = {}
    for tdir in sorted(d for d in folder.iterdir() if d.is_dir() and not d.name.startswith(".")):
        res = {}
        for f in sorted(tdir.glob("*.txt")):
            seq = f.stem
            if seq.endswith(f"_{tdir.name}"):
                seq = seq[: -len(tdir.name) - 1]
            elif seq.startswith(f"{tdir.name}_"):
                seq = seq[len(tdir.name) + 1:]
            if want is not None and seq not in want:
                continue
            try:
                boxes = np.atleast_2d(datasets.parse_boxes(f))
            except datasets.DatasetError as e:
                raise BenchmarkError(f"{f}: not an OTB result file ({e})") from None
            if boxes.size == 0 or not np.isfinite(boxes).all(axis=1).any():
                raise BenchmarkError(f"{f}: not an OTB result file (no x,y,w,h line)")
            res[seq] = boxes
        if res:
            out[tdir.name] = res
    return out


def external_result(tracker: str, seq_name: str, boxes: np.ndarray) -> SeqResult:
    """An OTB-format result as a one-run OPE ``SeqResult`` (no timing)."""
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    return SeqResult(tracker, "ope", seq_name, [Run(0, tuple(b[0]), "ope")], [b], [], "external")

