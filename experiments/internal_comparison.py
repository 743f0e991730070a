"""The paper's internal comparison (its Table 3 / Figure 4) on the validation sequences.

    python experiments/internal_comparison.py --matcher ncc [--variants rdt ml rand single oracle]
        [--policy-weights runs/policy-ncc/policy_ncc.npz] [--interval 50] [--out reports]

Each (matcher, variant, fingerprint, sequence) result is cached under results/cache
(``--cache DIR``; ``benchmark.ResultCache``), so a rerun only computes what changed
(``--force`` recomputes). Every variant's tracker is built (its weights and policy files
read) before any is run. Writes ``OUT/internal_<matcher>.json``
and a markdown table; ``oracle`` reads the ground truth (the headroom of selection).
"""
import argparse
import math
import sys
import time
import warnings
from pathlib import Path

from common import DEFAULT_DATA, ROOT, one_line_errors, sequence_paths, write_json  # noqa: F401

import numpy as np

from experiments.configs import splits
from rdt_jax import benchmark, datasets, metrics
from rdt_jax.api import Tracker
from rdt_jax.cli import add_config_args, config_overrides
from rdt_jax.errors import InputError


def _fmt(v, digits: int) -> str:
    """A table cell: ``n/a`` for a score with nothing to score (NaN)."""
    return f"{v:.{digits}f}" if math.isfinite(v) else "n/a"


def build(matcher, variant, policy_weights=None, weights=None, **over) -> Tracker:
    return Tracker.from_pretrained(matcher=matcher, variant=variant, policy_weights=policy_weights,
                                   weights=weights, **over)


def run_variant(matcher, variant, seq_paths, cache, force=False, policy_weights=None, weights=None,
                tracker=None, each=None, **over):
    """The variant's scores over ``seq_paths`` (cached per sequence); ``each(seq, result)``
    is called with every sequence's ``SeqResult`` when given."""
    t = tracker or build(matcher, variant, policy_weights, weights, **over)
    key = t.fingerprint()              # config, weights and policy: what decides the boxes
    name = f"{matcher}-{variant}-{key}"
    scores, per, fps = [], {}, []
    for p in seq_paths:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            seq = datasets.load_sequence(p)
        r, _ = benchmark.cached_run(cache, lambda: t, seq, "ope", name, key, force,
                                    use_gt=variant == "oracle")
        if each is not None:
            each(seq, r)
        sc = r.score(seq)
        scores.append(sc)
        per[seq.name] = round(float(sc.auc), 4)
        fps.append(benchmark.fps_of([r]))
    agg = metrics.aggregate(scores)
    return {"auc": float(agg["auc"]), "precision20": float(agg["precision20"]),
            "fps": float(np.median(fps)), "per_sequence": per, "description": t.description,
            "fingerprint": key, "config": t.config.to_dict(), "seed": t.seed}


@one_line_errors
def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--matcher", required=True)
    ap.add_argument("--variants", nargs="+", default=["rdt", "ml", "rand", "single", "oracle"])
    ap.add_argument("--data", default=DEFAULT_DATA)
    ap.add_argument("--sequences", nargs="*", default=list(splits.VALIDATION),
                    help="names, or TRAIN / VALIDATION / ALL (experiments/configs/splits.py)")
    ap.add_argument("--policy-weights", default=None)
    ap.add_argument("--weights", default=None, help="matcher weights file (default: the shipped one)")
    add_config_args(ap)
    ap.add_argument("--out", default=str(ROOT / "reports"))
    ap.add_argument("--tag", default="")
    ap.add_argument("--force", action="store_true")
    ap.add_argument("--cache", default=str(ROOT / "results" / "cache"),
                    help="result cache folder (default: results/cache)")
    a = ap.parse_args()
    a.sequences = splits.resolve(a.sequences)
    paths = sequence_paths(a.data, a.sequences)
    over = config_overrides(a)
    res, trackers = {}, {}
    for v in dict.fromkeys(a.variants):     # every file and option checked before any run
        try:
            trackers[v] = build(a.matcher, v, a.policy_weights, a.weights, **over)
        except (InputError, ValueError) as e:     # a missing weights file, an unknown matcher
            raise InputError(str(e)) from None
    cache = benchmark.ResultCache(a.cache)
    for v, t in trackers.items():
        t0 = time.time()
        res[v] = run_variant(a.matcher, v, paths, cache, a.force, tracker=t)
        print(f"{a.matcher:>10} {v:>7}: AUC {_fmt(res[v]['auc'], 3)}  P@20 {_fmt(res[v]['precision20'], 3)}  "
              f"fps {res[v]['fps']:.1f}  ({time.time() - t0:.0f} s)", flush=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    name = f"internal_{a.matcher}{('_' + a.tag) if a.tag else ''}"
    interval = next(iter(trackers.values())).config.interval      # the trackers' own K
    write_json(out / f"{name}.json", {"matcher": a.matcher, "sequences": a.sequences,
                                      "interval": interval, "protocol": "ope", "results": res})
    lines = ["| variant | AUC | P@20 | fps |", "|---|---|---|---|"]
    lines += [f"| {v} | {_fmt(r['auc'], 3)} | {_fmt(r['precision20'], 3)} | {_fmt(r['fps'], 1)} |"
              for v, r in res.items()]
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
