"""Average the weights of a training run's snapshots (its tail) into one policy file.

    python experiments/average_policy.py --out runs/policy-X/policy_M_avg.npz \
        runs/policy-X/snapshots/policy_M_ep00048.npz ... runs/policy-X/snapshots/policy_M_ep00096.npz

A uniform average of the parameters (stochastic weight averaging over the snapshots given),
which damps the snapshot-to-snapshot swing of a short REINFORCE run. All files must hold
the same network (``weights.average``).
"""
import argparse
import sys

from common import ROOT  # noqa: F401

from rdt_jax import weights
from rdt_jax.errors import InputError


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("snapshots", nargs="+")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    try:
        out = weights.average(a.snapshots, a.out)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {out} (average of {len(a.snapshots)} files)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
