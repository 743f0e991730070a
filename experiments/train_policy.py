"""Train the template-selection policy: ``python experiments/train_policy.py
[--config experiments/configs/policy.py] [--workdir runs/policy-<matcher>] [key=value ...]``.

Starting it again with the same workdir resumes from the latest checkpoint.
"""
import argparse
import json
import os
import sys

from common import DEFAULT_DATA, ROOT, heavy_imports, load_config, one_line_errors  # noqa: E402


@one_line_errors
def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--config", default=str(ROOT / "experiments/configs/policy.py"))
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--data", default=DEFAULT_DATA)
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args()
    cfg = load_config(a.config, a.overrides, want=("lr", "episodes", "batch", "pool_size"))
    with heavy_imports():           # a Ctrl-C during JAX's import: "interrupted", exit 130
        from rdt_jax import train_policy
    work = a.workdir or str(ROOT / "runs" / f"policy-{cfg.matcher}")
    show = sys.stderr.isatty() or os.environ.get("RDT_PROGRESS") == "1"   # a log gets no bar frames
    res = train_policy.train(cfg, work, a.data, progress=show)
    print(json.dumps(res))
    return 130 if res["interrupted"] else 0


if __name__ == "__main__":
    sys.exit(main())
