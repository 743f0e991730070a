"""Shared command-line handling for experiments: ``--config FILE`` plus ``key=value`` overrides."""
from __future__ import annotations

import ast
import contextlib
import functools
import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def _hold_imports() -> None:
    """Imported by a script of this folder run as a program, hold Ctrl-C until its ``main``
    starts (``one_line_errors`` releases it). A SIGINT whose handler runs inside JAX's
    garbage-collection hook, which is busiest while JAX is imported, is otherwise printed
    as "Exception ignored" and lost, and the script carries on."""
    main = sys.modules.get("__main__")
    f = getattr(main, "__file__", None)
    # not once main() runs (common imported there): nothing would release the hold
    if f and Path(f).resolve().parent == ROOT / "experiments" and not hasattr(main, "main"):
        from rdt_jax import interrupts
        interrupts.hold()


_hold_imports()


@contextlib.contextmanager
def heavy_imports():
    """A block that imports JAX inside ``main``: a Ctrl-C during it is acted on at its end
    (``KeyboardInterrupt``), not lost in JAX's gc hook (see ``_hold_imports``)."""
    from rdt_jax import interrupts
    with interrupts.deferred():
        yield
        interrupts.check()


def _default_data() -> str:
    """``../shared/data/sequences`` beside the repository; ``RDT_SHARED_DATA`` (the folder
    holding ``sequences/``) overrides, as in ``experiments/configs/matching.py``."""
    import os
    env = os.environ.get("RDT_SHARED_DATA")
    return str(Path(env) / "sequences") if env else str(ROOT.parent / "shared" / "data" / "sequences")


DEFAULT_DATA = _default_data()


def one_line_errors(fn):
    """Decorate a script's ``main``: an ``InputError`` (a bad file or option), a
    ``DatasetError`` or ``FrameError`` (missing or unreadable data) or an ``OSError`` (a folder that cannot be
    written) prints one ``error:`` line and returns exit status 2 instead of a traceback; a
    Ctrl-C the script does not handle itself (during the imports, which ``_hold_imports``
    holds until here, say) prints ``interrupted`` and returns 130."""
    @functools.wraps(fn)
    def run(*args, **kwargs):
        try:
            from rdt_jax import interrupts
            interrupts.release()
            from rdt_jax.datasets import DatasetError, FrameError
            from rdt_jax.errors import InputError
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            return 130
        try:
            return fn(*args, **kwargs)
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            return 130
        except (InputError, DatasetError, FrameError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        except OSError as e:
            where = f": {e.filename}" if getattr(e, "filename", None) else ""
            print(f"error: {e.strerror or e}{where}", file=sys.stderr)
            return 2
    return run


def write_json(path, obj, indent: int = 2) -> Path:
    """Write ``obj`` as strict JSON to ``path`` (a non-finite float, a score with nothing
    to score, as ``null``: ``evaluation.strict_json``), creating its folder; returns the path."""
    import json
    from rdt_jax.evaluation import strict_json
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(strict_json(obj), indent=indent, allow_nan=False))
    return path


def report_auc(path, variant: str) -> float:
    """The AUC of ``variant`` in an ``internal_comparison.py`` report; an ``InputError``
    when the file is missing or holds no AUC for it."""
    import json
    from rdt_jax.errors import InputError
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no report {path}")
    try:
        return float(json.loads(p.read_text())["results"][variant]["auc"])
    except (ValueError, KeyError, TypeError):
        raise InputError(f"{path} holds no AUC for variant {variant!r}") from None


def sequence_paths(data, names) -> list:
    """``data / name`` for each sequence name; prints one error line and exits 2 when any
    folder is missing."""
    paths = [Path(data) / s for s in names]
    missing = [str(p) for p in paths if not p.is_dir()]
    if missing:
        print(f"error: missing sequences: {', '.join(missing)}", file=sys.stderr)
        raise SystemExit(2)
    return paths


def split_args(doc: str, argv=None):
    """The command line of a script that tracks one matcher over a split: ``--matcher``
    (default ``xcorr_nano``), ``--data``, ``--sequences`` (names, or ``TRAIN`` (default),
    ``VALIDATION``, ``ALL``) and ``--out``. Returns ``(args, sequence folders)``."""
    import argparse
    from experiments.configs import splits
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--matcher", default="xcorr_nano")
    ap.add_argument("--data", default=DEFAULT_DATA)
    ap.add_argument("--sequences", nargs="*", default=["TRAIN"])
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    return a, sequence_paths(a.data, splits.resolve(a.sequences))


def load_quietly(path):
    """``datasets.load_sequence`` with the loaders' warnings (odd ground-truth lines) muted."""
    import warnings
    from rdt_jax import datasets
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return datasets.load_sequence(path)


def load_config(path: str, overrides, want=None, kind: str = "policy"):
    """The ``get_config()`` of config file ``path`` with ``key=value`` overrides (values
    read as Python literals, else as strings). An unknown key, a value of another type than
    the key's default (``episodes=abc``, ``episodes=4.5``, ``policy_softmax=yes``), a
    missing file, a file that does not run or has no ``get_config``, or (``want``: keys a
    ``kind`` config has) a config of another kind is an ``InputError``."""
    from rdt_jax.errors import InputError
    if not Path(path).is_file():
        raise InputError(f"no config file {path}")
    spec = importlib.util.spec_from_file_location("exp_config", path)
    if spec is None or spec.loader is None:
        raise InputError(f"config file {path} is not a Python file (.py with get_config())")
    mod = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(mod)
        cfg = mod.get_config()
    except Exception as e:      # noqa: BLE001 - any failure of the user's file: one line
        what = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}".rstrip(": ")
        raise InputError(f"config file {path} does not give a config through get_config() ({what})") from None
    if want is not None:
        missing = [k for k in want if k not in cfg]
        if missing:
            raise InputError(f"config file {path} lacks {', '.join(missing[:4])}: is it a {kind} config?")
    for item in overrides:
        if "=" not in item:
            raise InputError(f"override must be key=value, got {item!r}")
        k, v = item.split("=", 1)
        if k not in cfg:
            raise InputError(f"unknown config key {k!r}; keys: {', '.join(sorted(cfg.keys()))}")
        try:
            val = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            val = v
        cur = cfg[k]
        if isinstance(cur, tuple) and isinstance(val, (list, tuple)):
            val = tuple(val)
        elif isinstance(cur, float) and isinstance(val, int) and not isinstance(val, bool):
            val = float(val)
        want = type(cur)
        if cur is not None and val is not None and not (
                type(val) is want or (want is tuple and isinstance(val, tuple))):
            raise InputError(f"{k}={v}: expected {want.__name__} (like the default {cur!r})")
        cfg[k] = val
    return cfg
