"""Figure: per-frame chosen template, its policy score and the IoU, for one sequence.

    python experiments/plot_choices.py --matcher ncc --seq Woman [--policy-weights W] [--out reports]
"""
import argparse
import sys
from pathlib import Path

from common import DEFAULT_DATA, ROOT, one_line_errors  # noqa: F401

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rdt_jax import datasets, metrics  # noqa: E402
from rdt_jax.api import Tracker  # noqa: E402


@one_line_errors
def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--matcher", default="ncc")
    ap.add_argument("--seq", default="Woman")
    ap.add_argument("--data", default=DEFAULT_DATA)
    ap.add_argument("--policy-weights", default=None)
    ap.add_argument("--out", default=str(ROOT / "reports"))
    a = ap.parse_args()
    seq = datasets.load_sequence(Path(a.data) / a.seq)
    runs = {}
    for variant in ("rdt", "ml"):
        t = Tracker.from_pretrained(matcher=a.matcher, variant=variant, policy_weights=a.policy_weights)
        t.init(seq.frame(0), seq.gt[0])
        boxes, chosen, score, ages = [seq.gt[0]], [0], [np.nan], [0]
        pairs = []   # (pi, IoU of that template's box with GT) for every valid template
        choice = []  # frames with two or more templates: (initial chosen, top-pi has the best IoU, 1 / n)
        for i in range(1, len(seq)):
            boxes.append(t.update(seq.frame(i)))
            c = int(t.info.chosen)
            chosen.append(c)
            score.append(float(t.info.probs[c]))
            if seq.valid[i]:
                from rdt_jax.tracker import cxcywh_to_xywh
                tb = np.asarray(cxcywh_to_xywh(t.info.boxes))
                ious = metrics.iou(tb, np.repeat(seq.gt[i][None], len(tb), 0))
                v = np.asarray(t.info.valid)
                if v.sum() > 1:
                    pairs += [(float(t.info.probs[k]), float(ious[k]), k == c, k == 0) for k in np.where(v)[0]]
                    idx = np.where(v)[0]
                    top = idx[np.argmax(np.asarray(t.info.probs)[idx])]
                    choice.append((c == 0, ious[top] >= ious[idx].max() - 1e-9, 1.0 / len(idx)))
        sc = metrics.evaluate_sequence(np.asarray(boxes), seq.gt, seq.valid)
        runs[variant] = (np.asarray(chosen), np.asarray(score), sc)
        ch = np.asarray(chosen[1:])
        pr = np.asarray(pairs) if pairs else np.zeros((0, 4))
        corr = np.corrcoef(pr[:, 0], pr[:, 1])[0, 1] if len(pr) > 2 else float("nan")
        cf = np.asarray(choice, np.float64).reshape(-1, 3)
        print(f"{variant}: AUC {sc.auc:.3f}; initial template chosen in {np.mean(ch == 0):.1%} of frames, "
              f"{np.mean(cf[:, 0]) if len(cf) else float('nan'):.1%} of the {len(cf)} with a choice; "
              f"there, the highest-pi template has the best IoU in "
              f"{np.mean(cf[:, 1]) if len(cf) else float('nan'):.1%} (a random pick: "
              f"{np.mean(cf[:, 2]) if len(cf) else float('nan'):.1%}); pooled corr(pi, IoU of the "
              f"template's box) over {len(pr)} template-frames = {corr:.3f}")
    fig, ax = plt.subplots(3, 1, figsize=(10, 6.5), sharex=True)
    for variant, (chosen, score, sc) in runs.items():
        ax[0].step(np.arange(len(chosen)), chosen, where="post", label=f"{variant}")
        ax[1].plot(score, label=f"{variant}: pi of the chosen template")
        ax[2].plot(np.nan_to_num(sc.ious), label=f"{variant} (AUC {sc.auc:.3f})")
    ax[0].set_ylabel("template slot")
    ax[0].set_yticks(range(4))
    ax[1].set_ylabel("pi(chosen)")
    ax[2].set_ylabel("IoU with GT")
    ax[2].set_xlabel("frame")
    for x in ax:
        x.legend(loc="upper right", fontsize=8)
        x.grid(alpha=0.3)
    fig.suptitle(f"{a.seq} ({a.matcher}): template chosen each frame; slot 0 = initial template")
    fig.tight_layout()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    p = out / f"choices_{a.matcher}_{a.seq}.png"
    fig.savefig(p, dpi=110)
    print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
