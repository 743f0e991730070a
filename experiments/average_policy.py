"""Combine policy files into one: the average of their weights, or an ensemble.

    python experiments/average_policy.py --out runs/policy-X/policy_M_avg.npz \
        runs/policy-X/snapshots/policy_M_ep00048.npz ... runs/policy-X/snapshots/policy_M_ep00096.npz
    python experiments/average_policy.py --ensemble --out runs/policy_M_ens.npz \
        runs/policy-M-s0/policy_M.npz runs/policy-M-s1/policy_M.npz ...

Without ``--ensemble``: a uniform average of the parameters (stochastic weight averaging
over the snapshots given), which damps the snapshot-to-snapshot swing of a short
REINFORCE run (``weights.average``). With it: the policies are kept whole and stacked, and
the tracker averages their logits (``weights.stack``, ``PolicyNet(members=M)``); for
independent runs (seeds), whose weights do not average meaningfully. All files must hold
the same network.
"""
import argparse
import sys

from common import ROOT, one_line_errors  # noqa: F401

from rdt_jax import weights
from rdt_jax.errors import InputError


@one_line_errors
def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("snapshots", nargs="+")
    ap.add_argument("--out", required=True)
    ap.add_argument("--ensemble", action="store_true",
                    help="stack the policies into an ensemble instead of averaging their weights")
    a = ap.parse_args()
    try:
        out = (weights.stack if a.ensemble else weights.average)(a.snapshots, a.out)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    what = "ensemble" if a.ensemble else "average"
    print(f"wrote {out} ({what} of {len(a.snapshots)} files)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
