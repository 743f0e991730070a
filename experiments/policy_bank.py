"""Offline state bank for the per-frame IoU objective (``rdt_jax.policy_bank``).

  python experiments/policy_bank.py collect --workdir runs/bank-M --rollouts 20 [--behaviour W] [key=value ...]
  python experiments/policy_bank.py fit --bank runs/bank-M [runs/bank-M2 ...] --out W.npz
         [--steps 3000] [--lr 3e-3] [--optimizer adagrad|adam] [--holdout A,B,...] [key=value ...]

``collect`` uses the policy config (experiments/configs/policy.py) and its overrides
(matcher, policy_extra, policy_softmax, template_mix, ...), so the bank's states are those
the online trainer would see; a rerun resumes at the first missing chunk. ``fit`` trains a
fresh policy of the config's options on the bank and writes a policy weights file (the
format ``--policy-weights`` reads): with ``--holdout`` (training sequences held out), the
parameters with the best held-out choice IoU, or the last with ``--select last``.
"""
import argparse
import json
import sys
from pathlib import Path

from common import DEFAULT_DATA, ROOT, load_config, one_line_errors  # noqa: E402


@one_line_errors
def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("command", choices=("collect", "fit"))
    ap.add_argument("--config", default=str(ROOT / "experiments/configs/policy.py"))
    ap.add_argument("--workdir", help="collect: the bank's folder")
    ap.add_argument("--rollouts", type=int, default=20, help="collect: chunks of cfg.batch episodes")
    ap.add_argument("--behaviour", default=None, help="collect: policy weights to act with")
    ap.add_argument("--bank", nargs="+", help="fit: bank folders")
    ap.add_argument("--out", help="fit: policy weights file to write")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--holdout", default="", help="fit: training sequences to hold out, comma-separated")
    ap.add_argument("--optimizer", choices=("adagrad", "adam"), default="adagrad")
    ap.add_argument("--select", choices=("best", "last"), default="best",
                    help="fit: write the parameters with the best held-out choice IoU, or the last")
    ap.add_argument("--data", default=DEFAULT_DATA)
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_intermixed_args()
    cfg = load_config(a.config, a.overrides)
    from rdt_jax import policy_bank
    from rdt_jax.errors import InputError
    if a.command == "collect":
        if not a.workdir:
            raise InputError("collect needs --workdir")
        print(json.dumps(policy_bank.collect(cfg, a.workdir, a.data, a.rollouts, a.behaviour)))
        return 0
    if not (a.bank and a.out):
        raise InputError("fit needs --bank and --out")
    try:
        bank = policy_bank.load(a.bank)
    except (FileNotFoundError, ValueError) as e:
        raise InputError(str(e))
    holdout = [h for h in a.holdout.split(",") if h]
    unknown = sorted(set(holdout) - set(bank.seq))
    if unknown:
        raise InputError(f"--holdout names sequences the bank does not hold: {', '.join(unknown)}")
    for d in a.bank:          # the bank's matcher is the policy's
        meta = Path(d) / "bank.json"
        got = json.loads(meta.read_text())["config"]["matcher"] if meta.is_file() else cfg.matcher
        if got != cfg.matcher:
            raise InputError(f"{d} was collected with matcher={got}; this fit has matcher={cfg.matcher}")
    from rdt_jax import train_policy
    net = train_policy.policy_net(cfg)
    print(f"{len(bank)} decisions from {len(set(bank.seq))} sequences")
    try:
        res = policy_bank.fit(bank, net, a.steps, a.lr, a.batch, cfg.seed, holdout,
                              optimizer=a.optimizer)
    except ValueError as e:
        raise InputError(str(e))
    for rec in res["log"]:
        print(json.dumps(rec))
    print("baselines train", json.dumps(res["baselines_train"]))
    print("baselines holdout", json.dumps(res["baselines_holdout"]))
    import jax

    from rdt_jax import weights
    step = res["best_step"] if a.select == "best" else a.steps
    weights.save(Path(a.out), cfg.matcher, {}, None, policy_params=jax.device_get(res[a.select]),
                 kind="policy", policy_kwargs=train_policy.policy_kwargs(net),
                 bank=[str(b) for b in a.bank], bank_decisions=len(bank), steps=step,
                 holdout=holdout, optimizer=a.optimizer, lr=a.lr, config=json.loads(cfg.to_json()))
    print(f"wrote {a.out} (step {step})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
