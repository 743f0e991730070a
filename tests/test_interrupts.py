"""Ctrl-C at safe points (``rdt_jax.interrupts``)."""
import os
import signal
import threading

import numpy as np
import pytest

from rdt_jax import evaluation, interrupts, synthetic


@pytest.fixture(autouse=True)
def default_sigint():
    """Python's own SIGINT handler, as in a command started from a terminal (pytest-xdist's
    workers ignore SIGINT, and ``deferred`` leaves an ignored SIGINT alone)."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


def test_an_ignored_sigint_stays_ignored():
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with interrupts.deferred():
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        os.kill(os.getpid(), signal.SIGINT)
        assert not interrupts.requested()
        interrupts.check()
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN


def test_first_sigint_waits_for_a_check_the_second_raises_at_once():
    before = signal.getsignal(signal.SIGINT)
    with interrupts.deferred():
        os.kill(os.getpid(), signal.SIGINT)      # delivered here; only sets the flag
        assert interrupts.requested()
        with pytest.raises(KeyboardInterrupt):
            interrupts.check()
        assert not interrupts.requested()
        interrupts.check()                       # nothing pending: no raise
        os.kill(os.getpid(), signal.SIGINT)
        with pytest.raises(KeyboardInterrupt):   # the second one, before any check
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):
                pass
        assert not interrupts.requested()
    assert signal.getsignal(signal.SIGINT) is before
    interrupts.check()                           # outside: never raises


def test_deferred_is_inert_off_the_main_thread():
    seen = []

    def run():
        with interrupts.deferred():
            seen.append(signal.getsignal(signal.SIGINT))
    before = signal.getsignal(signal.SIGINT)
    t = threading.Thread(target=run)
    t.start()
    t.join()
    assert seen == [before]


class _CountingTracker:
    """Sends SIGINT to this process at its third update."""

    def __init__(self):
        self.updates = 0

    def init(self, image, box):
        self.box = np.asarray(box, float)

    def update(self, image):
        self.updates += 1
        if self.updates == 3:
            os.kill(os.getpid(), signal.SIGINT)
        return self.box


def test_run_sequence_stops_at_the_frame_after_a_deferred_sigint():
    seq = synthetic.make_sequence(1, n_frames=10, size=(64, 48), target_size=(12, 12))
    trk = _CountingTracker()
    with interrupts.deferred():
        with pytest.raises(KeyboardInterrupt):
            evaluation.run_sequence(trk, seq)
    assert trk.updates == 3                      # stopped before the fourth update


def test_hold_defers_until_release_which_raises_and_restores():
    before = signal.getsignal(signal.SIGINT)
    interrupts.hold()
    try:
        held = signal.getsignal(signal.SIGINT)
        assert held is not before
        interrupts.hold()                            # a second hold changes nothing
        assert signal.getsignal(signal.SIGINT) is held
        os.kill(os.getpid(), signal.SIGINT)          # only sets the flag
        with interrupts.deferred():                  # a block inside keeps it pending
            pass
        assert interrupts.requested()
    except KeyboardInterrupt:                        # pragma: no cover - the hold failed
        interrupts.release()
        raise
    with pytest.raises(KeyboardInterrupt):
        interrupts.release()
    assert signal.getsignal(signal.SIGINT) is before and not interrupts.requested()
    interrupts.release()                             # no hold: nothing happens
    interrupts.hold()
    interrupts.release()                             # nothing pending: no raise
    assert signal.getsignal(signal.SIGINT) is before


def test_hold_leaves_an_ignored_sigint_alone():
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    interrupts.hold()
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    interrupts.release()


def _experiments():
    from pathlib import Path
    return Path(__file__).resolve().parents[1] / "experiments"


def test_every_script_that_imports_common_releases_its_hold_in_main():
    """``experiments/common`` holds Ctrl-C from its import until ``one_line_errors`` starts
    ``main``: a script importing it without that decorator would defer every first Ctrl-C."""
    import re
    scripts = [p for p in sorted(_experiments().glob("*.py"))
               if re.search(r"^\s*(from (experiments\.)?common import|from experiments import common)",
                            p.read_text(), re.M)]
    assert len(scripts) >= 20
    for p in scripts:
        text = p.read_text()
        if '__name__ == "__main__"' in text:
            assert re.search(r"^@one_line_errors\ndef main\(", text, re.M), p.name


_GC_HOOK = """
import gc, os, signal, sys, runpy
signal.signal(signal.SIGINT, signal.default_int_handler)   # as from a terminal
fired = []
def hook(phase, info):
    if phase == "start" and "jax" in sys.modules and not fired:
        fired.append(1)
        os.kill(os.getpid(), signal.SIGINT)
        sum(range(1000))                                     # the handler runs here, in the hook
gc.callbacks.append(hook)
sys.argv = [{script!r}] + sys.argv[1:]
sys.path.insert(0, {experiments!r})
runpy.run_path({path!r}, run_name="__main__")
"""


def _ctrl_c_in_gc_hook(script, args, cwd):
    import subprocess
    import sys
    code = _GC_HOOK.format(script=script, experiments=str(_experiments()),
                           path=str(_experiments() / script))
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


@pytest.mark.parametrize("script", ["train_policy.py", "train_matching.py"])
def test_a_ctrl_c_during_jax_import_is_not_lost_in_its_gc_hook(tmp_path, script):
    """The trainers import JAX under ``deferred``: a SIGINT whose handler runs inside a
    garbage-collection callback (JAX installs one) used to raise there, be printed as
    "Exception ignored" and lost, and the run went on to its end (5 of 10 tries of
    ``timeout -s INT 1..3.5 train_policy.py`` on this machine). Here the signal is sent from
    a gc callback once JAX is being imported: "interrupted", exit 130, nothing trained."""
    root = _experiments().parent
    args = (["--config", str(root / "experiments/configs/policy_smoke.py"), "--workdir", str(tmp_path / "w")]
            if script == "train_policy.py" else
            [f"--config={root / 'experiments/configs/matching_smoke.py'}", f"--workdir={tmp_path / 'w'}"])
    r = _ctrl_c_in_gc_hook(script, args, tmp_path)
    assert r.returncode == 130 and r.stderr.strip().splitlines()[-1] == "interrupted", r.stderr[-2000:]
    assert "Exception ignored" not in r.stderr and not (tmp_path / "w").exists()


@pytest.mark.parametrize("script", ["internal_comparison.py", "bench.py"])
def test_a_ctrl_c_while_a_script_imports_jax_is_not_lost(tmp_path, script):
    """The other scripts: JAX imported at module level (held from ``common``'s import until
    ``main``: internal_comparison.py) or inside ``main`` (``common.heavy_imports``: bench.py;
    speed.py alike; the decorator on every script's ``main`` is checked above). Without that, the lost Ctrl-C
    lets each go on to an error about its (empty) data: exit 2, not 130."""
    data = tmp_path / "data"
    (data / "S").mkdir(parents=True)
    args = {"internal_comparison.py": ["--matcher", "ncc", "--data", str(data), "--sequences", "S",
                                       "--out", str(tmp_path / "out")],
            "bench.py": ["--ours", "ncc-single", "--data", str(data), "--sequences", "S",
                         "--cache", str(tmp_path / "cache")]}[script]
    r = _ctrl_c_in_gc_hook(script, args, tmp_path)
    assert r.returncode == 130 and r.stderr.strip().splitlines()[-1] == "interrupted", r.stderr[-2000:]
    assert "Exception ignored" not in r.stderr
