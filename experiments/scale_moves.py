"""How often the tracker's per-frame size changes go toward the ground truth's size.

    python experiments/scale_moves.py [--matcher xcorr_nano] [--variant single]
        [--weights W ...] [--sequences VALIDATION]

For each weights file (default: the shipped one), the tracker runs each sequence once
(through the result cache that ``internal_comparison.py`` fills, so a variant measured
there is not run again). A *move* is a frame whose box side ``sqrt(w h)`` differs from
the previous frame's by more than 0.1 %; it goes *toward* the ground truth when it brings
the side closer to the ground truth's (frames with an invalid ground truth are skipped).
The scale rule reads the peaks of the 3 scales, so this is the fraction of its choices
that help; 50 % is a coin flip.
"""
import argparse
import sys

from common import DEFAULT_DATA, ROOT, one_line_errors, sequence_paths  # noqa: F401

import numpy as np

from experiments.configs import splits
from experiments.internal_comparison import build, run_variant
from rdt_jax import benchmark
from rdt_jax.cli import add_config_args, config_overrides


def side(boxes: np.ndarray) -> np.ndarray:
    """``sqrt(w h)`` of ``(N, 4)`` xywh boxes."""
    b = np.asarray(boxes, np.float64)
    return np.sqrt(np.clip(b[:, 2], 0, None) * np.clip(b[:, 3], 0, None))


def moves(boxes: np.ndarray, gt: np.ndarray, valid: np.ndarray, tol: float = 1e-3):
    """``(n_moves, n_toward)`` over frames 1..N-1 (see the module's docstring)."""
    s, g = side(boxes), side(gt)
    ok = np.asarray(valid, bool)[1:] & np.isfinite(g[1:]) & np.isfinite(s[1:]) & np.isfinite(s[:-1])
    moved = ok & (np.abs(np.log(np.maximum(s[1:], 1e-9) / np.maximum(s[:-1], 1e-9))) > tol)
    toward = moved & (np.abs(s[1:] - g[1:]) < np.abs(s[:-1] - g[1:]))
    return int(moved.sum()), int(toward.sum())


@one_line_errors
def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--matcher", default="xcorr_nano")
    ap.add_argument("--variant", default="single")
    ap.add_argument("--weights", nargs="*", default=[None], help="matcher weights files")
    ap.add_argument("--data", default=DEFAULT_DATA)
    ap.add_argument("--sequences", nargs="*", default=list(splits.VALIDATION))
    add_config_args(ap)
    ap.add_argument("--cache", default=str(ROOT / "results" / "cache"))
    a = ap.parse_args()
    paths = sequence_paths(a.data, splits.resolve(a.sequences))
    over = config_overrides(a)
    cache = benchmark.ResultCache(a.cache)
    for w in a.weights:
        got = []                    # (moves, toward) per sequence
        res = run_variant(a.matcher, a.variant, paths, cache,
                          tracker=build(a.matcher, a.variant, None, w, **over),
                          each=lambda seq, r: got.append(moves(r.boxes[0], seq.gt, seq.valid)))
        n, k = (int(v) for v in np.sum(got, axis=0)) if got else (0, 0)
        print(f"{w or 'shipped'}: AUC {res['auc']:.3f}; {n} moves, {k} toward the ground truth "
              f"({100.0 * k / max(n, 1):.1f} %)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
