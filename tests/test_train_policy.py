"""Policy training loop: a smoke run on synthetic sequences, resumed from its checkpoint."""
import sys
from pathlib import Path

import numpy as np
import pytest

from rdt_jax import synthetic, train_policy, weights

ROOT = Path(__file__).resolve().parents[1]
WEIGHTS = ROOT / "rdt_jax" / "weights"
sys.path.insert(0, str(ROOT / "experiments"))
from common import load_config  # noqa: E402
from conftest import synthetic_sequences  # noqa: E402


def _synthetic_data(tmp_path):
    return synthetic_sequences(tmp_path / "data")


def test_default_and_paper_configs_hold_the_papers_numbers():
    c = load_config(str(ROOT / "experiments/configs/policy.py"), [])
    assert (c.lr, c.beta, c.replay_success, c.replay_failure, c.replay_samples, c.min_len,
            c.max_len, c.pool_size, c.interval) == (1e-4, 0.95, 5000, 5000, 40, 30, 300, 4, 50)
    assert (c.policy_softmax, c.reward, c.policy_extra) == (False, "episode", 0)   # the paper's policy
    p = load_config(str(ROOT / "experiments/configs/policy_paper.py"), [])
    assert p.episodes == 50_000 and {**p.to_dict(), "episodes": c.episodes,
                                   "snapshot_every": c.snapshot_every} == c.to_dict()
    from configs import splits      # policies train on the training split only
    assert set(c.train_sequences) == set(splits.TRAIN) and not set(c.train_sequences) & set(splits.VALIDATION)
    assert "validation_sequences" not in c       # (never read; evaluation: internal_comparison.py)


def test_a_learned_matcher_without_weights_is_refused_before_anything_is_written(tmp_path):
    from rdt_jax.errors import InputError
    cfg = load_config(str(ROOT / "experiments/configs/policy_smoke.py"), ["matcher=ycnn"])
    data = str(_synthetic_data(tmp_path))
    with pytest.raises(InputError, match="matcher ycnn has no trained weights: give matcher_weights=FILE"):
        train_policy.train(cfg, str(tmp_path / "run"), data, progress=False)
    # another matcher's file, a policy-only file: refused as Tracker refuses them, not
    # failing inside the first rollout
    for name, file, msg in (("xcorr", "xcorr_nano.npz", "is for matcher 'xcorr_nano', not 'xcorr'"),
                            ("xcorr_nano", "policy_xcorr_nano.npz", "holds no matcher parameters")):
        cfg = load_config(str(ROOT / "experiments/configs/policy_smoke.py"),
                          [f"matcher={name}", f"matcher_weights={WEIGHTS / file}"])
        with pytest.raises(InputError, match=msg):
            train_policy.train(cfg, str(tmp_path / "run"), data, progress=False)
    assert not (tmp_path / "run").exists()


def test_smoke_sequences_are_the_smoke_configs_training_sequences(tmp_path):
    from rdt_jax import datasets
    root = synthetic.write_smoke_sequences(tmp_path / "d", n_frames=12)
    cfg = load_config(str(ROOT / "experiments/configs/policy_smoke.py"), [])
    assert sorted(p.name for p in root.iterdir()) == sorted(cfg.train_sequences)
    seq = datasets.load_sequence(root / "syn1")
    assert len(seq) == 12 and seq.frame(0).shape == (96, 128, 3)


def test_smoke_run_and_resume(tmp_path, monkeypatch):
    data = _synthetic_data(tmp_path)
    cfg = load_config(str(ROOT / "experiments/configs/policy_smoke.py"), ["episodes=2"])
    seen, real = [], train_policy.reinforce.update

    def spy(ts, ro, opt, beta, samples, net, dropout=True):
        seen.append(dropout)
        return real(ts, ro, opt, beta, samples, net, dropout)
    monkeypatch.setattr(train_policy.reinforce, "update", spy)
    r1 = train_policy.train(cfg, str(tmp_path / "run"), str(data), progress=False)
    assert r1["episodes"] == 2 and r1["updates"] == 1
    assert seen == [True]                  # the paper's dropout in the update by default
    cfg.episodes = 4
    r2 = train_policy.train(cfg, str(tmp_path / "run"), str(data), progress=False)
    assert r2["episodes"] == 4 and r2["updates"] == 2       # resumed, not restarted
    meta, m, p = weights.load(r2["weights"])
    assert m is None and p is not None and meta["matcher"] == "ncc"
    log = (tmp_path / "run" / "log.jsonl").read_text().strip().splitlines()
    assert len(log) == 2
    snaps = sorted(p.name for p in (tmp_path / "run" / "snapshots").glob("*.npz"))
    assert snaps == ["policy_ncc_ep00002.npz", "policy_ncc_ep00004.npz"]   # one per update
    assert weights.load(tmp_path / "run" / "snapshots" / snaps[0])[0]["episodes"] == 2
    # the same 4 episodes in one go: the resumed run drew the same episodes, and ends with
    # the same policy (the host random stream is checkpointed with the state)
    r3 = train_policy.train(cfg, str(tmp_path / "one"), str(data), progress=False)
    one = (tmp_path / "one" / "log.jsonl").read_text().strip().splitlines()
    import json
    assert [json.loads(a)["seq"] for a in one] == [json.loads(a)["seq"] for a in log]
    import jax
    for a, b in zip(jax.tree_util.tree_leaves(weights.load(r2["weights"])[2]),
                    jax.tree_util.tree_leaves(weights.load(r3["weights"])[2])):
        np.testing.assert_array_equal(a, b)


def test_letterbox_keeps_boxes_on_the_target():
    s = synthetic.make_sequence(3, n_frames=3, size=(200, 100), target_size=(20, 20))
    c = train_policy.letterbox(s, (100, 100))
    assert c.frames.shape == (3, 100, 100, 3)
    np.testing.assert_allclose(c.gt[0, 2:], s.gt[0, 2:] * 0.5)
    np.testing.assert_allclose(c.gt[0, 1], s.gt[0, 1] * 0.5 + 25)
    assert train_policy.bucket(49) == 50 and train_policy.bucket(51) == 100 and train_policy.bucket(301) == 400


def test_augment_canvas_reverses_and_mirrors_frames_with_their_boxes():
    s = synthetic.make_sequence(4, n_frames=5, size=(64, 48), target_size=(10, 8))
    c = train_policy.letterbox(s, (64, 48))
    c.gt[2] = np.nan                                       # an invalid frame stays invalid
    rs = np.random.RandomState(0)
    assert train_policy.augment_canvas(rs, c, 0.0, 0.0) is c
    r = train_policy.augment_canvas(rs, c, 1.0, 0.0)
    assert r.name == c.name + "~r"
    np.testing.assert_array_equal(r.frames, c.frames[::-1])
    np.testing.assert_array_equal(r.gt, c.gt[::-1])
    f = train_policy.augment_canvas(rs, c, 0.0, 1.0)
    assert f.name == c.name + "~f" and f.frames.shape == c.frames.shape
    np.testing.assert_array_equal(f.frames[:, :, 0], c.frames[:, :, -1])
    x, y, w, h = c.gt[0]
    np.testing.assert_allclose(f.gt[0], [64 - x - w, y, w, h])
    # the mirrored box covers the mirrored target: the same pixels as the original box
    xi, yi, wi, hi = (int(round(v)) for v in c.gt[0])
    np.testing.assert_array_equal(c.frames[0, yi:yi + hi, xi:xi + wi][:, ::-1],
                                  f.frames[0, yi:yi + hi, 64 - xi - wi:64 - xi])
    assert np.isnan(f.gt[2]).all() and np.isnan(train_policy.augment_canvas(rs, c, 1.0, 1.0).gt[2]).all()
    assert not np.isnan(c.gt[0]).any()                     # the input is left as it was


def test_smoke_run_frame_iou_reward(tmp_path, monkeypatch):
    data = _synthetic_data(tmp_path)
    cfg = load_config(str(ROOT / "experiments/configs/policy_smoke.py"),
                      ["episodes=2", "reward=iou", "iou_steps=3", "policy_softmax=True",
                       "iou_replay=4", "reverse_prob=1.0", "flip_prob=1.0", "policy_dropout=False"])
    seen, real = [], train_policy.reinforce.update_frame_iou

    def spy(ts, ro, opt, net, dropout=True, *a, **k):
        seen.append(dropout)
        return real(ts, ro, opt, net, dropout, *a, **k)
    monkeypatch.setattr(train_policy.reinforce, "update_frame_iou", spy)
    r = train_policy.train(cfg, str(tmp_path / "run"), str(data), progress=False)
    assert r["episodes"] == 2 and r["updates"] == 3        # 3 optimiser steps on one rollout
    assert seen == [False] * 3                             # policy_dropout=False reaches the update
    import json
    logged = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert logged and all(rec["seq"].endswith("~rf") for rec in logged)   # reversed and mirrored
    assert weights.load(r["weights"])[0]["policy_kwargs"]["softmax"] is True
    assert (tmp_path / "run" / "snapshots" / "policy_ncc_ep00002.npz").is_file()


def test_init_policy_fine_tunes_from_a_file(tmp_path):
    import jax
    import pytest
    from rdt_jax import policy
    from rdt_jax.errors import InputError
    net = policy.PolicyNet()
    p = jax.tree_util.tree_map(lambda x: x + 0.5, policy.init_policy(jax.random.PRNGKey(5), net))
    f = weights.save(tmp_path / "p.npz", "ncc", {}, None, policy_params=p, kind="policy",
                     policy_kwargs={"n_extra": 0, "softmax": False})
    assert train_policy.init_policy_params("", net) is None
    got = train_policy.init_policy_params(str(f), net)
    for a, b in zip(jax.tree_util.tree_leaves(p), jax.tree_util.tree_leaves(got)):
        np.testing.assert_allclose(a, b, atol=2e-3)            # float16 storage
    with pytest.raises(InputError, match="policy options"):
        train_policy.init_policy_params(str(f), policy.PolicyNet(n_extra=3))
    # a run with no checkpoint starts from the file (0 episodes: the export is the start)
    data = _synthetic_data(tmp_path)
    cfg = load_config(str(ROOT / "experiments/configs/policy_smoke.py"),
                      ["episodes=0", f"init_policy={f}"])
    r = train_policy.train(cfg, str(tmp_path / "run"), str(data), progress=False)
    out = weights.load(r["weights"])[2]
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(out)):
        np.testing.assert_allclose(a, b, atol=2e-3)


def test_cli_bad_init_policy_is_one_line_exit_2(tmp_path):
    import subprocess
    data = _synthetic_data(tmp_path)
    r = subprocess.run([sys.executable, str(ROOT / "experiments/train_policy.py"),
                        "--config", str(ROOT / "experiments/configs/policy_smoke.py"),
                        "--workdir", str(tmp_path / "run"), "--data", str(data),
                        f"init_policy={tmp_path / 'missing.npz'}"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr[-2000:]
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "not found" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "run").exists()              # read before anything is written


def test_tracker_config_takes_the_pool_rules_from_the_policy_config():
    """``scale_from``, ``admit_from`` and ``template_mix`` reach the tracker the policy is
    trained under; the shipped config keeps the paper's rule."""
    base = load_config(str(ROOT / "experiments/configs/policy.py"), [])
    t = train_policy.tracker_config(base)
    assert (t.scale_from, t.admit_from, t.template_mix, t.variant) == ("chosen", "box", 0.0, "rdt")
    cfg = load_config(str(ROOT / "experiments/configs/policy.py"),
                      ["scale_from=blend", "admit_from=initial", "template_mix=0.5", "interval=20"])
    t = train_policy.tracker_config(cfg)
    assert (t.scale_from, t.admit_from, t.template_mix, t.interval) == ("blend", "initial", 0.5, 20)


def test_bad_settings_are_refused_before_anything_is_written(tmp_path):
    import pytest
    from rdt_jax.errors import InputError
    smoke = str(ROOT / "experiments/configs/policy_smoke.py")
    for override, msg in [("batch=0", "batch must be an integer >= 1"),
                          ("episodes=3", r"episodes \(3\) must be a multiple of batch \(2\)"),
                          ("ckpt_every=0", "ckpt_every must be"),
                          ("lr=-1.0", "lr must be positive"),
                          ("beta=1.5", "beta must be in"),
                          ("reward=bogus", "reward must be one of episode, iou"),
                          ("drift_kind=bogus", "drift_kind must be one of"),
                          ("rollout_mode=fast", "rollout_mode must be one of"),
                          ("canvas=(5, 5)", "canvas must be"),
                          ("pool_size=0", "pool_size must be"),
                          ("seed=-1", "seed must be in"),
                          ("policy_extra=8", r"policy_extra must be in \[0, 7\]"),
                          ("flip_prob=1.5", r"flip_prob must be in \[0, 1\]"),
                          ("reverse_prob=-0.1", "reverse_prob must be in"),
                          ("lr=1e999", "lr must be a finite number, got inf"),   # Python reads inf
                          ("appearance_drift=1e999", "appearance_drift must be a finite number"),
                          ("policy_init_gain=1.0", "policy_init_gain reads the is-initial input: "
                                                   "it needs policy_extra >= 1")]:
        cfg = load_config(smoke, [override])
        with pytest.raises(InputError, match=msg):
            train_policy.train(cfg, str(tmp_path / "run"), str(tmp_path), progress=False)
    cfg = load_config(smoke, ["min_len=30", "max_len=10"])
    with pytest.raises(InputError, match=r"min_len \(30\) must not exceed max_len \(10\)"):
        train_policy.check_config(cfg)
    with pytest.raises(InputError, match="training sequences not found in .*: syn1, syn2"):
        train_policy.train(load_config(smoke, []), str(tmp_path / "run"), str(tmp_path / "none"),
                           progress=False)
    assert not (tmp_path / "run").exists()
    f = tmp_path / "afile"
    f.write_text("")
    data = _synthetic_data(tmp_path)
    with pytest.raises(InputError, match="is a file"):
        train_policy.train(load_config(smoke, []), str(f), str(data), progress=False)
    # overrides of another type than the key's default, unknown keys, a missing config file
    for override, msg in [("episodes=abc", "episodes=abc: expected int"),
                          ("episodes=4.5", "expected int"), ("lr=abc", "expected float"),
                          ("policy_softmax=yes", "expected bool"), ("canvas=5", "expected tuple"),
                          ("episodez=4", "unknown config key 'episodez'"),
                          ("episodes", "must be key=value")]:
        with pytest.raises(InputError, match=msg):
            load_config(smoke, [override])
    assert load_config(smoke, ["lr=1"]).lr == 1.0 and load_config(smoke, ["canvas=[64, 48]"]).canvas == (64, 48)
    assert load_config(smoke, ["init_policy=None"]).init_policy is None     # "no file", as before
    with pytest.raises(InputError, match="no config file"):
        load_config(str(tmp_path / "missing.py"), [])


def test_a_resume_with_other_settings_is_refused(tmp_path):
    import json
    import pytest
    from rdt_jax.errors import InputError
    data = _synthetic_data(tmp_path)
    smoke = str(ROOT / "experiments/configs/policy_smoke.py")
    train_policy.train(load_config(smoke, ["episodes=2"]), str(tmp_path / "run"), str(data),
                       progress=False)
    saved = (tmp_path / "run" / "config.json").read_text()
    for extra, named in [(["lr=0.5"], "lr=0.0001 \\(now 0.5\\)"),
                         (["seed=7", "batch=1"], "batch=2 \\(now 1\\), seed=0 \\(now 7\\)"),
                         (["replay_success=60"], "replay_success=50")]:
        with pytest.raises(InputError, match=f"holds a run started with {named}"):
            train_policy.train(load_config(smoke, ["episodes=4", *extra]), str(tmp_path / "run"),
                               str(data), progress=False)
    assert (tmp_path / "run" / "config.json").read_text() == saved     # the run's own record
    # a run older than a key: resumed only with the value it was made with
    old = json.loads(saved)
    old.pop("stale_initial")
    (tmp_path / "run" / "config.json").write_text(json.dumps(old))
    with pytest.raises(InputError, match="holds a run started with stale_initial=0 \\(now 5\\)"):
        train_policy.train(load_config(smoke, ["episodes=4", "stale_initial=5"]), str(tmp_path / "run"),
                           str(data), progress=False)
    (tmp_path / "run" / "config.json").write_text(saved)
    # a checkpoint that does not fit (its record gone) is one line too
    (tmp_path / "run" / "config.json").unlink()
    with pytest.raises(InputError, match="does not fit this config"):
        train_policy.train(load_config(smoke, ["episodes=4", "replay_success=60"]),
                           str(tmp_path / "run"), str(data), progress=False)
    # going on for longer is what resuming is for
    r = train_policy.train(load_config(smoke, ["episodes=4", "snapshot_every=0"]), str(tmp_path / "run"),
                           str(data), progress=False)
    assert r["episodes"] == 4 and json.loads((tmp_path / "run" / "config.json").read_text())["episodes"] == 4


def test_a_second_ctrl_c_abandons_the_rollout_but_not_an_update(tmp_path, monkeypatch):
    """The update donates the training state, so only a rollout can be abandoned: a second
    signal during a rollout stops at once (checkpoint and weights of the last update); one
    during an update stops after it."""
    import os
    import signal
    from rdt_jax import reinforce
    data = _synthetic_data(tmp_path)
    smoke = str(ROOT / "experiments/configs/policy_smoke.py")
    for where, want_updates in (("rollout", 1), ("update", 1)):
        real = getattr(reinforce, where)
        calls = []

        def twice(*a, real=real, where=where, **k):
            calls.append(1)
            out = real(*a, **k)
            if (where == "rollout" and len(calls) == 2) or (where == "update" and len(calls) == 1):
                os.kill(os.getpid(), signal.SIGINT)
                os.kill(os.getpid(), signal.SIGINT)
            return out
        monkeypatch.setattr(reinforce, where, twice)
        before = signal.getsignal(signal.SIGINT)
        r = train_policy.train(load_config(smoke, ["episodes=6"]), str(tmp_path / where), str(data),
                               progress=False)
        monkeypatch.undo()
        assert r["interrupted"] and r["updates"] == want_updates and r["episodes"] == 2, (where, r)
        assert signal.getsignal(signal.SIGINT) is before
        assert weights.load(r["weights"])[0]["updates"] == 1
    # the abandoned rollout's draws were put back: going on gives the uninterrupted run's episodes
    rest = train_policy.train(load_config(smoke, ["episodes=4"]), str(tmp_path / "rollout"), str(data),
                              progress=False)
    one = train_policy.train(load_config(smoke, ["episodes=4"]), str(tmp_path / "one"), str(data),
                             progress=False)
    assert rest["episodes"] == 4 and not rest["interrupted"]
    import json
    seqs = [[json.loads(ln)["seq"] for ln in (tmp_path / d / "log.jsonl").read_text().splitlines()]
            for d in ("rollout", "one")]
    assert seqs[0] == seqs[1]


def test_host_rng_takes_every_allowed_seed_and_differs_by_seed_and_step():
    """Seeds up to 2**32 - 1 pass ``check_config``; the host stream takes all of them (a
    seed times 100003 past 2**32 used to fail once the run had started)."""
    rs = train_policy.host_rng(2 ** 32 - 1, 7)
    assert 0 <= rs.randint(10) < 10
    draw = lambda seed, step: train_policy.host_rng(seed, step).randint(1 << 30, size=4).tolist()
    assert draw(0, 3) == draw(0, 3)
    assert draw(0, 3) != draw(0, 4) and draw(0, 3) != draw(1, 3)
    # the stream of the seeds runs used before is unchanged
    assert draw(2, 5) == np.random.RandomState(2 * 100003 + 5).randint(1 << 30, size=4).tolist()


def test_a_signal_during_the_setup_stops_before_the_first_rollout(tmp_path, monkeypatch):
    """Ctrl-C while the run loads and compiles (before its loop's handler) only sets the
    flag: no KeyboardInterrupt from inside JAX, no rollout, the run written as it stands,
    and the caller's handler back afterwards."""
    import os
    import signal
    data = _synthetic_data(tmp_path)
    cfg = load_config(str(ROOT / "experiments/configs/policy_smoke.py"), ["episodes=2"])
    check = train_policy.check_config

    def check_then_signal(c):
        check(c)
        os.kill(os.getpid(), signal.SIGINT)        # arrives during the setup
    monkeypatch.setattr(train_policy, "check_config", check_then_signal)
    before = signal.getsignal(signal.SIGINT)
    r = train_policy.train(cfg, str(tmp_path / "run"), str(data), progress=False)
    assert r["interrupted"] and r["episodes"] == 0 and r["updates"] == 0
    assert not (tmp_path / "run" / "log.jsonl").read_text().strip()        # no rollout
    assert signal.getsignal(signal.SIGINT) is before


def test_a_diverging_run_stops_before_saving_and_a_truncated_checkpoint_is_passed_over(tmp_path):
    """lr=1e30: the second update's weights are not finite (the first moves the zero-started
    output layer only so far), so the run stops with one ``TrainingDiverged`` (an
    InputError) before saving that update: the first update's checkpoint is the last, and
    finite; no policy file is written. A finished run whose newest checkpoint lost bytes (a run killed
    while writing it) resumes from the one before, with a warning, and goes on."""
    import warnings
    import jax
    from rdt_jax.errors import InputError, TrainingDiverged
    data = _synthetic_data(tmp_path)
    cfg = load_config(str(ROOT / "experiments/configs/policy_smoke.py"), ["episodes=4", "lr=1e30"])
    with pytest.raises(TrainingDiverged, match=r"not finite after update 2 \(lr=1e\+30: too large\?\); "
                                               "stopped without saving it: the checkpoint of update 1"):
        train_policy.train(cfg, str(tmp_path / "nan"), str(data), progress=False)
    assert issubclass(TrainingDiverged, InputError)
    assert not list((tmp_path / "nan").glob("*.npz"))
    assert sorted(p.name for p in (tmp_path / "nan" / "ckpt").iterdir()) == ["1"]
    snaps = sorted((tmp_path / "nan" / "snapshots").glob("*.npz"))
    assert [p.name for p in snaps] == ["policy_ncc_ep00002.npz"]
    assert all(np.all(np.isfinite(np.asarray(a))) for a in jax.tree_util.tree_leaves(weights.load(snaps[0])[2]))
    cfg = load_config(str(ROOT / "experiments/configs/policy_smoke.py"), ["episodes=4"])
    train_policy.train(cfg, str(tmp_path / "run"), str(data), progress=False)
    ck = tmp_path / "run" / "ckpt"
    assert sorted(p.name for p in ck.iterdir()) == ["1", "2"]
    f = max((p for p in (ck / "2").rglob("*") if p.is_file() and p.parent.name == "d"),
            key=lambda p: p.stat().st_size)
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    cfg.episodes = 6
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        r = train_policy.train(cfg, str(tmp_path / "run"), str(data), progress=False)
    said = [str(w.message) for w in rec if "cannot be read" in str(w.message)]
    assert len(said) == 1 and "checkpoint 2 in" in said[0] and "resuming from step 1" in said[0], said
    assert r["episodes"] == 6 and r["updates"] == 3                 # 1 restored + 2 new updates
    assert sorted(p.name for p in ck.iterdir()) == ["2", "2.unreadable", "3"]   # step 2 saved anew


def test_letterbox_repeats_an_undecodable_frame_and_says_so(tmp_path):
    """A corrupt frame in a training sequence: the frame before it stands in, with one
    warning naming the sequence and the frame (it was silent)."""
    from rdt_jax import datasets
    s = synthetic.make_sequence(4, n_frames=4, size=(80, 60), target_size=(16, 16), name="cut")
    synthetic.write_sequence(s, tmp_path / "cut")
    frames = sorted((tmp_path / "cut" / "img").iterdir())
    frames[2].write_bytes(frames[2].read_bytes()[:200])
    seq = datasets.load_sequence(tmp_path / "cut")
    with pytest.warns(UserWarning, match=r"cut: 1 frame could not be decoded \(frame 3: .*\); "
                                         "each repeats the frame before it"):
        c = train_policy.letterbox(seq, (80, 60))
    np.testing.assert_array_equal(c.frames[2], c.frames[1])
    assert not np.array_equal(c.frames[3], c.frames[1])
