"""Offline state bank: collection (resumable), the choice rules' IoU, and fitting."""
import sys
from pathlib import Path

import numpy as np
import pytest

from rdt_jax import policy, policy_bank, reinforce, weights
from rdt_jax.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
from common import load_config  # noqa: E402
from conftest import load_module, run_script, synthetic_sequences  # noqa: E402


def _bank(k=6, n=3, seq="a"):
    rs = np.random.RandomState(0)
    return policy_bank.Bank(rs.rand(k, n, 31, 31).astype(np.float16), np.ones((k, n), bool),
                            np.zeros((k, n, 3), np.float32), rs.rand(k, n).astype(np.float32),
                            np.array([seq] * k), np.ones((k, n, 4), np.float32))


def test_choice_iou_hand_computed():
    maps = np.zeros((2, 3, 31, 31), np.float16)
    maps[0, 2, 5, 5] = 0.9          # decision 0: slot 2 has the highest peak
    maps[1, 1, 0, 0] = 0.5          # decision 1: slot 1
    valid = np.array([[True, True, True], [True, True, False]])
    tiou = np.array([[0.5, 0.7, 0.1], [0.2, 0.6, np.nan]], np.float32)
    b = policy_bank.Bank(maps, valid, np.zeros((2, 3, 3), np.float32), tiou, np.array(["s", "s"]),
                         np.ones((2, 3, 4), np.float32))
    r = policy_bank.choice_iou(b)
    assert r["single"] == pytest.approx((0.5 + 0.2) / 2)
    assert r["ml"] == pytest.approx((0.1 + 0.6) / 2)
    assert r["oracle"] == pytest.approx((0.7 + 0.6) / 2)
    assert r["mean"] == pytest.approx((1.3 / 3 + 0.4) / 2)


def test_decisions_keep_only_real_choices():
    B, T, N = 1, 4, 2
    tiou = np.array([[[0.5, 0.5], [0.2, 0.6], [0.3, np.nan], [0.1, 0.9]]], np.float32)
    valid = np.array([[[True, True], [True, True], [True, False], [True, True]]])
    mask = np.array([[True, True, True, False]])          # the last one is past the episode
    ro = reinforce.Rollout(np.zeros((B, T, N, 31, 31), np.float32), valid,
                           np.zeros((B, T), np.int32), mask, np.zeros((B, T, N, 3), np.float32),
                           np.zeros((B, T, 4), np.float32), np.zeros((B, T), np.float32),
                           np.ones((B,), bool), tiou, np.ones((B, T, N, 4), np.float32))
    b = policy_bank.decisions(ro, "x")
    assert len(b) == 1 and b.tiou.tolist() == [[pytest.approx(0.2), pytest.approx(0.6)]]
    assert b.maps.shape == (1, N, 31, 31) and b.seq.tolist() == ["x"]


def test_len_counts_decisions_and_replace_and_subset_keep_the_fields():
    b = _bank(k=6)
    assert len(b) == 6 and len(b._fields) == 6
    r = b._replace(seq=np.array(["z"] * 6))
    assert list(r.seq) == ["z"] * 6 and r.maps is b.maps and len(r) == 6
    s = b.subset(np.array([4, 1]))
    assert len(s) == 2 and s.tiou.shape == (2, 3)
    np.testing.assert_array_equal(s.tiou, b.tiou[[4, 1]])


def test_save_load_round_trip(tmp_path):
    b = _bank()
    policy_bank.save_chunk(tmp_path / "bank_00000.npz", b)
    policy_bank.save_chunk(tmp_path / "bank_00001.npz", _bank(seq="b"))
    got = policy_bank.load([tmp_path])
    assert len(got) == 12 and sorted(set(got.seq)) == ["a", "b"]
    np.testing.assert_array_equal(got.maps[:6], b.maps)
    policy_bank.save_chunk(tmp_path / "bank_00002.npz", _bank(n=2))
    with pytest.raises(ValueError, match="pool sizes"):
        policy_bank.load([tmp_path])
    with pytest.raises(FileNotFoundError, match="no bank chunks"):
        policy_bank.load([tmp_path / "empty"])


def test_fit_learns_what_the_peak_gets_wrong():
    """The best template is marked by an extra input while its map's peak is the lowest:
    ``ml`` loses, and a fitted policy must learn to read the input (a wrong sign would
    drive it to the worst template)."""
    rs = np.random.RandomState(1)
    k, n = 400, 3
    best = rs.randint(n, size=k)
    maps = rs.rand(k, n, 31, 31).astype(np.float32) * 0.5
    maps[np.arange(k), best] *= 0.5                     # the right one peaks lowest
    extra = np.zeros((k, n, 3), np.float32)
    extra[np.arange(k), best, 2] = 1.0
    tiou = np.full((k, n), 0.2, np.float32)
    tiou[np.arange(k), best] = 0.8
    seq = np.where(np.arange(k) < 300, "tr", "ho")
    b = policy_bank.Bank(maps.astype(np.float16), np.ones((k, n), bool), extra, tiou, seq,
                         np.ones((k, n, 4), np.float32))
    net = policy.PolicyNet(n_extra=3, softmax=True)
    base = policy_bank.choice_iou(b)
    assert base["ml"] == pytest.approx(0.2, abs=1e-6)
    res = policy_bank.fit(b, net, steps=150, lr=0.03, batch=64, holdout=["ho"], eval_every=50,
                          progress=False)
    assert [r["step"] for r in res["log"]] == [50, 100, 150]
    ho = b.subset(seq == "ho")
    assert policy_bank.choice_iou(ho, res["best"], net)["policy"] > 0.75
    res = policy_bank.fit(b, net, steps=150, lr=3e-3, batch=64, holdout=["ho"], eval_every=150,
                          progress=False, optimizer="adam")
    assert policy_bank.choice_iou(ho, res["best"], net)["policy"] > 0.75
    with pytest.raises(ValueError, match="optimizer"):
        policy_bank.fit(b, net, 1, progress=False, optimizer="sgd")
    with pytest.raises(ValueError, match="no training decisions"):
        policy_bank.fit(b, net, 1, holdout=["tr", "ho"], progress=False)


def test_collect_refuses_bad_settings_before_writing_anything(tmp_path):
    cfg = load_config(str(ROOT / "experiments/configs/policy_smoke.py"), [])
    for n in (0, -1, 1.5):
        with pytest.raises(InputError, match="rollouts must be a whole number >= 1"):
            policy_bank.collect(cfg, str(tmp_path / "b0"), str(tmp_path), n, progress=False)
    cfg.matcher = "bogus"
    with pytest.raises(InputError, match="bogus"):
        policy_bank.collect(cfg, str(tmp_path / "b1"), str(tmp_path), 1, progress=False)
    cfg.matcher = "ncc"                             # no sequences there: no folder left behind
    from rdt_jax.datasets import DatasetError
    with pytest.raises(DatasetError, match="sequence path does not exist"):
        policy_bank.collect(cfg, str(tmp_path / "b2"), str(tmp_path / "nodata"), 1, progress=False)
    assert not any((tmp_path / d).exists() for d in ("b0", "b1", "b2"))


def test_collect_resumes_and_fit_cli_writes_weights(tmp_path, monkeypatch, capsys):
    data = synthetic_sequences(tmp_path / "data")
    cfg = load_config(str(ROOT / "experiments/configs/policy_smoke.py"), ["policy_softmax=True"])
    work = tmp_path / "bank"
    cfg.rollout_mode = "vmap"
    r = policy_bank.collect(cfg, str(work), str(data), 1, progress=False)
    assert r["chunks"] == 1 and (work / "bank_00000.npz").is_file()
    first = (work / "bank_00000.npz").read_bytes()
    cfg.rollout_mode = "map"                       # same decisions: resumes under the other mode
    (work / "bank_00001.npz.tmp").write_bytes(b"PK\x03\x04 cut")   # a killed write's leftovers,
    (work / "bank_00001.tmp.npz").write_bytes(b"PK\x03\x04 cut")   # in both naming styles
    r = policy_bank.collect(cfg, str(work), str(data), 2, progress=False)
    assert (work / "bank_00001.npz").is_file() and (work / "bank_00000.npz").read_bytes() == first
    cfg.seed = 5                                   # another config: refused, not mixed in
    with pytest.raises(InputError, match="another config"):
        policy_bank.collect(cfg, str(work), str(data), 3, progress=False)
    # a bank with decisions for the CLI's fit (the synthetic rollouts may hold few)
    policy_bank.save_chunk(work / "bank_00002.npz", _bank(k=40, n=4))
    policy_bank.save_chunk(work / "bank_00003.npz", _bank(k=20, n=4, seq="b"))
    out = tmp_path / "p.npz"
    p = run_script(ROOT / "experiments/policy_bank.py", "fit", "--bank", work, "--out", out,
                   "--steps", "4", "--batch", "8", "--holdout", "b", "policy_softmax=True",
                   "policy_extra=6", cwd=ROOT)
    assert p.returncode == 0, p.stderr
    meta, m, pp = weights.load(out)
    assert pp is not None and meta["policy_kwargs"] == {"n_extra": 6, "softmax": True}
    assert meta["holdout"] == ["b"] and meta["steps"] == 4
    # the errors, through the script's main in this process (one line on stderr, exit 2)
    script = load_module(ROOT / "experiments/policy_bank.py")

    def fit_error(*args):
        monkeypatch.setattr(sys, "argv", ["policy_bank.py", "fit", *map(str, args)])
        rc = script.main()
        err = capsys.readouterr().err
        assert rc == 2 and err.startswith("error:") and len(err.strip().splitlines()) == 1, (rc, err)
        return err
    fit_error("--bank", tmp_path / "nothing", "--out", out)
    assert "nope" in fit_error("--bank", work, "--out", out, "--holdout", "a,nope")
    assert "matcher=ncc" in fit_error("--bank", work, "--out", out, "matcher=xcorr")


def test_informative_keeps_decisions_whose_rewards_spread():
    tiou = np.array([[0.5, 0.7, np.nan],      # spread 0.2: kept
                     [0.5, 0.5, 0.9],         # slot 2 empty: spread 0, dropped
                     [0.5, np.nan, 0.9],      # one finite valid reward: dropped
                     [0.3, 0.3005, 0.0]])     # spread 5e-4 < 1e-3 (slot 2 empty): dropped
    valid = np.array([[1, 1, 0], [1, 1, 0], [1, 1, 0], [1, 1, 0]], bool)
    np.testing.assert_array_equal(policy_bank.informative(tiou, valid), [True, False, False, False])
    np.testing.assert_array_equal(policy_bank.informative(tiou, valid, 1e-4), [True, False, False, True])
    assert policy_bank.informative(np.zeros((0, 3)), np.zeros((0, 3), bool)).shape == (0,)


def test_features_are_the_trackers_inputs_per_decision():
    import jax.numpy as jnp
    rs = np.random.RandomState(3)
    k, n = 5, 4
    b = _bank(k, n)._replace(extra=rs.rand(k, n, 3).astype(np.float32),
                              boxes=(rs.rand(k, n, 4) * [100, 80, 20, 20] + [0, 0, 5, 5]).astype(np.float32))
    assert policy_bank.features(b, policy.PolicyNet(n_extra=3)) is b.extra
    net = policy.PolicyNet(n_extra=5)
    f = policy_bank.features(b, net)
    assert f.shape == (k, n, 5)
    for i in range(k):
        want = policy.net_features(net, jnp.asarray(b.extra[i]), jnp.asarray(b.maps[i], jnp.float32),
                                   jnp.asarray(b.boxes[i]), jnp.asarray(b.valid[i]))
        np.testing.assert_allclose(f[i], np.asarray(want), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(f[..., :3], b.extra)        # the base inputs come first
    # against what a tracker step fed its net: a bank of that state, tiled past one chunk
    from rdt_jax import synthetic
    from rdt_jax.api import Tracker
    sq = synthetic.make_sequence(2, n_frames=8, size=(160, 120), target_size=(24, 24))
    t = Tracker(matcher="ncc", variant="ml", pool_size=4, interval=2)
    t.policy_net = net
    t.init(sq.frame(0), sq.gt[0])
    for i in range(1, 8):
        t.update(sq.frame(i))
    info = t.info
    assert int(np.asarray(info.valid).sum()) >= 3
    reps = 4100                                                 # features work in chunks of 4096
    tile = lambda a, dt=np.float32: np.repeat(np.asarray(a, dt)[None], reps, 0)
    real = policy_bank.Bank(tile(info.maps), tile(info.valid, bool), tile(np.asarray(info.extra)[:, :3]),
                            tile(np.zeros(4)), np.array(["s"] * reps), tile(info.boxes))
    got = policy_bank.features(real, net)
    assert got.shape == (reps, 4, 5)
    np.testing.assert_allclose(got, tile(info.extra), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="collect it again"):
        policy_bank.features(b._replace(boxes=np.full_like(b.boxes, np.nan)), net)
    with pytest.raises(ValueError, match="at most 6"):
        policy_bank.features(b, policy.PolicyNet(n_extra=7))
