"""Train a matching network: ``python experiments/train_matching.py
--config=experiments/configs/matching.py [--config.matcher=ycnn] [--config.KEY=VALUE ...]
[--workdir=runs/matching-<matcher>] [--export_only] [--export_to=FILE]``.

Starting it again with the same workdir resumes from the latest checkpoint (exactly:
batches and dropout depend on the step only). Ctrl-C / SIGTERM checkpoints and exits 130.
``--export_only`` writes the latest checkpoint's weights (float16 npz) and exits.
"""
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from absl import app, flags  # noqa: E402
from ml_collections import config_flags  # noqa: E402

config_flags.DEFINE_config_file(
    "config", str(ROOT / "experiments/configs/matching.py"), "training config (ConfigDict file)")
flags.DEFINE_string("workdir", None, "run directory (default: runs/matching-<matcher>)")
flags.DEFINE_bool("export_only", False, "export the latest checkpoint's weights and exit")
flags.DEFINE_string("export_to", None, "weights file for --export_only")
FLAGS = flags.FLAGS


def main(argv):
    del argv
    cfg = FLAGS.config
    from rdt_jax import train_matching
    work = Path(FLAGS.workdir or cfg.workdir or ROOT / "runs" / f"matching-{cfg.matcher}")
    if FLAGS.export_only:
        out = train_matching.export_latest(cfg, work, FLAGS.export_to)
        print(out)
        return 0
    res = train_matching.train(cfg, work)
    res.pop("params", None)
    print(json.dumps(res))
    return 130 if res["stopped"] in ("SIGINT", "SIGTERM") else 0


if __name__ == "__main__":
    app.run(lambda argv: sys.exit(main(argv)))
