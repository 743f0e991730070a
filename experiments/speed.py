"""Speed on the same frames, in one process: OpenCV's TrackerNano vs our NanoTrack port.

    .venv/bin/python experiments/speed.py [--seq Crossing] [--rounds 3] [--out reports/speed.json]
        [--also xcorr_nano:ml xcorr_nano:rdt ...]

Runs ``cv2.TrackerNano`` (through ``experiments/peers.py``'s wrapper), our
``Tracker(matcher="nanotrack", variant="single")`` and ``variant="ml"`` (the full pool of 4
templates, one added every 50 frames; the pool has a fixed shape, so every update scores all
4 slots whether they are filled or not) over the frames of one sequence, decoded once and
held in memory, with ``rdt_jax.evaluation.run_sequence``. The rounds are interleaved
(OpenCV, single, ml, OpenCV, single, ml, ...) so the machine's load weighs on each alike;
every tracker is warmed up (JIT compilation) first. Reported: the median per-frame update
time of each round, the median over rounds, fps = 1 / that, the ratio ours fps / OpenCV fps,
and the load average before and after. Nothing is pinned: the numbers are what a loaded
machine gives. ``--also MATCHER:VARIANT ...`` adds more of our trackers to the rounds (the
pool of 4, the shipped weights and policy).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "experiments"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from experiments.common import DEFAULT_DATA, heavy_imports, one_line_errors  # noqa: E402

from rdt_jax import datasets, evaluation, metrics  # noqa: E402


class InMemory:
    """A sequence whose frames are decoded once (so decoding is outside every round)."""

    def __init__(self, seq):
        self.name, self.gt, self.valid = seq.name, seq.gt, seq.valid
        self._frames = [seq.frame(i) for i in range(len(seq))]

    def __len__(self):
        return len(self._frames)

    def frame(self, i):
        return self._frames[i]


@one_line_errors
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seq", default="Crossing")
    ap.add_argument("--data", default=DEFAULT_DATA)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "reports" / "speed.json"))
    ap.add_argument("--also", nargs="*", default=[], metavar="MATCHER:VARIANT",
                    help="more of our trackers, e.g. xcorr_nano:ml xcorr_nano:rdt")
    a = ap.parse_args(argv)
    also = []
    for spec in a.also:
        name, _, variant = spec.partition(":")
        if not name or not variant:
            ap.error(f"--also takes MATCHER:VARIANT, not {spec!r}")
        also.append((name, variant))

    with heavy_imports():       # after argparse, so --help stays fast; a Ctrl-C here: exit 130
        import jax  # noqa: F401
        from peers import OpenCVTracker
        from rdt_jax.api import Tracker

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seq = InMemory(datasets.load_sequence(Path(a.data) / a.seq))
    box = evaluation.first_valid_box(seq)
    trackers = {
        "opencv_nano": OpenCVTracker("nanotrack"),
        "ours_single": Tracker(matcher="nanotrack", variant="single"),
        "ours_ml_pool4": Tracker(matcher="nanotrack", variant="ml", pool_size=4, interval=50),
    }
    for name, variant in also:
        trackers[f"ours_{name}_{variant}"] = Tracker(matcher=name, variant=variant)
    load0 = os.getloadavg()
    print(f"{a.seq}: {len(seq)} frames {seq.frame(0).shape}; cv2 {cv2.__version__} "
          f"threads {cv2.getNumThreads()}; jax {jax.__version__} {jax.devices()[0].platform}; "
          f"cpus {os.cpu_count()} (affinity {len(os.sched_getaffinity(0))}); "
          f"load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}", flush=True)
    for k, t in trackers.items():  # warm-up: JIT compilation, ONNX graph set-up
        t0 = time.perf_counter()
        evaluation.run_sequence(t, seq, init_box=box)
        print(f"  warm-up {k}: {time.perf_counter() - t0:.1f} s", flush=True)

    rounds = {k: [] for k in trackers}
    aucs = {}
    for r in range(a.rounds):
        for k, t in trackers.items():
            res = evaluation.run_sequence(t, seq, init_box=box)
            times = res.times[1:]
            rounds[k].append(float(np.median(times)))
            aucs[k] = float(metrics.evaluate_sequence(res.boxes, seq.gt, seq.valid).auc)
            print(f"  round {r + 1} {k:>14}: median update {1e3 * rounds[k][-1]:7.2f} ms "
                  f"(mean {1e3 * times.mean():7.2f} ms, {len(times)} updates)", flush=True)
    load1 = os.getloadavg()
    med = {k: float(np.median(v)) for k, v in rounds.items()}
    fps = {k: 1.0 / v for k, v in med.items()}
    ratio = {k: fps[k] / fps["opencv_nano"] for k in trackers if k != "opencv_nano"}
    print(f"\nload average after: {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")
    print("| tracker | median update (ms), per round | median (ms) | fps | fps / OpenCV | AUC |")
    print("|---|---|---|---|---|---|")
    for k in trackers:
        print(f"| {k} | {', '.join(f'{1e3 * v:.2f}' for v in rounds[k])} | {1e3 * med[k]:.2f} | "
              f"{fps[k]:.1f} | {ratio.get(k, 1.0):.2f} | {aucs[k]:.3f} |")
    out = {"sequence": a.seq, "frames": len(seq), "rounds": a.rounds, "cv2": cv2.__version__,
           "cv2_threads": cv2.getNumThreads(), "jax": jax.__version__, "cpus": os.cpu_count(),
           "loadavg_before": load0, "loadavg_after": load1,
           "median_update_s_per_round": rounds, "median_update_s": med, "fps": fps,
           "fps_ratio_vs_opencv": ratio, "auc": aucs}
    evaluation.write_json(Path(a.out), out)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
