"""Matchers from outside the package: registration by name, entry points, result-cache
keys that follow their code, and the warning for a tracker with random weights."""
import dataclasses
import importlib
import sys
import types
import warnings

import numpy as np
import pytest

from rdt_jax import api, matchers, synthetic
from rdt_jax.api import RandomWeightsWarning, Tracker
from rdt_jax.errors import InputError
from rdt_jax.matchers.ncc import NCCMatcher


@dataclasses.dataclass(frozen=True)
class ToyMatcher(NCCMatcher):
    name: str = "toy_ncc"


@pytest.fixture
def registry(monkeypatch):
    monkeypatch.setattr(matchers, "_REGISTRY", dict(matchers._REGISTRY))
    monkeypatch.setattr(matchers, "_plugins_loaded", True)
    return matchers._REGISTRY


def test_a_registered_matcher_tracks_by_name(registry):
    assert matchers.register("toy_ncc", ToyMatcher) is ToyMatcher
    matchers.register("toy_ncc", ToyMatcher)                 # the same class again: fine
    assert "toy_ncc" in matchers.names() and isinstance(matchers.get("toy_ncc"), ToyMatcher)
    seq = synthetic.make_sequence(3, n_frames=4, size=(120, 90), target_size=(24, 24))
    boxes = Tracker(matcher="toy_ncc", variant="ml").track((seq.frame(i) for i in range(4)), seq.gt[0])
    ref = Tracker(matcher="ncc", variant="ml").track((seq.frame(i) for i in range(4)), seq.gt[0])
    np.testing.assert_allclose(boxes, ref, atol=1e-4)        # an NCC by another name


@pytest.mark.parametrize("name, cls, match", [
    ("toy_ncc", int, "not a subclass of rdt_jax.matchers.Matcher"),
    ("other", ToyMatcher, r"ToyMatcher.name is 'toy_ncc'; declare `name: str = 'other'`"),
    ("ncc", dataclasses.dataclass(frozen=True)(type("N2", (NCCMatcher,), {})), "taken by rdt_jax.matchers.ncc"),
    ("a-b", ToyMatcher, "must be an identifier"),
])
def test_register_refuses_in_one_line(registry, name, cls, match):
    with pytest.raises(InputError, match=match):
        matchers.register(name, cls)
    assert "other" not in registry and registry["ncc"] is NCCMatcher


def test_entry_points_register_once_and_a_broken_one_warns(registry, monkeypatch):
    class EP:
        def __init__(self, name, value, obj):
            self.name, self.value, self._obj = name, value, obj

        def load(self):
            if isinstance(self._obj, Exception):
                raise self._obj
            return self._obj
    calls = []

    def entry_points(group):
        calls.append(group)
        return [EP("toy_ncc", "toy:ToyMatcher", ToyMatcher),
                EP("broken", "gone:Matcher", ImportError("No module named 'gone'"))]
    import importlib.metadata
    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)
    monkeypatch.setattr(matchers, "_plugins_loaded", False)
    with pytest.warns(UserWarning, match=r"matcher plug-in broken \(gone:Matcher\) not loaded: No module"):
        assert isinstance(matchers.get("toy_ncc"), ToyMatcher)
    assert matchers.names().count("toy_ncc") == 1 and "broken" not in matchers.names()
    assert calls == [matchers.ENTRY_POINT_GROUP]             # loaded once
    with pytest.raises(InputError, match="unknown matcher 'nope'; choose from .*toy_ncc"):
        matchers.get("nope")


def test_the_cache_key_follows_an_outside_matchers_code(registry, tmp_path, monkeypatch):
    """Editing a plug-in's module changes its trackers' fingerprint (results are then
    recomputed); the package's own matchers are keyed by MATCHER_REVISION instead."""
    mod = tmp_path / "toy_plugin.py"
    src = ("import dataclasses\nfrom rdt_jax.matchers.ncc import NCCMatcher\n"
           "SCALE = {}\n\n@dataclasses.dataclass(frozen=True)\n"
           "class Plug(NCCMatcher):\n    name: str = 'plug'\n")
    mod.write_text(src.format(1))
    monkeypatch.syspath_prepend(str(tmp_path))
    m1 = importlib.import_module("toy_plugin")
    try:
        matchers.register("plug", m1.Plug)
        fp1 = Tracker(matcher="plug", variant="ml").fingerprint()
        assert fp1 == Tracker(matcher="plug", variant="ml").fingerprint()
        mod.write_text(src.format(2))                            # a helper's constant changes
        registry.pop("plug")
        matchers.register("plug", importlib.reload(m1).Plug)
        assert Tracker(matcher="plug", variant="ml").fingerprint() != fp1
    finally:
        sys.modules.pop("toy_plugin", None)
    assert api._outside_source(NCCMatcher) == "" and len(api._outside_source(ToyMatcher)) == 12


def test_random_weights_warn_in_python_and_not_twice_in_rdt(tmp_path, capsys):
    with pytest.warns(RandomWeightsWarning, match=r"ycnn with RANDOM weights \(none shipped\): the boxes mean nothing"):
        Tracker(matcher="ycnn", variant="ml")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RandomWeightsWarning)
        Tracker(matcher="ncc", variant="rdt")                   # ncc's policy ships
    seq = synthetic.make_sequence(5, n_frames=4, size=(96, 72), target_size=(20, 20), name="s")
    synthetic.write_sequence(seq, tmp_path / "s")
    from rdt_jax import cli
    filters = list(warnings.filters)
    capsys.readouterr()
    code = cli.main(["track", str(tmp_path / "s"), "--output", str(tmp_path / "b.txt"),
                     "--matcher", "ycnn", "--variant", "ml"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert err.count("RANDOM") == 1 and "rdt: matcher=ycnn" in err      # the one line says it
    assert warnings.filters == filters                    # the CLI's filter does not outlive it
    with pytest.warns(RandomWeightsWarning) as rec:       # it points at the caller's line
        Tracker.from_pretrained(matcher="ycnn", variant="ml")
    assert rec[0].filename == __file__
    from rdt_jax import TrackerRDT
    with pytest.warns(RandomWeightsWarning) as rec:       # through a wrapper of the package too
        TrackerRDT.create(matcher="ycnn", variant="ml")
    assert rec[0].filename == __file__


def test_a_subclass_of_a_revised_matcher_is_keyed_by_that_revision(registry, monkeypatch):
    matchers.register("toy_ncc", ToyMatcher)
    key = Tracker(matcher="toy_ncc", variant="ml").fingerprint()
    monkeypatch.setitem(api.MATCHER_REVISION, "ncc", api.MATCHER_REVISION["ncc"] + 1)
    assert Tracker(matcher="toy_ncc", variant="ml").fingerprint() != key
