"""Matcher plug-ins behind one interface (``base.Matcher``); pick one by name.

A matcher outside the package joins by name in one of two ways: ``register(name, cls)``
in the process that tracks (Python), or an entry point in the ``rdt_jax.matchers`` group
of an installed package (``[project.entry-points."rdt_jax.matchers"] toy =
"toy_pkg:ToyMatcher"``), which also makes it available to ``rdt`` and the training
scripts. See "Adding a matcher" in the README.
"""
from __future__ import annotations

import warnings

from rdt_jax.errors import InputError
from rdt_jax.matchers.base import Matcher, PoolOut
from rdt_jax.matchers.ncc import NCCMatcher
from rdt_jax.matchers.ycnn import YCNNMatcher

ENTRY_POINT_GROUP = "rdt_jax.matchers"

_REGISTRY = {"ncc": NCCMatcher, "ycnn": YCNNMatcher}
_plugins_loaded = False

try:  # optional until its weights are generated
    from rdt_jax.matchers.nanotrack import NanoTrackMatcher  # noqa: F401
    _REGISTRY["nanotrack"] = NanoTrackMatcher
except ImportError:  # pragma: no cover
    pass

try:
    from rdt_jax.matchers.xcorr import XCorrMatcher, XCorrNanoMatcher  # noqa: F401
    _REGISTRY["xcorr"] = XCorrMatcher
    _REGISTRY["xcorr_nano"] = XCorrNanoMatcher
except ImportError:  # pragma: no cover
    pass


def register(name: str, cls: type) -> type:
    """Make ``cls`` (a ``Matcher`` subclass whose ``name`` field defaults to ``name``)
    available by name to ``get``, the tracker and the trainers; returns ``cls``, so it
    also works as ``@functools.partial(register, "toy")``. A name already taken by
    another class is refused."""
    if not (isinstance(cls, type) and issubclass(cls, Matcher)):
        raise InputError(f"matcher {name!r}: {cls!r} is not a subclass of rdt_jax.matchers.Matcher")
    if not isinstance(name, str) or not name.isidentifier():
        raise InputError(f"matcher name must be an identifier, not {name!r}")
    default = getattr(cls, "name", None)
    if default != name:      # weights files, caches and policies go by the instance's name
        raise InputError(f"matcher {name!r}: {cls.__name__}.name is {default!r}; declare "
                         f"`name: str = {name!r}` in the class")
    if _REGISTRY.get(name, cls) is not cls:
        raise InputError(f"matcher name {name!r} is taken by {_REGISTRY[name].__module__}."
                         f"{_REGISTRY[name].__name__}")
    _REGISTRY[name] = cls
    return cls


def _load_plugins() -> None:
    """Register the installed packages' ``rdt_jax.matchers`` entry points (once); one that
    fails to load is a warning naming it, and the others still load."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    from importlib.metadata import entry_points
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            register(ep.name, ep.load())
        except Exception as e:   # noqa: BLE001 - a broken plug-in must not stop the others
            warnings.warn(f"matcher plug-in {ep.name} ({ep.value}) not loaded: {e}", stacklevel=2)


def names() -> list[str]:
    _load_plugins()
    return sorted(_REGISTRY)


def get(name: str, **kw) -> Matcher:
    """Matcher instance by registry name (``ncc``, ``ycnn``, ``xcorr``, ``xcorr_nano``,
    ``nanotrack``, or one registered)."""
    if isinstance(name, Matcher):
        return name
    if name not in _REGISTRY:
        _load_plugins()
    if name not in _REGISTRY:
        raise InputError(f"unknown matcher {name!r}; choose from {', '.join(names())}")
    return _REGISTRY[name](**kw)
