"""OTB metrics pinned to hand-computed numbers (got10k ExperimentOTB semantics)."""
import warnings

import numpy as np
import pytest

from rdt_jax import metrics as M

A = np.array([[0.0, 0.0, 10.0, 10.0]])


def test_thresholds():
    assert M.IOU_THRESHOLDS.shape == (21,) and M.IOU_THRESHOLDS[10] == 0.5
    assert M.CE_THRESHOLDS.shape == (51,) and M.CE_THRESHOLDS[20] == 20


def test_iou_offset_boxes_one_third():
    b = np.array([[5.0, 0.0, 10.0, 10.0]])
    np.testing.assert_allclose(M.iou(A, b), [50 / 150], rtol=1e-12)
    # symmetric, and the same shifted diagonally by (5, 5): 25 / 175
    np.testing.assert_allclose(M.iou(b, A), [1 / 3], rtol=1e-12)
    np.testing.assert_allclose(M.iou(A, [[5.0, 5.0, 10.0, 10.0]]), [25 / 175], rtol=1e-12)


def test_iou_contained_and_disjoint_and_touching():
    np.testing.assert_allclose(M.iou(A, [[2.0, 2.0, 5.0, 5.0]]), [25 / 100], rtol=1e-12)
    assert M.iou(A, [[100.0, 0.0, 10.0, 10.0]])[0] == 0.0
    assert M.iou(A, [[10.0, 0.0, 10.0, 10.0]])[0] == 0.0  # shares an edge only


def test_iou_identity_is_one_and_fails_t1():
    # got10k divides by (union + eps); for 100 px^2 that rounds to exactly 1, and the
    # t = 1.0 point of the success curve is 0 because the count is strict (iou > t).
    v = M.iou(A, A)[0]
    assert v == 1.0
    assert M.success_curve(np.array([v]))[-1] == 0.0
    # a tiny box shows the eps: 0.25 / (0.25 + eps) < 1
    tiny = np.array([[0.0, 0.0, 0.5, 0.5]])
    assert M.iou(tiny, tiny)[0] < 1.0


def test_iou_matches_pixel_count():
    rng = np.random.default_rng(0)
    a = np.c_[rng.integers(0, 20, (50, 2)), rng.integers(1, 15, (50, 2))].astype(float)
    b = np.c_[rng.integers(0, 20, (50, 2)), rng.integers(1, 15, (50, 2))].astype(float)
    for ra, rb, v in zip(a, b, M.iou(a, b)):
        ga = np.zeros((40, 40), bool)
        gb = np.zeros((40, 40), bool)
        ga[int(ra[1]):int(ra[1] + ra[3]), int(ra[0]):int(ra[0] + ra[2])] = True
        gb[int(rb[1]):int(rb[1] + rb[3]), int(rb[0]):int(rb[0] + rb[2])] = True
        assert v == pytest.approx((ga & gb).sum() / (ga | gb).sum(), abs=1e-12)


def test_iou_nan_and_shape_errors():
    assert np.isnan(M.iou(A, [[np.nan, 0, 10, 10]])[0])
    with pytest.raises(ValueError):
        M.iou(A, np.zeros((2, 4)))
    with pytest.raises(ValueError):
        M.iou(np.zeros((3, 3)), np.zeros((3, 3)))


def test_center_error():
    np.testing.assert_allclose(M.center_error(A, [[3.0, 4.0, 10.0, 10.0]]), [5.0])
    # got10k centre = xy + (wh - 1) / 2: (4.5, 4.5) vs (9.5, 9.5)
    np.testing.assert_allclose(M.center_error(A, [[0.0, 0.0, 20.0, 20.0]]), [5 * np.sqrt(2)])
    np.testing.assert_allclose(M.center_error(A, [[100.0, 0.0, 10.0, 10.0]]), [100.0])


def test_success_curve_identity_auc_20_over_21():
    ious = M.iou(np.repeat(A, 7, 0), np.repeat(A, 7, 0))
    curve = M.success_curve(ious)
    np.testing.assert_array_equal(curve, [1.0] * 20 + [0.0])
    assert M.auc(curve) == pytest.approx(20 / 21)


def test_success_curve_is_strict():
    curve = M.success_curve(np.array([0.5]))
    assert curve[9] == 1.0       # 0.5 > 0.45
    assert curve[10] == 0.0      # 0.5 > 0.5 is false
    np.testing.assert_array_equal(M.success_curve(np.array([0.0])), np.zeros(21))


def test_disjoint_auc_zero():
    b = np.array([[100.0, 0.0, 10.0, 10.0]])
    s = M.evaluate_sequence(np.vstack([b, b, b]), np.vstack([A, A, A]), replace_first=False)
    assert s.auc == 0.0 and s.precision20 == 0.0
    np.testing.assert_allclose(s.errors, [100.0, 100.0, 100.0])


def test_precision_counts_exactly_20px():
    curve = M.precision_curve(np.array([20.0]))
    assert curve.shape == (51,)
    assert curve[19] == 0.0 and curve[20] == 1.0
    assert M.precision20(curve) == 1.0
    np.testing.assert_array_equal(M.precision_curve(np.array([0.0])), np.ones(51))
    assert M.precision20(M.precision_curve(np.array([20.000001]))) == 0.0


def _four_frames():
    gt = np.repeat(A, 4, 0)
    pred = np.array([[60.0, 60.0, 3.0, 3.0],     # frame 0: replaced by gt
                     [5.0, 0.0, 10.0, 10.0],     # IoU 1/3, error 5
                     [100.0, 0.0, 10.0, 10.0],   # IoU 0, error 100
                     [0.0, 0.0, 10.0, 10.0]])    # identity
    return pred, gt


def test_evaluate_sequence_hand_computed():
    pred, gt = _four_frames()
    s = M.evaluate_sequence(pred, gt)
    # thresholds 0..0.30 (7 of them) below 1/3: 3 of 4 frames; 0.35..0.95 (13): 2 of 4.
    expect = np.array([0.75] * 7 + [0.5] * 13 + [0.0])
    np.testing.assert_allclose(s.success_curve, expect)
    assert s.auc == pytest.approx((7 * 0.75 + 13 * 0.5) / 21)
    assert s.precision20 == pytest.approx(0.75)
    np.testing.assert_allclose(s.errors, [0, 5, 100, 0], atol=1e-12)
    assert s.n_scored == 4
    assert s.success_rate == 0.5
    assert pred[0, 0] == 60.0  # input untouched


def test_first_frame_replaced_like_got10k():
    pred, gt = _four_frames()
    s = M.evaluate_sequence(pred, gt, replace_first=False)
    # frame 0 now fails: 2/4 below 1/3, 1/4 above.
    assert s.auc == pytest.approx((7 * 0.5 + 13 * 0.25) / 21)
    assert s.precision20 == pytest.approx(0.5)


def test_invalid_gt_excluded():
    pred, gt = _four_frames()
    ref = M.evaluate_sequence(pred, gt)
    gt2 = np.vstack([gt, [[np.nan] * 4], [[0.0, 0.0, 0.0, 10.0]], [[0.0, 0.0, 10.0, -1.0]]])
    pred2 = np.vstack([pred, np.repeat([[100.0, 100.0, 5.0, 5.0]], 3, 0)])
    s = M.evaluate_sequence(pred2, gt2)
    np.testing.assert_allclose(s.success_curve, ref.success_curve)
    np.testing.assert_allclose(s.precision_curve, ref.precision_curve)
    assert s.n_scored == 4
    assert np.all(np.isnan(s.ious[4:])) and np.all(np.isnan(s.errors[4:]))
    # an explicit mask excludes more: drop the disjoint frame -> 3 frames
    valid = np.array([True, True, False, True, True, True, True])
    s3 = M.evaluate_sequence(pred2, gt2, valid)
    assert s3.n_scored == 3
    assert s3.precision20 == 1.0
    assert s3.auc == pytest.approx((7 * 1.0 + 13 * (2 / 3)) / 21)


def test_nan_prediction_is_a_failure():
    gt = np.repeat(A, 2, 0)
    s = M.evaluate_sequence(np.array([[0, 0, 10, 10], [np.nan] * 4]), gt)
    assert s.n_scored == 2
    assert s.success_curve[0] == 0.5 and s.precision20 == 0.5


def test_no_valid_frames_is_nan_and_skipped_by_aggregate():
    gt = np.full((3, 4), np.nan)
    s = M.evaluate_sequence(np.zeros((3, 4)), gt, name="empty")
    assert s.n_scored == 0 and np.isnan(s.auc)
    ok = M.evaluate_sequence(np.repeat(A, 2, 0), np.repeat(A, 2, 0), name="ok")
    with pytest.warns(RuntimeWarning, match="empty"):
        agg = M.aggregate([s, ok])
    assert agg["n_sequences"] == 1 and agg["skipped"] == ["empty"]
    assert agg["auc"] == pytest.approx(20 / 21)


def test_aggregate_weighs_sequences_equally():
    long_gt = np.repeat(A, 100, 0)
    s_long = M.evaluate_sequence(long_gt, long_gt)                   # AUC 20/21, P 1
    short_gt = np.repeat(A, 2, 0)
    s_short = M.evaluate_sequence(np.array([[0, 0, 10, 10], [100, 0, 10, 10]]), short_gt)
    assert s_short.auc == pytest.approx(10 / 21) and s_short.precision20 == 0.5
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        agg = M.aggregate([s_long, s_short])
    assert agg["auc"] == pytest.approx(15 / 21)          # not frame-weighted (~0.94)
    assert agg["precision20"] == pytest.approx(0.75)
    np.testing.assert_allclose(agg["success_curve"], [0.75] * 20 + [0.0])
    assert agg["success_curve"].shape == (21,) and agg["precision_curve"].shape == (51,)
    assert agg["n_sequences"] == 2
    assert agg["success_rate"] == pytest.approx(0.75)
    # mapping input gives the same numbers
    agg2 = M.aggregate({"long": s_long, "short": s_short})
    assert agg2["auc"] == pytest.approx(agg["auc"])
    # mean of the averaged curve equals the mean of the per-sequence AUCs
    assert agg["auc"] == pytest.approx(np.mean([s_long.auc, s_short.auc]))


def test_evaluate_shape_mismatch():
    with pytest.raises(ValueError):
        M.evaluate_sequence(np.zeros((3, 4)), np.zeros((4, 4)))
    with pytest.raises(ValueError):
        M.evaluate_sequence(np.zeros((3, 4)), np.ones((3, 4)), valid=np.ones(2, bool))


def test_only_the_given_first_box_is_nothing_to_score():
    """An init-only annotation (GOT-10k's test split): frame 0's box is the given one, so a
    tracker lost on every later frame would otherwise score 20/21."""
    gt = np.vstack([A, np.full((4, 4), np.nan)])
    lost = np.repeat([[200.0, 200.0, 5.0, 5.0]], 5, 0)
    s = M.evaluate_sequence(lost, gt, name="init_only")
    assert s.n_scored == 0 and np.isnan(s.auc) and np.isnan(s.precision20)
    assert M.scored_mask(gt).tolist() == [True, False, False, False, False]
    assert not M.scored_mask(gt, first_given=True).any()
    # scored as given, frame 0 is the tracker's own box (a failure here)
    raw = M.evaluate_sequence(lost, gt, replace_first=False)
    assert raw.n_scored == 1 and raw.auc == 0.0
    # one valid frame after the first is enough to score both
    gt[3] = A[0]
    s = M.evaluate_sequence(lost, gt)
    assert s.n_scored == 2 and s.auc == pytest.approx(10 / 21)
    # and a 1-frame sequence has nothing tracked either
    assert np.isnan(M.evaluate_sequence(A, A).auc)


def test_average_overlap_pools_frames_by_hand():
    r = M.average_overlap([np.array([1.0, 0.6, 0.2]), np.array([0.8])])
    assert r["ao"] == pytest.approx((1.0 + 0.6 + 0.2 + 0.8) / 4)   # frame-weighted: 0.65
    assert r["sr50"] == pytest.approx(3 / 4) and r["sr75"] == pytest.approx(2 / 4)
    assert r["frames"] == 4
    # a NaN IoU (NaN prediction) is a failure; exactly 0.5 is not a success (strict)
    r = M.average_overlap({"a": np.array([np.nan, 0.5, 0.9])})
    assert r["ao"] == pytest.approx(1.4 / 3) and r["sr50"] == pytest.approx(1 / 3)
    assert np.isnan(M.average_overlap([])["ao"]) and M.average_overlap([])["frames"] == 0


def test_tracked_ious_leave_out_each_runs_given_box_and_invalid_frames():
    from rdt_jax import benchmark
    gt = np.array([[0, 0, 10, 10]] * 5, np.float64)
    valid = np.array([True, True, False, True, True])
    pred = gt.copy()
    pred[1] = [5, 0, 10, 10]                       # IoU 50 / 150 = 1/3
    pred[4] = [np.nan] * 4
    runs = [benchmark.Run(0, tuple(gt[0]), "0"), benchmark.Run(3, tuple(gt[3]), "3")]
    t = benchmark.tracked_ious([pred, pred[3:]], runs, gt, valid)
    # run 0: frames 1 (1/3), 3 (1.0), 4 (NaN); frame 2 is invalid; run 1: frame 4 (NaN)
    np.testing.assert_allclose(t, [1 / 3, 1.0, np.nan, np.nan], atol=1e-12)
    assert M.average_overlap([t])["ao"] == pytest.approx((1 / 3 + 1.0) / 4)
