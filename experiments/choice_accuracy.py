"""How well does each selection rule pick the template whose box is best?

    python experiments/choice_accuracy.py --matcher ncc [--policy-weights W ...] [--sequences ...]

Runs ``rdt`` with each policy on the validation sequences and, on the frames of that
trajectory, asks every rule which template it would take: the policy (``rdt``: highest
score), ``ml`` (highest map peak) and ``single`` (the initial template). All rules are
judged on the same states. A frame is *decisive* when the pool holds two or more
templates whose boxes' IoU with the ground truth differ by more than ``--margin``; on
those frames the script reports how often each rule takes the best template and the mean
IoU it gives up against the best (regret). Writes ``OUT/choices_<matcher>.json``.
"""
import argparse
import sys
import warnings
from pathlib import Path

from common import DEFAULT_DATA, ROOT, one_line_errors, sequence_paths, write_json  # noqa: F401

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from experiments.configs import splits  # noqa: E402
from rdt_jax import datasets, metrics  # noqa: E402
from rdt_jax.api import Tracker  # noqa: E402


def iou_cxcywh(boxes, g):
    """IoU of ``(N, 4)`` centre-form boxes with one ``(x, y, w, h)`` box."""
    b = np.asarray(boxes, np.float64)
    xywh = np.concatenate([b[:, :2] - b[:, 2:] / 2, b[:, 2:]], 1)
    return metrics.iou(xywh, np.broadcast_to(np.asarray(g, np.float64), xywh.shape))


def judge(matcher, policy_weights, paths, margin):
    t = Tracker.from_pretrained(matcher=matcher, variant="rdt", policy_weights=policy_weights)
    rules = {"rdt": [], "ml": [], "single": []}
    regret = {k: [] for k in rules}
    frames = 0
    for p in tqdm(paths, desc=Path(policy_weights or "shipped").stem, leave=False):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            seq = datasets.load_sequence(p)
        t.init(seq.frame(0), seq.gt[0])
        for i in range(1, len(seq)):
            t.update(seq.frame(i))
            if not seq.valid[i]:
                continue
            info = t.info
            v = np.asarray(info.valid)
            if v.sum() < 2:
                continue
            iou = np.where(v, iou_cxcywh(np.asarray(info.boxes), seq.gt[i]), -1.0)
            best = iou.max()
            if best - iou[v].min() <= margin:
                continue
            frames += 1
            pick = {"rdt": int(np.argmax(np.where(v, np.asarray(info.scores), -np.inf))),
                    "ml": int(np.argmax(np.where(v, np.asarray(info.peaks), -np.inf))),
                    "single": 0}
            for k, a in pick.items():
                rules[k].append(iou[a] >= best - 1e-6)
                regret[k].append(best - iou[a])
    return {"decisive_frames": frames,
            **{f"{k}_best": float(np.mean(rules[k])) if frames else float("nan") for k in rules},
            **{f"{k}_regret": float(np.mean(regret[k])) if frames else float("nan") for k in rules}}


@one_line_errors
def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--matcher", required=True)
    ap.add_argument("--policy-weights", nargs="*", default=[None],
                    help="policy files (default: the shipped policy)")
    ap.add_argument("--data", default=DEFAULT_DATA)
    ap.add_argument("--sequences", nargs="*", default=list(splits.VALIDATION))
    ap.add_argument("--margin", type=float, default=0.1)
    ap.add_argument("--out", default=str(ROOT / "reports"))
    a = ap.parse_args()
    paths = sequence_paths(a.data, splits.resolve(a.sequences))
    res = {}
    for w in a.policy_weights:
        r = judge(a.matcher, w, paths, a.margin)
        res[w or "shipped"] = r
        print(f"{w or 'shipped'}: {r['decisive_frames']} decisive frames; best template taken by "
              f"rdt {r['rdt_best']:.1%}, ml {r['ml_best']:.1%}, single {r['single_best']:.1%}; "
              f"IoU regret rdt {r['rdt_regret']:.3f}, ml {r['ml_regret']:.3f}, "
              f"single {r['single_regret']:.3f}", flush=True)
    write_json(Path(a.out) / f"choices_{a.matcher}.json", res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
