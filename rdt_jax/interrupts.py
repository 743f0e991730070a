"""Ctrl-C at safe points.

Python runs a signal handler between two bytecodes of the main thread, wherever it is. When
that is inside a callback the interpreter calls itself (JAX's garbage-collection hook, for
one), the ``KeyboardInterrupt`` the default handler raises is printed as "Exception
ignored" and lost, and the program carries on. Inside ``deferred()`` the first Ctrl-C only
sets a flag, which the tracking loops read once per frame (``check``) and turn into a
``KeyboardInterrupt`` there; a second Ctrl-C raises at once, wherever the program is.
Outside ``deferred()`` nothing changes: the flag is never set and ``check`` costs one test.
"""
from __future__ import annotations

import contextlib
import signal
import threading

_requested = threading.Event()
_held = []      # the SIGINT handler ``hold`` replaced, while it holds


def requested() -> bool:
    """Whether a Ctrl-C arrived inside ``deferred()`` and was not acted on yet."""
    return _requested.is_set()


def check() -> None:
    """Raise ``KeyboardInterrupt`` if a Ctrl-C is pending (see ``deferred``)."""
    if _requested.is_set():
        _requested.clear()
        raise KeyboardInterrupt


def _on_sigint(signum, frame):
    if _requested.is_set():      # the second Ctrl-C: do not wait for a safe point
        _requested.clear()
        raise KeyboardInterrupt
    _requested.set()


@contextlib.contextmanager
def deferred():
    """Within the block, the first SIGINT is acted on at the next ``check``; the handler
    before it is restored on exit. In a thread other than the main one (where signal
    handlers cannot be set), or where SIGINT is ignored, it changes nothing."""
    if inert():
        yield
        return
    old = signal.signal(signal.SIGINT, _on_sigint)
    if not _held:               # a Ctrl-C pending from a hold is kept for its release
        _requested.clear()
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        if not _held:
            _requested.clear()


def inert() -> bool:
    """Whether SIGINT's handler is not this code's to set: off the main thread (where it
    cannot be set), or SIGINT ignored (a shell's ``cmd &``: it stays ignored)."""
    return (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is signal.SIG_IGN)


def hold() -> None:
    """Defer SIGINT as ``deferred`` does, over a span that is not one block (a script's
    module-level imports, up to its ``main``), until ``release``. A second call while it
    holds, a thread other than the main one and an ignored SIGINT change nothing."""
    if _held or inert():
        return
    _held.append(signal.signal(signal.SIGINT, _on_sigint))
    _requested.clear()


def release() -> None:
    """End a ``hold``: restore the handler it replaced, then raise ``KeyboardInterrupt``
    if a Ctrl-C came while it held (a Ctrl-C after the restore goes to that handler).
    Without a hold it does nothing."""
    if not _held:
        return
    signal.signal(signal.SIGINT, _held.pop())
    check()
