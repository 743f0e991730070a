"""experiments/switch_signals.py: peak drops, box overlaps and the switching rules, by hand."""
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

from experiments import switch_signals as ss  # noqa: E402
from rdt_jax import synthetic  # noqa: E402
from rdt_jax.api import Tracker  # noqa: E402


def test_peak_drops_from_first_use_and_running_max():
    peaks = np.array([[0.8, 0.0], [0.9, 0.5], [0.6, 0.7], [0.7, 0.4]])
    valid = np.array([[1, 0], [1, 1], [1, 1], [1, 1]], bool)
    ages = np.array([[1, 9], [2, 1], [3, 2], [4, 3]])
    d_first, d_max = ss.peak_drops(peaks, valid, ages)
    np.testing.assert_allclose(d_first[:, 0], [0.0, 0.1, -0.2, -0.1])
    np.testing.assert_allclose(d_max[:, 0], [0.0, 0.0, -0.3, -0.2])
    assert np.isnan(d_first[0, 1])                          # slot 1 not yet in use
    np.testing.assert_allclose(d_first[1:, 1], [0.0, 0.2, -0.1])
    np.testing.assert_allclose(d_max[1:, 1], [0.0, 0.0, -0.3])


def test_pairwise_iou_by_hand():
    b = np.array([[0, 0, 10, 10], [5, 0, 10, 10], [100, 100, 4, 4]], float)
    m = ss.pairwise_iou(b)
    np.testing.assert_allclose(np.diag(m), 1.0)
    np.testing.assert_allclose(m[0, 1], 50 / 150)           # half overlap
    np.testing.assert_allclose(m[1, 0], m[0, 1])
    assert m[0, 2] == 0.0


def _log(peaks, boxes, ious):
    peaks = np.asarray(peaks, float)
    T, N = peaks.shape
    return {"peaks": peaks, "valid": np.ones((T, N), bool), "ages": np.tile(np.arange(1, T + 1)[:, None], (1, N)),
            "boxes": np.asarray(boxes, float), "ious": np.asarray(ious, float)}


def test_outvoted_leaves_the_initial_template_only_when_the_others_agree():
    far, a, a2 = [200, 200, 10, 10], [0, 0, 10, 10], [1, 0, 10, 10]
    # frame 0: the initial box is alone, the other two agree -> their medoid (slot 1, the first)
    # frame 1: all three agree -> stay with the initial template
    log = _log([[0.9, 0.5, 0.4], [0.9, 0.5, 0.4]],
               [[far, a, a2], [a, a, a2]], [[0.0, 0.8, 0.7], [0.8, 0.8, 0.7]])
    c = ss.choices(log)
    assert list(c["outvoted 0.5"]) == [1, 0]
    assert list(c["ml"]) == [0, 0] and list(c["single"]) == [0, 0] and list(c["oracle"]) == [1, 0]
    r = ss.score({"s": log})
    assert r["oracle"]["iou"] >= max(v["iou"] for v in r.values()) - 1e-12
    np.testing.assert_allclose(r["outvoted 0.5"]["iou"], 0.8)      # (0.8 + 0.8) / 2
    np.testing.assert_allclose(r["single"]["iou"], 0.4)            # (0.0 + 0.8) / 2
    assert r["outvoted 0.5"]["wins"] == 1 and r["outvoted 0.5"]["switch"] == 0.5


def test_drop_rule_switches_to_ml_after_the_initial_peak_falls():
    b = [[0, 0, 10, 10]] * 2
    log = _log([[0.9, 0.5], [0.87, 0.5], [0.3, 0.5]], [b] * 3, [[0.5, 0.6]] * 3)
    c = ss.choices(log)
    assert list(c["drop 0.05"]) == [0, 0, 1]     # 0.03 down: stays
    assert list(c["drop 0.5"]) == [0, 0, 1]      # 0.6 down
    assert list(c["ml"]) == [0, 0, 1]


def test_jump_rule_leaves_an_initial_template_whose_box_jumps():
    still, moved = [0, 0, 10, 10], [8, 0, 10, 10]
    log = _log([[0.9, 0.5], [0.9, 0.5]], [[moved, still], [still, moved]], [[0.1, 0.7], [0.7, 0.1]])
    log["track"] = np.array([still, still, still], float)
    np.testing.assert_allclose(ss.jumps(log["boxes"], log["track"]), [[0.8, 0.0], [0.0, 0.8]])
    c = ss.choices(log)
    assert list(c["jump 0.5"]) == [1, 0]        # frame 0: slot 0 jumped 0.8 sizes, slot 1 stayed
    assert "jump 0.5" not in ss.choices({k: v for k, v in log.items() if k != "track"})


def test_log_trajectory_shapes_on_a_synthetic_sequence():
    seq = synthetic.make_sequence(3, n_frames=25)
    log = ss.log_trajectory(Tracker(matcher="ncc", variant="ml", interval=10), seq)
    T, N = log["peaks"].shape
    assert T == 24 and N == 4 and log["boxes"].shape == (T, N, 4) and log["track"].shape == (T + 1, 4)
    np.testing.assert_allclose(log["track"][0], seq.gt[0])
    assert log["valid"][:10, 1:].sum() == 0 and log["valid"][10:, 1].all()   # admitted at frame 10
    assert np.all((log["ious"][log["valid"]] >= 0) & (log["ious"][log["valid"]] <= 1))
    assert set(ss.score({"x": log})) >= {"single", "ml", "oracle", "medoid", "outvoted 0.5", "drop 0.1", "jump 0.3"}


def test_fusion_rules_by_hand():
    # slot 0 at x = 0, slot 1 at x = 2 (IoU 8/12 with it), slot 2 far away
    a, b, far = [0, 0, 10, 10], [2, 0, 10, 10], [100, 0, 20, 10]
    log = _log([[0.9, 0.5, 0.4]], [[a, b, far]], [[0.5, 0.7, 0.0]])
    f = ss.fusions(log)
    # centres x 5, 7, 110 -> 122 / 3; widths 10, 10, 20 -> 40 / 3; left edge 122 / 3 - 20 / 3
    np.testing.assert_allclose(f["mean"][0], [34, 0, 40 / 3, 10])
    np.testing.assert_allclose(f["median"][0], [2, 0, 10, 10])       # the middle centre and size
    np.testing.assert_allclose(f["consensus 0.5"][0], [1, 0, 10, 10])  # slots 0 and 1
    np.testing.assert_allclose(f["consensus 0.7"][0], a)             # slot 1 is below 0.7
    # the fused boxes are scored against the ground truth: the consensus box sits on it
    log["gt"] = np.array([[1, 0, 10, 10]], float)
    r = ss.score({"s": log})
    np.testing.assert_allclose(r["consensus 0.5"]["iou"], 1.0)
    np.testing.assert_allclose(r["consensus 0.7"]["iou"], 9 / 11)    # slot 0 alone, 1 px off
    assert r["consensus 0.5"]["wins"] == 1 and r["mean"]["iou"] < r["consensus 0.5"]["iou"]
    assert "mean" not in ss.score({"s": {k: v for k, v in log.items() if k != "gt"}})
