"""Weight files: averaging snapshots of one run."""
from pathlib import Path

import numpy as np
import pytest

from rdt_jax import weights
from rdt_jax.errors import InputError


def _policy(path, scale, **kw):
    p = {"Dense_0": {"kernel": np.full((3, 2), scale, np.float32), "bias": np.array([scale, -scale], np.float32)}}
    return weights.save(path, "ncc", {}, None, p, kind="policy", policy_kwargs={"n_extra": 3}, **kw)


def test_average_is_the_elementwise_mean_and_records_its_sources(tmp_path):
    a = _policy(tmp_path / "a.npz", 1.0, episodes=16)
    b = _policy(tmp_path / "b.npz", 3.0, episodes=32)
    c = _policy(tmp_path / "c.npz", -1.0, episodes=48)
    out = weights.average([a, b, c], tmp_path / "avg.npz", note="tail")
    meta, mp, pp = weights.load(out)
    assert mp is None
    np.testing.assert_allclose(pp["Dense_0"]["kernel"], np.full((3, 2), 1.0), rtol=1e-6)     # (1 + 3 - 1) / 3
    np.testing.assert_allclose(pp["Dense_0"]["bias"], [1.0, -1.0], rtol=1e-6)
    assert meta["averaged_from"] == ["a.npz", "b.npz", "c.npz"]
    assert meta["episodes"] == 48 and meta["note"] == "tail" and meta["kind"] == "policy"
    assert meta["matcher"] == "ncc" and meta["policy_kwargs"] == {"n_extra": 3}


def test_average_refuses_files_of_different_networks(tmp_path):
    a = _policy(tmp_path / "a.npz", 1.0)
    other = weights.save(tmp_path / "o.npz", "ncc", {}, None,
                         {"Dense_0": {"kernel": np.zeros((3, 2), np.float32), "bias": np.zeros(2, np.float32)}},
                         kind="policy", policy_kwargs={"n_extra": 0})
    with pytest.raises(InputError, match="policy_kwargs"):
        weights.average([a, other], tmp_path / "x.npz")
    wide = weights.save(tmp_path / "w.npz", "ncc", {}, None,
                        {"Dense_0": {"kernel": np.zeros((4, 2), np.float32), "bias": np.zeros(2, np.float32)}},
                        kind="policy", policy_kwargs={"n_extra": 3})
    with pytest.raises(InputError, match="different parameters"):
        weights.average([a, wide], tmp_path / "x.npz")
    with pytest.raises(InputError, match="at least one"):
        weights.average([], tmp_path / "x.npz")
    with pytest.raises(InputError, match="not found"):
        weights.average([tmp_path / "missing.npz"], tmp_path / "x.npz")


def test_saved_files_are_as_readable_as_the_umask_allows(tmp_path):
    import os
    old = os.umask(0o022)
    try:
        f = weights.save(tmp_path / "w.npz", "ncc", {}, None)
    finally:
        os.umask(old)
    assert (f.stat().st_mode & 0o777) == 0o644          # not mkstemp's 0600


def test_an_unreadable_meta_record_is_an_input_error(tmp_path):
    import numpy as np
    for meta in ("not json", "[1, 2]", "null"):
        f = tmp_path / "w.npz"
        np.savez(f, __meta__=np.asarray(meta), x=np.zeros(2))
        with pytest.raises(InputError, match="unreadable __meta__"):
            weights.load(f)


def _edited(src, dst, **changes):
    """A copy of weights file ``src`` with its ``__meta__`` fields changed."""
    import json
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays.pop("__meta__")))
    for k, v in changes.items():
        *outer, last = k.split(".")
        d = meta
        for o in outer:
            d = d[o]
        d[last] = v
    np.savez(dst, __meta__=np.asarray(json.dumps(meta)), **arrays)
    return dst


def test_edited_meta_records_are_one_line_input_errors(tmp_path):
    """A weights file whose options are of the wrong kind, or do not build the network, is
    an ``InputError`` naming the file (never an AttributeError or a bare unpacking error)."""
    from rdt_jax import Tracker
    shipped = Path(weights.__file__).parent / "weights"
    cases = [
        ({"matcher_kwargs": [1, 2]}, "xcorr.npz", "__meta__ matcher_kwargs is a list, not an object of JSON"),
        ({"matcher": 3}, "xcorr.npz", "__meta__ matcher is a number, not a string"),
        ({"matcher_kwargs.channels": [8, 8]}, "xcorr.npz", r"matcher options do not fit 'xcorr' \(not enough values"),
        ({"policy_kwargs": "x"}, "policy_ncc.npz", "__meta__ policy_kwargs is a string, not an object of JSON"),
        ({"policy_kwargs.bogus": 1}, "policy_ncc.npz", r"policy options do not fit \(.*bogus"),
    ]
    for i, (change, src, msg) in enumerate(cases):
        f = _edited(shipped / src, tmp_path / f"w{i}.npz", **change)
        with pytest.raises(InputError, match=msg) as e:
            Tracker.from_weights(f)
        assert str(f) in str(e.value) and "\n" not in str(e.value)


def test_shipped_files_go_by_their_name_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                       # not the source tree
    shipped = weights.SHIPPED_DIR / "policy_ncc.npz"
    assert weights.resolve("policy_ncc.npz") == shipped
    assert weights.resolve("rdt_jax/weights/policy_ncc.npz") == shipped   # as the README writes it
    assert weights.resolve("elsewhere/policy_ncc.npz") == Path("elsewhere/policy_ncc.npz")
    assert weights.resolve("/nope/policy_ncc.npz").as_posix() == "/nope/policy_ncc.npz"
    assert weights.load("policy_ncc.npz")[0]["matcher"] == "ncc"
    local = weights.save(tmp_path / "policy_ncc.npz", "xcorr", {}, None)  # a file of the name here wins
    assert weights.resolve("policy_ncc.npz") == Path("policy_ncc.npz")
    assert weights.load("policy_ncc.npz")[0]["matcher"] == "xcorr" and local.is_file()
    with pytest.raises(InputError, match=r"weights file not found: nope\.npz \(shipped weights go by "
                                         r"file name: .*policy_ncc\.npz"):
        weights.load("nope.npz")
    from rdt_jax import api
    t = api.Tracker.from_weights("rdt_jax/weights/policy_xcorr.npz")
    assert t.matcher.name == "xcorr" and t.config.variant == "rdt"
