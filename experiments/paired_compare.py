"""Is tracker A clearly above tracker B? A paired comparison over the sequences.

Each side is a result file: an ``rdt eval`` summary (``DIR/V/summary.json`` or
``summary_tre.json``) or an ``internal_comparison.py`` report with the variant after a
colon (``reports/internal_xcorr_nano.json:ml``). Both must cover the same sequences.

    python experiments/paired_compare.py outputs/tre_xn/rdt/summary_tre.json \\
        outputs/tre_xn/single/summary_tre.json [--boot 10000] [--margin 0.01]

The overall AUC is the mean of the per-sequence AUCs, each sequence weighing the same (as
``metrics.aggregate`` and the got10k toolkit average them), and the sequences are resampled
with replacement (a paired bootstrap: the sequence is the unit that varies from one
benchmark to another). Prints the difference
A - B, its 95 % bootstrap interval, the share of resamples where A is ahead, and the
sequences where A wins or loses by more than ``--margin``. ``--out F`` writes it as JSON.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Dict, Tuple

import numpy as np

from common import one_line_errors, write_json


def load_side(spec: str) -> Tuple[Dict[str, float], float]:
    """``(auc per sequence, the file's overall AUC)`` of a result spec."""
    from rdt_jax.errors import InputError
    path, _, variant = spec.partition(":") if not Path(spec).is_file() else (spec, "", "")
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no such result file: {path}")
    try:
        d = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: not a JSON result file ({e})")
    try:
        if isinstance(d, dict) and "results" in d:           # internal_comparison report
            if variant not in d["results"]:
                raise InputError(f"{path}: give the variant as {path}:V, one of {sorted(d['results'])}")
            r = d["results"][variant]
            per, overall = {k: float(v) for k, v in r["per_sequence"].items()}, float(r["auc"])
        elif isinstance(d, dict) and isinstance(d.get("sequences"), dict):   # rdt eval summary
            per = {k: float(v["auc"]) for k, v in d["sequences"].items()}
            overall = float(d["auc"])
        else:
            raise InputError(f"{path}: neither an rdt eval summary nor an internal_comparison report")
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        if isinstance(e, InputError):
            raise
        raise InputError(f"{path}: no AUC per sequence ({type(e).__name__}: {e})") from None
    per = {k: v for k, v in per.items() if np.isfinite(v)}      # a sequence with nothing scored
    if not per:
        raise InputError(f"{path}: no sequence with a score")
    return per, overall


def paired(a: Dict[str, float], b: Dict[str, float], boot: int = 10000, seed: int = 0,
           margin: float = 0.01) -> dict:
    """The paired comparison of two ``{sequence: AUC}`` tables over the same sequences:
    means, A - B, its 95 % bootstrap interval and ``p_ahead`` (share of resamples with
    A - B > 0), and the sequences A wins / loses by more than ``margin``."""
    names = sorted(a)
    A = np.array([a[n] for n in names]); B = np.array([b[n] for n in names])
    d = A - B
    rng = np.random.default_rng(seed)
    diffs = d[rng.integers(0, len(names), size=(boot, len(names)))].mean(1)
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    return {"a": float(A.mean()), "b": float(B.mean()), "diff": float(d.mean()),
            "ci95": [float(lo), float(hi)], "p_ahead": float((diffs > 0).mean()),
            "wins": [n for n, x in zip(names, d) if x > margin],
            "losses": [n for n, x in zip(names, d) if x < -margin],
            "per_sequence": {n: float(x) for n, x in zip(names, d)}, "sequences": len(names)}


@one_line_errors
def main(argv=None):
    from rdt_jax.errors import InputError
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a"); ap.add_argument("b")
    ap.add_argument("--boot", type=int, default=10000)
    ap.add_argument("--margin", type=float, default=0.01)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    (a, fa), (b, fb) = load_side(args.a), load_side(args.b)
    if sorted(a) != sorted(b):
        raise InputError(f"the two files cover different sequences: {sorted(set(a) ^ set(b))}")
    if args.boot < 1:
        raise InputError("--boot must be at least 1")
    r = paired(a, b, args.boot, args.seed, args.margin)
    for name, f, side in (("A", fa, "a"), ("B", fb, "b")):
        if abs(f - r[side]) > 1e-3:
            print(f"note: {name}'s overall AUC recomputed as {r[side]:.4f}, the file says {f:.4f}",
                  file=sys.stderr)
    print(f"A {r['a']:.3f}  B {r['b']:.3f}  A - B {r['diff']:+.3f}  "
          f"95 % interval [{r['ci95'][0]:+.3f}, {r['ci95'][1]:+.3f}] over {r['sequences']} sequences; "
          f"A ahead in {100 * r['p_ahead']:.1f} % of resamples")
    print(f"A wins by > {args.margin}: {', '.join(r['wins']) or 'none'}; "
          f"loses by > {args.margin}: {', '.join(r['losses']) or 'none'}")
    if args.out:
        write_json(args.out, {"a": args.a, "b": args.b, **r})
    return 0


if __name__ == "__main__":
    sys.exit(main())
