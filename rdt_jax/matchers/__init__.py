"""Matcher plug-ins behind one interface (``base.Matcher``); pick one by name."""
from __future__ import annotations

from rdt_jax.errors import InputError
from rdt_jax.matchers.base import Matcher, PoolOut
from rdt_jax.matchers.ncc import NCCMatcher
from rdt_jax.matchers.ycnn import YCNNMatcher

_REGISTRY = {"ncc": NCCMatcher, "ycnn": YCNNMatcher}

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


def names() -> list[str]:
    return sorted(_REGISTRY)


def get(name: str, **kw) -> Matcher:
    """Matcher instance by registry name (``ncc``, ``ycnn``, ``xcorr``, ``xcorr_nano``, ``nanotrack``)."""
    if isinstance(name, Matcher):
        return name
    if name not in _REGISTRY:
        raise InputError(f"unknown matcher {name!r}; choose from {', '.join(names())}")
    return _REGISTRY[name](**kw)
