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
