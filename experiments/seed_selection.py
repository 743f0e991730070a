"""Does a policy's tracking AUC on the training sequences predict its validation AUC?

Each candidate (one training run, e.g. one seed) is given as ``LABEL=TRAIN.json:VAL.json``,
two reports written by ``internal_comparison.py`` for the same policy, one with
``--sequences TRAIN`` and one on the validation sequences. The rule is fixed in advance:
the candidate with the highest training AUC is picked (ties: the first given). The script
prints both AUCs per candidate, the rank correlation between them, the pick and its
validation AUC, beside the mean over candidates:

    python experiments/seed_selection.py --variant rdt \\
        seed2=reports/internal_xcorr_nano_train_seed2.json:reports/internal_xcorr_nano_s2_ep80.json ...
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from common import one_line_errors, report_auc, write_json


def ranks(x) -> np.ndarray:
    """Ranks 1..n of ``x``, ties given their mean rank (SciPy, which JAX requires)."""
    from scipy.stats import rankdata
    return rankdata(np.asarray(x, np.float64))


def spearman(a, b) -> float:
    """Spearman's rank correlation of two equal-length sequences (NaN when either is
    constant or shorter than 2)."""
    ra, rb = ranks(a), ranks(b)
    if len(ra) < 2 or ra.std() == 0 or rb.std() == 0:
        return float("nan")
    return float(np.corrcoef(ra, rb)[0, 1])


def parse_candidate(spec: str):
    from rdt_jax.errors import InputError
    label, sep, rest = spec.partition("=")
    train, sep2, val = rest.partition(":")
    if not (sep and sep2 and label and train and val):
        raise InputError(f"candidate {spec!r}: expected LABEL=TRAIN.json:VAL.json")
    return label, train, val


def report_sequences(path) -> tuple:
    """The sequences an ``internal_comparison.py`` report covers (its ``per_sequence``)."""
    import json
    from rdt_jax.errors import InputError
    try:
        d = json.loads(open(path).read())
        return tuple(sorted(next(iter(d["results"].values()))["per_sequence"]))
    except (OSError, ValueError, KeyError, TypeError, StopIteration, AttributeError):
        raise InputError(f"{path}: no per-sequence AUCs") from None


def select(candidates, variant: str = "rdt") -> dict:
    """``candidates``: ``[(label, train_report, val_report)]``. Returns the table, the
    rank correlation and the pick (highest training AUC). Every training report must cover
    the same sequences, every validation report the same ones, and the two sets must not
    overlap; every AUC must be a number."""
    from rdt_jax.errors import InputError
    rows = [{"label": lab, "train": report_auc(tr, variant), "val": report_auc(va, variant)}
            for lab, tr, va in candidates]
    for k, col in ((1, "training"), (2, "validation")):
        sets = {report_sequences(c[k]) for c in candidates}
        if len(sets) > 1:
            raise InputError(f"the {col} reports cover different sequences: "
                             f"{' / '.join(','.join(s) for s in sorted(sets))}")
    both = set(report_sequences(candidates[0][1])) & set(report_sequences(candidates[0][2]))
    if both:
        raise InputError(f"the training and validation reports share sequences: {', '.join(sorted(both))}")
    bad = [r["label"] for r in rows if not (np.isfinite(r["train"]) and np.isfinite(r["val"]))]
    if bad:
        raise InputError(f"no AUC (NaN) for {', '.join(bad)}")
    tr = [r["train"] for r in rows]
    va = [r["val"] for r in rows]
    pick = rows[int(np.argmax(tr))]
    return {"variant": variant, "rows": rows, "spearman": spearman(tr, va),
            "pick": pick["label"], "pick_val": pick["val"],
            "mean_val": float(np.mean(va)), "best_val": float(np.max(va))}


@one_line_errors
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("candidates", nargs="+", help="LABEL=TRAIN.json:VAL.json")
    ap.add_argument("--variant", default="rdt")
    ap.add_argument("--out", default=None, help="write the result as JSON here")
    a = ap.parse_args(argv)
    res = select([parse_candidate(c) for c in a.candidates], a.variant)
    print("| candidate | training AUC | validation AUC |\n|---|---|---|")
    for r in res["rows"]:
        print(f"| {r['label']} | {r['train']:.3f} | {r['val']:.3f} |")
    print(f"Spearman rank correlation (training vs validation): {res['spearman']:.2f}")
    print(f"pick (highest training AUC): {res['pick']}, validation {res['pick_val']:.3f}; "
          f"mean over candidates {res['mean_val']:.3f}, best {res['best_val']:.3f}")
    if a.out:
        write_json(a.out, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
