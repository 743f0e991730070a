"""experiments/lookahead.py: branches that choose each template, the labels, the banks."""
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

from experiments import lookahead as la  # noqa: E402
from rdt_jax import policy_bank, synthetic  # noqa: E402
from rdt_jax.api import Tracker  # noqa: E402


@pytest.fixture(scope="module")
def raw():
    seq = synthetic.make_sequence(3, n_frames=40)
    t = Tracker(matcher="ncc", variant="ml", interval=5)
    return seq, t, la.collect_sequence(t, seq, 4, 2, 0, 0.0)


def test_collect_shapes_and_branches(raw):
    seq, t, r = raw
    K = len(r["t"])
    assert K > 3
    assert r["maps"].shape == (K, 4, 31, 31) and r["future"].shape == (K, 4, 4)
    assert r["extra"].shape == (K, 4, 3) and r["boxes"].shape == (K, 4, 4)
    assert np.all(r["t"] % 2 == 0) and np.all(r["t"] + 4 <= len(seq))
    assert np.all(r["valid"].sum(1) >= 2)
    # every template in the pool has a branch, an empty slot none
    np.testing.assert_array_equal(np.isfinite(r["future"][..., 0]), r["valid"])
    # every branch's first frame is the box of the template it forced (so each branch took
    # its own template, ml's own branch included)
    from rdt_jax import metrics, tracker
    for j, k in enumerate(r["t"]):
        for i in np.flatnonzero(r["valid"][j]):
            b = np.asarray(tracker.cxcywh_to_xywh(r["boxes"][j, i]), np.float64)
            want = metrics.iou(b[None], np.asarray(seq.gt[k], np.float64)[None])[0]
            np.testing.assert_allclose(r["future"][j, i, 0], want, atol=1e-4)
    assert np.nanmax(np.abs(r["future"][:, 0, 0] - r["future"][:, 1, 0])) > 1e-3   # they differ
    assert r["track_iou"][0] == 1.0 and np.all(r["track_iou"] <= 1.0)


def test_a_forced_branch_of_mls_choice_retraces_the_trajectory(raw):
    """The branch rule (oracle given a template's box, then ml) reproduces ml's own frames
    when it is handed ml's choice: the branches are the trajectory the choice would give."""
    from rdt_jax import tracker
    seq, _, r = raw
    t = Tracker(matcher="ncc", variant="ml", interval=5)
    images = [seq.frame(i) for i in range(len(seq))]
    gt = np.asarray(seq.gt, np.float64)
    t.init(images[0], seq.gt[0])
    k0 = int(r["t"][0])
    for k in range(1, k0):
        t.update(images[k])
    before = t.state
    t.update(images[k0])
    box = np.asarray(tracker.cxcywh_to_xywh(t.info.boxes), np.float64)[int(t.info.chosen)]
    f, picked = la.future_ious(t, images, gt, before, k0, box, 4, t.config, t.config.replace(variant="oracle"))
    assert picked == int(t.info.chosen)
    np.testing.assert_allclose(f, r["track_iou"][k0:k0 + 4])
    j = 0                                   # and it is what collect stored for that choice
    np.testing.assert_allclose(r["future"][j, r["chosen"][j]], f)


def test_spread_filter_truncation_and_missing_ground_truth():
    seq = synthetic.make_sequence(3, n_frames=40)
    seq.valid = seq.valid.copy()
    seq.valid[21:23] = False                # no ground truth on frames 21-22
    t = Tracker(matcher="ncc", variant="ml", interval=5)
    r = la.collect_sequence(t, seq, 4, 2, 30, 0.0)
    assert len(r["track_iou"]) == 30 and np.all(r["t"] + 4 <= 30)
    assert not np.isin(r["t"], [22]).any()              # a state needs its frame's ground truth
    j = np.flatnonzero(r["t"] == 20)
    assert len(j) == 1                                  # its horizon holds the missing frames
    assert np.isnan(r["future"][j[0], 0, 1:3]).all()
    assert np.isfinite(la.labels(r, 4)[1][j[0], 0])
    strict = la.collect_sequence(Tracker(matcher="ncc", variant="ml", interval=5), seq, 4, 2, 30, 0.02)
    assert set(strict["t"]) < set(r["t"])              # a larger spread keeps fewer states

def test_labels_and_rules_by_hand():
    fut = np.array([[[0.9, 0.1, 0.1], [0.5, 0.9, 0.9], [np.nan] * 3],
                    [[0.2, np.nan, 0.4], [0.6, 0.6, 0.6], [0.1, 0.1, 0.1]]])
    valid = np.array([[1, 1, 0], [1, 1, 1]], bool)
    raw = {"future": fut, "valid": valid, "chosen": np.array([1, 2])}
    frame, q = la.labels(raw, 3)
    np.testing.assert_allclose(frame, [[0.9, 0.5, np.nan], [0.2, 0.6, 0.1]])
    np.testing.assert_allclose(q, [[1.1 / 3, 2.3 / 3, np.nan], [0.3, 0.6, 0.1]])   # NaN left out
    np.testing.assert_allclose(la.labels(raw, 1)[1], frame)
    ch = la.rule_choices(raw, frame, q)
    assert ch["best_frame"].tolist() == [0, 1] and ch["best_q"].tolist() == [1, 1]
    assert ch["ml"].tolist() == [1, 2] and ch["single"].tolist() == [0, 0]
    res = la.analyse({"s": raw}, 3)
    assert res["states"] == 2
    np.testing.assert_allclose(res["rules"]["ml"]["frame"], (0.5 + 0.1) / 2)
    np.testing.assert_allclose(res["rules"]["best_q"]["q"], (2.3 / 3 + 0.6) / 2)
    assert res["rules"]["single"]["initial"] == 1.0 and res["rules"]["best_q"]["initial"] == 0.0
    assert res["agree_best_frame_best_q"] == 0.5
    assert res["best_q_initial_where_best_frame_is_not"] == 0.0
    with pytest.raises(ValueError, match="exceeds"):
        la.labels(raw, 4)


def test_banks_load_as_policy_banks_and_cli(raw, tmp_path, capsys):
    seq, _, r = raw
    work = tmp_path / "w"
    (work / "raw").mkdir(parents=True)
    np.savez(work / "raw" / "s.npz", **r)
    (work / "lookahead.json").write_text('{"matcher": "ncc", "horizon": 4}')
    assert la.main(["bank", "--workdir", str(work), "--horizon", "3", "--matcher", "ncc"]) == 0
    for kind in ("q", "frame"):
        b = policy_bank.load([str(work / f"bank_{kind}")])
        assert len(b) > 0 and b.maps.shape[1:] == (4, 31, 31) and set(b.seq) == {"s"}
        assert np.all(np.isfinite(b.tiou[b.valid]))
    frame, q = la.labels(r, 3)
    bq = policy_bank.load([str(work / "bank_q")])
    assert len(bq) == len(q)                 # every state's labels spread here
    np.testing.assert_allclose(bq.tiou, q, rtol=1e-6)
    assert la.main(["analyse", "--workdir", str(work), "--horizon", "3"]) == 0
    assert (work / "analysis_3.json").is_file()
    assert "states, horizon 3" in capsys.readouterr().out
    assert la.main(["analyse", "--workdir", str(tmp_path / "none")]) == 2
    assert la.main(["bank", "--workdir", str(work), "--horizon", "9"]) == 2
    assert "exceeds" in capsys.readouterr().err
    assert len(policy_bank.load([str(work / "bank_q")])) == len(bq)      # the bank is kept
    (work / "raw" / "bad.npz").write_bytes(b"not a zip")
    assert la.main(["analyse", "--workdir", str(work)]) == 2
    assert "not a collected sequence" in capsys.readouterr().err


def test_phase_and_joined_folders(raw, tmp_path):
    seq, _, r = raw
    r1 = la.collect_sequence(Tracker(matcher="ncc", variant="ml", interval=5), seq, 4, 2, 0, 0.0, phase=1)
    assert len(r1["t"]) and np.all(r1["t"] % 2 == 1)
    np.testing.assert_array_equal(r1["track_iou"], r["track_iou"])      # the same trajectory
    for d, x, meta in (("a", r, '{"matcher": "ncc"}'), ("b", r1, '{"matcher": "ncc", "phase": 1}'),
                       ("c", r1, '{"matcher": "xcorr"}')):
        (tmp_path / d / "raw").mkdir(parents=True)
        np.savez(tmp_path / d / "raw" / "s.npz", **x)
        (tmp_path / d / "lookahead.json").write_text(meta)
    both = la.load_raws([tmp_path / "a", tmp_path / "b", tmp_path / "b"])["s"]     # b once
    assert len(both["t"]) == len(r["t"]) + len(r1["t"])
    np.testing.assert_array_equal(both["future"][len(r["t"]):], r1["future"])
    assert len(la.load_raws([tmp_path / "a", tmp_path / "a"])["s"]["t"]) == len(r["t"])
    from rdt_jax.errors import InputError
    with pytest.raises(InputError, match="other settings"):
        la.load_raws([tmp_path / "a", tmp_path / "c"])
    assert la.main(["collect", "--workdir", str(tmp_path / "c"), "--phase", "4"]) == 2
