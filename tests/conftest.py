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
    config's training sequences); returns ``root``."""
    from rdt_jax import synthetic
    for s in seeds:
        synthetic.write_sequence(synthetic.make_sequence(s, n_frames=n_frames, size=(128, 96),
                                                         target_size=(24, 24), name=f"syn{s}"),
                                 root / f"syn{s}")
    return root


def run_script(script, *args, cwd=None):
    """``python SCRIPT ARGS`` run in this process: the script's ``main()`` with ``sys.argv``
    set, stdout and stderr captured, and a ``SystemExit`` (argparse's usage errors) taken as
    the exit code; returns what ``subprocess.run`` would. It saves the ~5 s JAX import of a
    subprocess, and steps compiled by earlier tests are reused."""
    import contextlib
    import importlib.util
    import io
    import subprocess
    import sys
    script = Path(script)
    spec = importlib.util.spec_from_file_location(f"_script_{script.stem}", script)
    mod = importlib.util.module_from_spec(spec)
    out, err = io.StringIO(), io.StringIO()
    argv, here = sys.argv, os.getcwd()
    extra = str(script.parent)
    sys.path.insert(0, extra)
    try:
        if cwd is not None:
            os.chdir(cwd)
        sys.argv = [str(script), *map(str, args)]
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                spec.loader.exec_module(mod)
                rc = mod.main()
            except SystemExit as e:
                rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        sys.argv = argv
        os.chdir(here)
        sys.path.remove(extra)
    return subprocess.CompletedProcess([str(script), *map(str, args)], 0 if rc is None else rc,
                                       out.getvalue(), err.getvalue())
