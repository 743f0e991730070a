"""Train a matching network: ``python experiments/train_matching.py
--config=experiments/configs/matching.py [--config.matcher=ycnn] [--config.KEY=VALUE ...]
[--workdir=runs/matching-<matcher>] [--export_only [--export_to=FILE]] [--ship [--force]]``.

Starting it again with the same workdir resumes from the latest checkpoint (exactly:
batches and dropout depend on the step only), with the run's own settings (others, but for
its length and bookkeeping, are refused). Ctrl-C / SIGTERM checkpoints and exits 130 (a
second one stops at once, from the last step); a bad setting is one ``error:`` line, exit 2.
``--export_only`` writes the latest checkpoint's weights (float16 npz) and exits;
``--ship`` copies the best-validation weights into ``rdt_jax/weights/`` if they beat NCC.
"""
import json
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from absl import app, flags  # noqa: E402
from ml_collections import config_flags  # noqa: E402

from experiments.common import heavy_imports, one_line_errors  # noqa: E402

config_flags.DEFINE_config_file(
    "config", str(ROOT / "experiments/configs/matching.py"), "training config (ConfigDict file)")
flags.DEFINE_string("workdir", None, "run directory (default: runs/matching-<matcher>)")
flags.DEFINE_bool("export_only", False, "export the latest checkpoint's weights and exit")
flags.DEFINE_string("export_to", None, "weights file for --export_only")
flags.DEFINE_bool("ship", False, "copy the run's best weights (<workdir>/<matcher>.npz) to "
                  "rdt_jax/weights/<matcher>.npz if their validation AUC beats NCC's")
flags.DEFINE_bool("force", False, "with --ship: copy even if NCC is not beaten")
FLAGS = flags.FLAGS


def ship(cfg, work: Path, force: bool) -> int:
    """Copy the best-validation weights into the package, if they beat NCC on validation."""
    import shutil
    from rdt_jax import weights
    src = work / f"{cfg.matcher}.npz"
    meta, _, _ = weights.load(src)
    auc, setting = meta.get("val_auc"), meta.get("val_setting")
    ncc = (meta.get("ncc_val_auc") or {}).get(setting)
    print(f"{src}: step {meta.get('step')}, validation AUC {auc} [{setting}], NCC {ncc}")
    if not force and (auc is None or ncc is None or auc <= ncc):
        print("not shipped: no validation AUC above NCC's (use --force to ship anyway)")
        return 1
    size = src.stat().st_size
    if size > 30 * 2 ** 20:
        print(f"not shipped: {size / 2 ** 20:.1f} MiB exceeds 30 MiB")
        return 1
    dst = ROOT / "rdt_jax" / "weights" / f"{cfg.matcher}.npz"
    shutil.copyfile(src, dst)
    print(f"-> {dst} ({size / 2 ** 20:.1f} MiB)")
    return 0


@one_line_errors
def main(argv):
    del argv
    from absl import logging
    logging.set_verbosity(logging.WARNING)     # orbax's per-checkpoint INFO lines
    cfg = FLAGS.config
    with heavy_imports():           # a Ctrl-C during JAX's import: "interrupted", exit 130
        from rdt_jax import train_matching
    from rdt_jax.errors import InputError
    missing = [k for k in ("matcher", "learning_rate", "batch_size", "num_steps") if k not in cfg]
    if missing:
        raise InputError(f"--config lacks {', '.join(missing)}: is it a matching config "
                         "(experiments/configs/matching.py)?")
    work = Path(FLAGS.workdir or cfg.workdir or ROOT / "runs" / f"matching-{cfg.matcher}")
    if FLAGS.ship:
        return ship(cfg, work, FLAGS.force)
    if FLAGS.export_only:
        out = train_matching.export_latest(cfg, work, FLAGS.export_to)
        print(out)
        return 0
    res = train_matching.train(cfg, work)
    res.pop("params", None)
    print(json.dumps(res))
    return 130 if res["stopped"] in ("SIGINT", "SIGTERM") else 0


def _override_error(e: BaseException) -> str:
    """One line for an override absl or ml_collections refused."""
    while isinstance(e, AttributeError) and e.args and isinstance(e.args[0], KeyError):
        e = e.args[0]                           # ml_collections wraps its KeyError
    if isinstance(e, KeyError) and e.args:      # str() of a KeyError is its repr
        lines = [ln.strip().strip("'\"") for ln in str(e.args[0]).splitlines() if ln.strip()]
        key = lines[0] if lines else "?"
        flag = next((a.split("=")[0] for a in sys.argv[1:]
                     if a.startswith("--config.") and a.split("=")[0].endswith("." + key)), None)
        return f"unknown key {key}" + (f" ({flag})" if flag else "") + "".join(f"; {ln}" for ln in lines[1:])
    return "; ".join(ln.strip() for ln in str(e).splitlines()[:2] if ln.strip())


def _run() -> None:
    """``app.run(main)``, with an override absl's parser turns into an exception (an unknown
    key or flag, a value of the wrong type, a flag without its value) reported on one
    line, exit 2, where absl prints its own two and exits 1."""
    started = []

    def go(argv):
        started.append(True)
        sys.exit(main(argv))
    def parse(argv):            # absl's parser, with its errors ours
        try:
            return FLAGS(argv)
        except flags.Error as e:
            print(f"error: bad flag: {_override_error(e)}", file=sys.stderr)
        except (AttributeError, KeyError, TypeError, ValueError) as e:
            print(f"error: bad --config override: {_override_error(e)}", file=sys.stderr)
        except Exception as e:     # noqa: BLE001 - a config file that does not run (SyntaxError ...)
            first = str(e).splitlines()[0] if str(e) else ""
            print(f"error: bad --config file: {type(e).__name__}: {first}".rstrip(": "), file=sys.stderr)
        sys.exit(2)
    sys.argv[1:] = ["--help" if a == "-h" else a for a in sys.argv[1:]]   # as every other script
    argv = sys.argv[1:]
    given = [a.split("=", 1)[1] for a in argv if a.startswith("--config=")] + \
        [argv[k + 1] for k, a in enumerate(argv[:-1]) if a == "--config"]
    for path in (g.split(":", 1)[0] for g in given):   # FILE[:preset]
        if not os.path.isfile(path):      # config_flags' own message names no file ("config_config")
            print(f"error: no config file {path}", file=sys.stderr)
            sys.exit(2)
    try:
        app.run(go, flags_parser=parse)
    except SystemExit as e:     # absl exits 1 after the help it was asked for
        asked = {"-h", "-?", "--help", "--helpshort", "--helpfull", "--helpxml"}
        if not started and e.code == 1 and any(a.split("=")[0] in asked for a in sys.argv[1:]):
            sys.exit(0)
        raise
    except (AttributeError, KeyError, TypeError, ValueError) as e:
        if started:
            raise
        print(f"error: bad --config override: {_override_error(e)}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    _run()
