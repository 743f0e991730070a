"""Does a synthetic appearance change make the initial template stale?

    python experiments/drift_headroom.py [--matcher nanotrack] [--sequences Bird1 Car1 ...]
        [--drift colour|rotation] [--strength 0.5] [--frames 200] [--seed 0]
        [--out reports/drift_headroom_<matcher>_<drift><strength>.json]

Letterboxes the first ``--frames`` frames of each sequence onto the policy training canvas,
applies a drift that changes smoothly over the frames (``--strength 0``: none), and tracks
them with ``single``, ``ml`` and the ground-truth ``oracle``. The score is the mean IoU per
frame. ``oracle - single`` is the per-frame headroom of template choice; a drift that
makes newer templates worth reading raises it, and raises ``ml`` against ``single``.

- ``colour``: ``train_policy.drift_frames``, the option policy training takes as
  ``appearance_drift`` (a whole-frame colour transform and blur whose parameters change
  between random knots every 40 frames).
- ``rotation``: ``train_policy.rotate_frames`` (``drift_kind="rotation"`` in policy
  training): each frame rotated about its target's centre by an angle that changes between
  random knots every 40 frames, up to ``45 * strength`` degrees. The centre, and so the
  ground-truth box, is unchanged (the box is not re-fitted to the rotated target).

Defaults: six training sequences, so that nothing here is chosen on validation.
"""
import argparse
import sys
from pathlib import Path

from common import DEFAULT_DATA, ROOT, load_quietly, one_line_errors, sequence_paths, write_json

import numpy as np

from rdt_jax import metrics
from rdt_jax.api import Tracker
from rdt_jax.train_policy import DRIFT_KINDS, drift_canvas, letterbox

SEQUENCES = ("Bird1", "Car1", "Dog", "Toy", "Suv", "Human3")
VARIANTS = ("single", "ml", "oracle")


def mean_ious(matcher: str, frames: np.ndarray, gt: np.ndarray) -> dict:
    """Mean IoU per frame (frames with ground truth) of each of ``VARIANTS``."""
    ok = np.all(np.isfinite(gt), 1)
    out = {}
    for v in VARIANTS:
        boxes = Tracker(matcher=matcher, variant=v).track(list(frames), gt[0],
                                                           gt=gt if v == "oracle" else None)
        out[v] = float(np.mean(metrics.iou(boxes[ok], gt[ok])))
    return out


@one_line_errors
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--matcher", default="nanotrack")
    ap.add_argument("--data", default=DEFAULT_DATA)
    ap.add_argument("--sequences", nargs="*", default=list(SEQUENCES))
    ap.add_argument("--drift", choices=DRIFT_KINDS, default="colour")
    ap.add_argument("--strength", type=float, default=0.5)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    if a.strength < 0 or a.frames < 2:
        ap.error("--strength must be >= 0 and --frames >= 2")
    rows = {}
    for path in sequence_paths(a.data, a.sequences):
        c = letterbox(load_quietly(path), max_frames=a.frames + 1)
        rows[path.name] = mean_ious(a.matcher, drift_canvas(np.random.RandomState(a.seed), c, a.drift,
                                                            a.strength), c.gt)
        print(path.name, " ".join(f"{v} {rows[path.name][v]:.3f}" for v in VARIANTS), flush=True)
    mean = {v: float(np.mean([r[v] for r in rows.values()])) for v in VARIANTS}
    print(f"mean ({a.drift} {a.strength:g}): " + " ".join(f"{v} {mean[v]:.3f}" for v in VARIANTS)
          + f"  oracle - single {mean['oracle'] - mean['single']:+.3f}  ml - single {mean['ml'] - mean['single']:+.3f}")
    out = a.out or ROOT / "reports" / f"drift_headroom_{a.matcher}_{a.drift}{a.strength:g}.json"
    write_json(out, {"matcher": a.matcher, "drift": a.drift, "strength": a.strength,
                     "frames": a.frames, "seed": a.seed, "mean": mean, "per_sequence": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
