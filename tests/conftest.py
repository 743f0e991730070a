import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("RDT_SHARED", REPO.parent / "shared"))


def shared_data() -> Path:
    d = Path(os.environ.get("RDT_SHARED_DATA", SHARED / "data"))
    if not (d / "sequences").is_dir():
        pytest.skip(f"real sequences not available ({d}/sequences missing; fresh clones have no ../shared)")
    return d / "sequences"


def synthetic_sequences(root: Path, seeds=(1, 2), n_frames: int = 30) -> Path:
    """Small synthetic sequences ``syn<seed>`` written under ``root`` (the policy smoke
    config's training sequences, ``synthetic.write_smoke_sequences``); returns ``root``."""
    from rdt_jax import synthetic
    return synthetic.write_smoke_sequences(root, seeds, n_frames)



def call_main(main, argv, cwd=None):
    """``main()`` run as a process would run it, in this one: ``sys.argv`` = ``argv``, the
    working folder ``cwd``, stdout and stderr captured (warnings too: printed to the
    captured stderr as the interpreter would, not recorded by pytest), and the exit status
    as a process gets it (``SystemExit(None)``: 0; a message: printed, 1). Returns what
    ``subprocess.run`` would. Output written to fd 2 by C code is not captured, so a few
    tests keep a real subprocess."""
    import contextlib
    import io
    import subprocess
    import sys
    import warnings
    out, err = io.StringIO(), io.StringIO()
    saved_argv, here = sys.argv, os.getcwd()
    argv = [str(a) for a in argv]

    def show(message, category, filename, lineno, file=None, line=None):
        err.write(warnings.formatwarning(message, category, filename, lineno, line))
    try:
        if cwd is not None:
            os.chdir(cwd)
        sys.argv = argv
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
                warnings.catch_warnings():
            warnings.simplefilter("default")
            warnings.showwarning = show
            try:
                rc = main()
            except SystemExit as e:
                if e.code is None or isinstance(e.code, int):
                    rc = e.code or 0
                else:
                    print(e.code, file=sys.stderr)
                    rc = 1
    finally:
        sys.argv = saved_argv
        os.chdir(here)
    return subprocess.CompletedProcess(argv, 0 if rc is None else rc, out.getvalue(), err.getvalue())


def load_module(path, name=None):
    """The Python file ``path`` (a config, a script) as a module, run once; nothing is
    added to ``sys.modules``."""
    import importlib.util
    path = Path(path)
    spec = importlib.util.spec_from_file_location(name or f"_file_{path.stem}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run_script(script, *args, cwd=None):
    """``python SCRIPT ARGS`` in this process (``call_main`` on the script's ``main``):
    saves the ~5 s JAX import of a subprocess, and steps compiled by earlier tests are
    reused."""
    import importlib.util
    import sys
    script = Path(script)
    spec = importlib.util.spec_from_file_location(f"_script_{script.stem}", script)
    mod = importlib.util.module_from_spec(spec)
    extra = str(script.parent)
    sys.path.insert(0, extra)
    try:
        def main():
            spec.loader.exec_module(mod)
            return mod.main()
        return call_main(main, [script, *args], cwd)
    finally:
        sys.path.remove(extra)
