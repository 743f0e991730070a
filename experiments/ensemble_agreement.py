"""Do independently trained policies agree on *when* to leave the initial template?

    python experiments/ensemble_agreement.py --matcher xcorr_nano [--follow F.npz] M1.npz M2.npz ...

Tracks each validation sequence with the ``--follow`` policy (default: the first member)
and, on every frame of that trajectory where the pool holds two or more templates, asks
each member which template it would take (argmax of its logits on the same maps and
inputs), so all members are judged on the same states. Reports, per member, the fraction
of those frames where it leaves the initial template; for each pair, the Jaccard overlap
of the frames where each leaves it (1: they leave at the same frames, 0: never together);
and the fraction of frames where a majority of the members leaves it. Writes
``OUT/agreement_<matcher>.json``.
"""
import argparse
import itertools
import sys
import warnings
from pathlib import Path

from common import DEFAULT_DATA, ROOT, one_line_errors, sequence_paths, write_json  # noqa: F401

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from experiments.configs import splits  # noqa: E402
from rdt_jax import datasets, policy, weights  # noqa: E402
from rdt_jax.api import Tracker  # noqa: E402
from rdt_jax.errors import InputError  # noqa: E402


def load_member(path, n_extra):
    """``(net, params)`` of a single-policy file whose net reads ``n_extra`` inputs."""
    meta, _, p = weights.load(path)
    if p is None:
        raise InputError(f"weights file {path} holds no policy parameters")
    net = policy.PolicyNet(**meta.get("policy_kwargs", {}))
    if net.members or net.n_extra != n_extra:
        raise InputError(f"{path}: a member must be one policy reading {n_extra} extra inputs "
                         f"(it has members={net.members}, n_extra={net.n_extra})")
    weights.check_like(path, policy.init_policy(jax.random.PRNGKey(0), net), p, "policy")
    return net, jax.tree_util.tree_map(jnp.asarray, p)


def leave_statistics(leave: np.ndarray) -> dict:
    """``leave``: ``(M, F)`` bool, member m leaves the initial template at frame f.
    Per-member rates, pairwise Jaccard overlaps (NaN where neither ever leaves) and the
    majority's rate."""
    m = leave.shape[0]
    jac = {}
    for i, j in itertools.combinations(range(m), 2):
        union = np.logical_or(leave[i], leave[j]).sum()
        jac[f"{i}-{j}"] = float(np.logical_and(leave[i], leave[j]).sum() / union) if union else float("nan")
    rate = leave.mean(1).tolist() if leave.shape[1] else [float("nan")] * m
    return {"frames": int(leave.shape[1]), "leave_rate": rate, "jaccard": jac,
            "majority_leave_rate": float((leave.sum(0) * 2 > m).mean()) if leave.size else float("nan")}


@one_line_errors
def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("members", nargs="+", help="single-policy weights files")
    ap.add_argument("--matcher", required=True)
    ap.add_argument("--follow", default=None, help="policy file whose trajectory is tracked (default: the first member)")
    ap.add_argument("--data", default=DEFAULT_DATA)
    ap.add_argument("--sequences", nargs="*", default=list(splits.VALIDATION))
    ap.add_argument("--interval", type=int, default=50, help="template update interval K")
    ap.add_argument("--out", default=str(ROOT / "reports"))
    a = ap.parse_args()
    paths = sequence_paths(a.data, splits.resolve(a.sequences))
    t = Tracker.from_pretrained(matcher=a.matcher, variant="rdt", policy_weights=a.follow or a.members[0],
                                interval=a.interval)
    members = [load_member(p, t.policy_net.n_extra) for p in a.members]
    fns = [jax.jit(lambda p, m, e, net=net: policy.logits(p, m, net, extra=e)) for net, _ in members]
    per_seq, rows = {}, []
    for path in tqdm(paths, desc="sequences"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            seq = datasets.load_sequence(path)
        t.init(seq.frame(0), seq.gt[0])
        leave = []
        for i in range(1, len(seq)):
            t.update(seq.frame(i))
            v = np.asarray(t.info.valid)
            if v.sum() < 2:
                continue
            picks = [int(np.argmax(np.where(v, np.asarray(f(p, t.info.maps, t.info.extra)), -np.inf)))
                     for f, (_, p) in zip(fns, members)]
            leave.append([k != 0 for k in picks])
        leave = np.asarray(leave, bool).T.reshape(len(members), -1)
        per_seq[path.name] = leave_statistics(leave)
        rows.append(leave)
    total = leave_statistics(np.concatenate(rows, 1))
    res = {"matcher": a.matcher, "members": [Path(p).name for p in a.members],
           "follow": a.follow or a.members[0], "all": total, "per_sequence": per_seq}
    jac = [x for x in total["jaccard"].values() if np.isfinite(x)]
    print(f"{total['frames']} frames with 2+ templates; leave the initial template: "
          + ", ".join(f"{r:.1%}" for r in total["leave_rate"])
          + f"; majority {total['majority_leave_rate']:.1%}; pairwise Jaccard "
          f"{np.mean(jac) if jac else float('nan'):.2f} (mean of {len(jac)} pairs)")
    for name, s in per_seq.items():
        print(f"  {name}: {s['frames']} frames, leave " + ", ".join(f"{r:.0%}" for r in s["leave_rate"])
              + f", majority {s['majority_leave_rate']:.0%}")
    write_json(Path(a.out) / f"agreement_{a.matcher}.json", res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
