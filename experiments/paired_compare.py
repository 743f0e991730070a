"""Is tracker A clearly above tracker B? A paired comparison over the sequences.

Each side is a result file: an ``rdt eval`` summary (``DIR/V/summary.json`` or
``summary_tre.json``) or an ``internal_comparison.py`` report with the variant after a
colon (``reports/internal_xcorr_nano.json:ml``). Both must cover the same sequences.

    python experiments/paired_compare.py outputs/tre_xn/rdt/summary_tre.json \\
        outputs/tre_xn/single/summary_tre.json [--boot 10000] [--margin 0.01]

The overall AUC is the mean of the per-sequence AUCs, each sequence weighing the same (as
``metrics.aggregate`` and the got10k toolkit average them), and the sequences are resampled
with replacement (a paired bootstrap: the sequence is the unit that varies from one
benchmark to another). Prints the difference A - B with two 95 % intervals: Student's t
over the per-sequence differences (the main one) and the percentile bootstrap (which, over
as few as 8 sequences, is about a quarter narrower than it should be: it covered the true
difference 88 % of the time in a synthetic check, the t interval 95 %); the two-sided
p-value of an exact sign-flip test (every one of the 2**n sign patterns of the differences;
n <= 20, else 100,000 random ones); the share of resamples where A is ahead, and the
sequences where A wins or loses by more than ``--margin``. Both files must be of one
protocol (an ``internal_comparison.py`` report is one-pass). ``--out F`` writes it as JSON.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Dict, Tuple

import numpy as np

from common import one_line_errors, write_json


def load_side(spec: str) -> Tuple[Dict[str, float], float, str]:
    """``(auc per sequence, the file's overall AUC, its protocol)`` of a result spec; a
    sequence with no score, or one the file lists as failed, is left out with a note."""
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
            protocol = "ope"                                   # its runs are one-pass
        elif isinstance(d, dict) and isinstance(d.get("sequences"), dict):   # rdt eval summary
            score = lambda v: float("nan") if v is None else float(v)   # null: nothing scored
            per = {k: score(v["auc"]) for k, v in d["sequences"].items()}
            overall = score(d["auc"])
            protocol = str(d.get("protocol") or ("tre" if p.name == "summary_tre.json" else
                                                 "sre" if p.name == "summary_sre.json" else "ope"))
        else:
            raise InputError(f"{path}: neither an rdt eval summary nor an internal_comparison report")
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        if isinstance(e, InputError):
            raise
        raise InputError(f"{path}: no AUC per sequence ({type(e).__name__}: {e})") from None
    unscored = sorted(k for k, v in per.items() if not np.isfinite(v))
    failed = sorted(d.get("failed") or []) if isinstance(d, dict) and "sequences" in d else []
    if unscored or failed:
        print(f"note: {path} leaves out {', '.join(unscored + failed)} (no score"
              f"{'; failed' if failed else ''})", file=sys.stderr)
    per = {k: v for k, v in per.items() if np.isfinite(v)}      # a sequence with nothing scored
    if not per:
        raise InputError(f"{path}: no sequence with a score")
    return per, overall, protocol


def sign_flip_p(d: np.ndarray, exact_max: int = 20, draws: int = 100_000, seed: int = 0) -> float:
    """Two-sided p-value of the paired sign-flip (permutation) test of mean(d) = 0: the
    share of sign patterns of ``d`` whose mean is at least as far from 0 as the observed."""
    d = np.asarray(d, np.float64)
    n = len(d)
    if n <= exact_max:
        signs = 1 - 2 * ((np.arange(2 ** n)[:, None] >> np.arange(n)[None, :]) & 1)
    else:
        signs = np.random.default_rng(seed).choice([-1, 1], size=(draws, n))
    means = np.abs((signs * d[None, :]).mean(1))
    return float(np.mean(means >= abs(d.mean()) - 1e-12))


def t_interval(d: np.ndarray, level: float = 0.95) -> Tuple[float, float]:
    """Student's t interval of mean(d) (n - 1 degrees of freedom); a point for n = 1."""
    from scipy import stats
    d = np.asarray(d, np.float64)
    if len(d) < 2:
        return float(d.mean()), float(d.mean())
    half = stats.t.ppf(0.5 + level / 2, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d))
    return float(d.mean() - half), float(d.mean() + half)


def paired(a: Dict[str, float], b: Dict[str, float], boot: int = 10000, seed: int = 0,
           margin: float = 0.01) -> dict:
    """The paired comparison of two ``{sequence: AUC}`` tables over the same sequences:
    means, A - B, its 95 % t interval (``ci95``) and bootstrap interval (``ci95_bootstrap``),
    the sign-flip test's ``p_sign_flip``, ``p_ahead`` (share of resamples with A - B > 0),
    and the sequences A wins / loses by more than ``margin``."""
    names = sorted(a)
    A = np.array([a[n] for n in names]); B = np.array([b[n] for n in names])
    d = A - B
    rng = np.random.default_rng(seed)
    diffs = d[rng.integers(0, len(names), size=(boot, len(names)))].mean(1)
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    return {"a": float(A.mean()), "b": float(B.mean()), "diff": float(d.mean()),
            "ci95": list(t_interval(d)), "ci95_bootstrap": [float(lo), float(hi)],
            "p_sign_flip": sign_flip_p(d), "p_ahead": float((diffs > 0).mean()),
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
    (a, fa, pa), (b, fb, pb) = load_side(args.a), load_side(args.b)
    if pa != pb:
        raise InputError(f"A is a {pa.upper()} result and B a {pb.upper()} one: compare files of one "
                         f"protocol (an internal_comparison report is one-pass)")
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
          f"95 % interval (t) [{r['ci95'][0]:+.3f}, {r['ci95'][1]:+.3f}], bootstrap "
          f"[{r['ci95_bootstrap'][0]:+.3f}, {r['ci95_bootstrap'][1]:+.3f}] over {r['sequences']} "
          f"sequences; sign-flip p = {r['p_sign_flip']:.3f}; A ahead in {100 * r['p_ahead']:.1f} % of resamples")
    print(f"A wins by > {args.margin}: {', '.join(r['wins']) or 'none'}; "
          f"loses by > {args.margin}: {', '.join(r['losses']) or 'none'}")
    if args.out:
        write_json(args.out, {"a": args.a, "b": args.b, **r})
    return 0


if __name__ == "__main__":
    sys.exit(main())
