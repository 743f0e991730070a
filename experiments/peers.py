"""Peer trackers (OpenCV's) through OUR evaluator, on the same frames and ground truth.

    python experiments/peers.py --peers nanotrack csrt --sequences VALIDATION|ALL|NAME...
        [--data ../shared/data/sequences] [--tag T] [--force]

Every peer is run with ``rdt_jax.evaluation.run_sequence`` (through ``benchmark.run_protocol``) (initial box = the first valid
ground truth, fps = updates per second of tracker time, first update excluded, image
decoding excluded) and scored with ``rdt_jax.metrics`` (OTB one-pass evaluation), exactly
as our own variants are in ``internal_comparison.py``.

Results go through the benchmark's result cache (``rdt_jax.benchmark.cached_run``), shared
with ``experiments/bench.py``: ``results/bench/cv2-<peer>/ope/<seq>.npz`` (boxes and
per-frame times), keyed by the OpenCV version (another version's results are recomputed).
``results/peers/<peer>/summary.json`` holds AUC, P@20, fps and the per-sequence scores
(``summary_<tag>.json`` for a sequence set other than VALIDATION).

Kinds: csrt, kcf, mil (``cv2`` or ``cv2.legacy``), mosse, medianflow, tld (``cv2.legacy``,
opencv-contrib only), nanotrack (``cv2.TrackerNano`` with the NanoTrack v2 ONNX files in
``../shared/peers/nanotrackv2``). A kind the installed cv2 lacks is reported and skipped.

This module imports only ``rdt_jax.datasets``, ``rdt_jax.metrics``, ``rdt_jax.benchmark``
and ``rdt_jax.evaluation`` (no JAX), so it runs in the light ``.venv-peers`` (``make peers``).
"""
from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from experiments.common import DEFAULT_DATA, one_line_errors  # noqa: E402
from experiments.configs import splits  # noqa: E402
from rdt_jax import benchmark, datasets, evaluation, metrics  # noqa: E402

NANO_DIR = ROOT.parent / "shared" / "peers" / "nanotrackv2"
KINDS = ("csrt", "kcf", "mil", "mosse", "medianflow", "tld", "nanotrack")
# kind -> (factory name, where to look: "main" = cv2, "legacy" = cv2.legacy), first found wins
_FACTORIES = {
    "csrt": [("TrackerCSRT_create", "main"), ("TrackerCSRT_create", "legacy")],
    "kcf": [("TrackerKCF_create", "main"), ("TrackerKCF_create", "legacy")],
    "mil": [("TrackerMIL_create", "main"), ("TrackerMIL_create", "legacy")],
    "mosse": [("TrackerMOSSE_create", "legacy")],
    "medianflow": [("TrackerMedianFlow_create", "legacy")],
    "tld": [("TrackerTLD_create", "legacy")],
}


class PeerUnavailable(RuntimeError):
    """The installed cv2 has no such tracker (or its model files are missing)."""


def _find_factory(kind: str):
    for name, where in _FACTORIES[kind]:
        mod = cv2 if where == "main" else getattr(cv2, "legacy", None)
        f = getattr(mod, name, None) if mod is not None else None
        if f is not None:
            return f, where
    return None, None


def nano_params(model_dir: Path = NANO_DIR):
    backbone, head = Path(model_dir) / "backbone.onnx", Path(model_dir) / "head.onnx"
    for p in (backbone, head):
        if not p.is_file():
            raise PeerUnavailable(f"nanotrack: model file {p} is missing")
    p = cv2.TrackerNano_Params()
    p.backbone = str(backbone)
    p.neckhead = str(head)
    return p


class OpenCVTracker:
    """An OpenCV tracker behind our tracker interface: ``init(image_rgb, box)`` and
    ``update(image_rgb) -> (x, y, w, h)``; images are RGB uint8 (as ``rdt_jax.datasets``
    gives them) and are fed to OpenCV as BGR.

    The init box goes to the new-API trackers (csrt, kcf, mil, nanotrack) as an int tuple
    (``cv::Rect``) and to the legacy ones as floats (``cv::Rect2d``). When ``update``
    reports a failure with no usable box (w or h <= 0: KCF, MOSSE, MedianFlow, TLD do
    this), the last box is kept, as our evaluator does for an unreadable frame;
    ``failures`` counts such frames. A box returned with ``ok`` false but a positive size
    is used as is.
    """

    def __init__(self, kind: str, model_dir: Path = NANO_DIR):
        kind = kind.lower()
        if kind not in KINDS:
            raise ValueError(f"unknown peer {kind!r}; choose from {', '.join(KINDS)}")
        self.kind = kind
        if kind == "nanotrack":
            if not hasattr(cv2, "TrackerNano_create"):
                raise PeerUnavailable(f"nanotrack: cv2 {cv2.__version__} has no TrackerNano "
                                      "(needs opencv >= 4.7)")
            self._params = nano_params(model_dir)
            self._factory = lambda: cv2.TrackerNano_create(self._params)
            self.api = "main"
        else:
            f, where = _find_factory(kind)
            if f is None:
                raise PeerUnavailable(
                    f"{kind}: cv2 {cv2.__version__} at {Path(cv2.__file__).parent} has no "
                    f"{_FACTORIES[kind][0][0]} (cv2.legacy trackers need "
                    "opencv-contrib-python-headless: run it in .venv-peers, `make peers`)")
            self._factory, self.api = f, where
        self._t = None
        self.last = None
        self.failures = 0

    @property
    def name(self) -> str:
        return self.kind

    def init(self, image_rgb, box) -> None:
        self._t = self._factory()
        img = datasets.swap_red_blue(np.asarray(image_rgb))
        b = np.asarray(box, np.float64)
        if self.api == "legacy":
            r = tuple(float(v) for v in b)
        else:
            r = tuple(int(round(v)) for v in b)
        ret = self._t.init(img, r)
        if ret is False:  # the legacy API returns a bool; the new one returns None
            raise RuntimeError(f"{self.kind}: init failed on box {r}")
        self.last = np.asarray(r, np.float64)
        self.failures = 0

    def update(self, image_rgb):
        img = datasets.swap_red_blue(np.asarray(image_rgb))
        ok, r = self._t.update(img)
        r = np.asarray(r, np.float64).reshape(-1)
        if r.size == 4 and np.all(np.isfinite(r)) and r[2] > 0 and r[3] > 0:
            self.last = r
        else:
            self.failures += 1
        return tuple(float(v) for v in self.last)


def available(kind: str) -> tuple[bool, str]:
    try:
        OpenCVTracker(kind)
        return True, ""
    except PeerUnavailable as e:
        return False, str(e)


def resolve_sequences(spec) -> list[str]:
    return splits.resolve(spec)


def _load(path: Path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return datasets.load_sequence(path)


def peer_name(kind: str) -> str:
    """The peer's name in the result cache (the same as ``experiments/bench.py``'s)."""
    return f"cv2-{kind}"


def peer_key() -> str:
    """Cache key of every peer: results made by another OpenCV version are recomputed."""
    return f"cv2-{cv2.__version__}"


def run_peer(kind: str, seqs, cache: benchmark.ResultCache, force: bool = False, log=print) -> dict:
    """Track every sequence with one peer (OPE, through the shared result cache) -> summary."""
    scores, per, results = [], {}, []
    for seq in seqs:
        made = []

        def make():
            made.append(OpenCVTracker(kind))
            return made[-1]

        r, cached = benchmark.cached_run(cache, make, seq, "ope", peer_name(kind), peer_key(), force)
        sc = r.score(seq)
        fps = benchmark.fps_of([r])
        scores.append(sc)
        results.append(r)
        per[seq.name] = {"auc": round(float(sc.auc), 4), "precision20": round(float(sc.precision20), 4),
                         "fps": round(float(fps), 1), "frames": int(len(r.boxes[0])),
                         # frames where the peer gave no usable box (known for fresh runs only)
                         "failures": int(made[-1].failures) if made else None}
        log(f"  {kind:>10} {seq.name:>14}: AUC {sc.auc:.3f}  P@20 {sc.precision20:.3f}  "
            f"fps {fps:7.1f}{'  (cached)' if cached else ''}")
    agg = metrics.aggregate(scores)
    return {"peer": kind, "cv2": cv2.__version__, "auc": float(agg["auc"]),
            "precision20": float(agg["precision20"]),
            "fps": benchmark.fps_of(results),
            "fps_median_sequence": float(np.median([p["fps"] for p in per.values()])),
            "sequences": list(per), "per_sequence_auc": {s.name: float(c.auc) for s, c in zip(seqs, scores)},
            "per_sequence": per,
            "success_curve": [float(v) for v in agg["success_curve"]],
            "precision_curve": [float(v) for v in agg["precision_curve"]]}


@one_line_errors
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--peers", nargs="+", default=list(KINDS), help=" | ".join(KINDS))
    ap.add_argument("--sequences", nargs="+", default=["VALIDATION"],
                    help="VALIDATION | ALL | TRAIN | sequence names")
    ap.add_argument("--data", default=DEFAULT_DATA)
    ap.add_argument("--out", default=str(ROOT / "results" / "peers"), help="summaries")
    ap.add_argument("--cache", default=str(ROOT / "results" / "bench"),
                    help="result cache, shared with experiments/bench.py")
    ap.add_argument("--tag", default=None, help="summary_<tag>.json (default: by sequence set)")
    ap.add_argument("--force", action="store_true", help="recompute cached boxes")
    a = ap.parse_args(argv)
    unknown = [k for k in a.peers if k.lower() not in KINDS]
    if unknown:                     # a typo: said before any sequence is loaded
        print(f"error: unknown peer(s) {', '.join(unknown)}; choose from {', '.join(KINDS)}",
              file=sys.stderr)
        return 2
    names = resolve_sequences(a.sequences)
    paths = [Path(a.data) / s for s in names]
    missing = [str(p) for p in paths if not p.is_dir()]
    if missing:
        print(f"error: missing sequences: {', '.join(missing)}", file=sys.stderr)
        return 2
    spec = a.sequences[0].upper() if len(a.sequences) == 1 else ""
    tag = a.tag if a.tag is not None else ("" if spec == "VALIDATION" else spec.lower() if spec in ("ALL", "TRAIN") else "custom")
    seqs = [_load(p) for p in paths]
    out = Path(a.out)
    print(f"cv2 {cv2.__version__} ({Path(cv2.__file__).parent}); {len(seqs)} sequences", flush=True)
    res, skipped = {}, {}
    for k in a.peers:
        k = k.lower()
        ok, why = available(k)
        if not ok:
            print(f"skipping {why}", flush=True)
            skipped[k] = why
            continue
        res[k] = run_peer(k, seqs, benchmark.ResultCache(a.cache), a.force,
                          log=lambda s: print(s, flush=True))
        evaluation.write_json(out / k / (f"summary_{tag}.json" if tag else "summary.json"), res[k])
    lines = [f"| peer | AUC | P@20 | fps | sequences |", "|---|---|---|---|---|"]
    lines += [f"| {k} | {r['auc']:.3f} | {r['precision20']:.3f} | {r['fps']:.1f} | {len(r['sequences'])} |"
              for k, r in res.items()]
    lines += [f"| {k} | skipped: {why} | | | |" for k, why in skipped.items()]
    print("\n" + "\n".join(lines))
    if res:
        print("\nper-sequence AUC\n| sequence | " + " | ".join(res) + " |\n|---|" + "---|" * len(res))
        for s in seqs:
            print(f"| {s.name} | " + " | ".join(f"{r['per_sequence_auc'][s.name]:.3f}" for r in res.values()) + " |")
    return 0 if res or not a.peers else 1


if __name__ == "__main__":
    sys.exit(main())
