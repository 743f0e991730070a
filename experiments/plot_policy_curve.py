"""Figure: policy runs' training curves and their snapshots' validation AUC.

    python experiments/plot_policy_curve.py --run runs/policy-nanotrack-long [RUN2 ...] \\
        --reports 'reports/internal_nanotrack_long_ep*.json' [GLOB2 ...] \\
        [--baseline reports/internal_nanotrack.json] [--out FILE.png]

One ``--reports`` glob per run, in the same order. Top: the success rate of each run's
training episodes (``RUN/log.jsonl``), a running mean over 10 updates. Bottom: the
validation AUC of ``rdt`` for each report matched by the run's glob (one per snapshot,
made by ``internal_comparison.py --tag ..._epN``), against the episodes of its snapshot
(the ``_epN`` of its name), with ``ml``, ``single`` and ``oracle`` of ``--baseline``
(when given) as horizontal lines.
"""
import argparse
import glob
import json
import re
import sys
from pathlib import Path

from common import one_line_errors, report_auc

import numpy as np

from rdt_jax.errors import InputError

BASELINES = ("ml", "single", "oracle")


def training_curve(log_path) -> tuple[np.ndarray, np.ndarray]:
    """``(episodes, success_rate)`` per logged update of a ``train_policy`` ``log.jsonl``."""
    path = Path(log_path)
    if not path.is_file():
        raise InputError(f"no training log at {path}")
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    rows = [r for r in rows if "episodes" in r and "success_rate" in r]
    return (np.array([r["episodes"] for r in rows], float),
            np.array([r["success_rate"] for r in rows], float))


def snapshot_aucs(pattern: str, variant: str = "rdt") -> tuple[np.ndarray, np.ndarray]:
    """``(episodes, auc)`` sorted by episodes, one per report file matching ``pattern``
    whose name ends in ``_ep<N>.json``."""
    pts = []
    for f in glob.glob(pattern):
        m = re.search(r"_ep(\d+)\.json$", f)
        if m:
            pts.append((int(m.group(1)), report_auc(f, variant)))
    if not pts:
        raise InputError(f"no report matches {pattern} (names must end in _ep<N>.json)")
    pts.sort()
    return np.array([p[0] for p in pts], float), np.array([p[1] for p in pts], float)


def running_mean(x: np.ndarray, n: int) -> np.ndarray:
    """Mean of the last ``n`` values at each position (fewer at the start)."""
    c = np.cumsum(np.insert(np.asarray(x, float), 0, 0.0))
    i = np.arange(1, len(x) + 1)
    lo = np.maximum(i - n, 0)
    return (c[i] - c[lo]) / (i - lo)


@one_line_errors
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", nargs="+", required=True, help="train_policy workdirs (each holds log.jsonl)")
    ap.add_argument("--reports", nargs="+", required=True,
                    help="one glob of internal_comparison reports (*_ep<N>.json) per run")
    ap.add_argument("--baseline", default=None, help="an internal_comparison report with ml, single, oracle")
    ap.add_argument("--out", default=None, help="PNG path (default: FIRST_RUN/curve.png)")
    a = ap.parse_args(argv)
    if len(a.run) != len(a.reports):
        raise InputError(f"{len(a.run)} runs but {len(a.reports)} --reports globs: give one glob per run")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = [(Path(r).name, training_curve(Path(r) / "log.jsonl"), snapshot_aucs(g))
              for r, g in zip(a.run, a.reports)]
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for k, (name, (ep, succ), (snap_ep, auc)) in enumerate(curves):
        ax[0].plot(ep, running_mean(succ, 10), color=f"C{k}", label=name)
        ax[1].plot(snap_ep, auc, "o-", color=f"C{k}", label=f"rdt, {name}")
    ax[0].set_ylabel("training success rate\n(mean of 10 updates)")
    ax[0].legend(fontsize=8)
    if a.baseline:
        if not Path(a.baseline).is_file():
            raise InputError(f"no report {a.baseline}")
        res = json.loads(Path(a.baseline).read_text())["results"]
        for k, (name, style) in enumerate(zip(BASELINES, ("--", "-", ":"))):
            if name in res:
                ax[1].axhline(res[name]["auc"], ls=style, color=f"C{k + 5}", label=f"{name} {res[name]['auc']:.3f}")
    ax[1].set_xlabel("training episodes")
    ax[1].set_ylabel("validation AUC (one-pass)")
    ax[1].legend(fontsize=8)
    for x in ax:
        x.grid(alpha=0.3)
    fig.suptitle("policy training and validation")
    fig.tight_layout()
    out = Path(a.out or Path(a.run[0]) / "curve.png")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")
    for name, _, (snap_ep, auc) in curves:
        for e, v in zip(snap_ep, auc):
            print(f"  {name} {int(e):6d} episodes: rdt {v:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
