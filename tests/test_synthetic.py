"""Synthetic sequences: determinism, geometry of the ground truth, challenges, OTB export."""
import time

import numpy as np
import pytest

from rdt_jax import datasets as D
from rdt_jax import metrics as M
from rdt_jax import synthetic as S

ALL = dict(occlusion=True, distractor=True, illumination=True, blur=True, leave_view=True,
           scale_change=True)


def test_interface_matches_sequence():
    s = S.make_sequence(1, n_frames=20, size=(64, 48))
    assert isinstance(s.name, str) and s.name == "synthetic_1"
    assert len(s) == 20 and s.size == (64, 48)
    assert s.gt.shape == (20, 4) and s.gt.dtype == np.float64
    assert s.valid.shape == (20,) and s.valid.dtype == bool and s.valid.all()
    f = s.frame(0)
    assert f.shape == (48, 64, 3) and f.dtype == np.uint8
    frames = list(s)
    assert len(frames) == 20
    np.testing.assert_array_equal(frames[-1], s.frame(-1))
    np.testing.assert_array_equal(s.init_box, s.gt[0])
    with pytest.raises(IndexError):
        s.frame(20)
    for attr in ("name", "gt", "valid", "frame", "size", "__len__", "__iter__", "init_box"):
        assert hasattr(s, attr), attr


def test_deterministic_per_seed_and_index():
    a = S.make_sequence(7, n_frames=30, **ALL)
    b = S.make_sequence(7, n_frames=30, **ALL)
    np.testing.assert_array_equal(a.gt, b.gt)
    late_first = b.frame(25)            # order of calls does not matter
    np.testing.assert_array_equal(a.frame(25), late_first)
    np.testing.assert_array_equal(a.frame(3), b.frame(3))
    np.testing.assert_array_equal(a.frame(3), a.frame(3))
    c = S.make_sequence(8, n_frames=30, **ALL)
    assert not np.array_equal(a.frame(3), c.frame(3))
    assert not np.allclose(a.gt, c.gt)
    assert not np.array_equal(a.frame(3), a.frame(4))   # per-frame noise differs


def test_options_change_only_their_challenge():
    base = S.make_sequence(3, n_frames=40)
    more = S.make_sequence(3, n_frames=40, occlusion=True, distractor=True, blur=4.0,
                           illumination=0.2)
    np.testing.assert_allclose(base.boxes, more.boxes)


def test_gt_matches_rendered_target():
    # no noise / lighting / blur: the pixels that differ from the background are the target
    s = S.make_sequence(5, n_frames=10, size=(160, 120), noise=0.0, target_size=(30.4, 20.7))
    bg = np.clip(s._bg + 0.5, 0, 255).astype(np.uint8)
    for i in (0, 9):
        diff = np.abs(s.frame(i).astype(int) - bg.astype(int)).max(axis=2) > 0
        ys, xs = np.nonzero(diff)
        x, y, w, h = s.gt[i]
        # every changed pixel lies in the box's pixel cover, and the box is covered
        assert xs.min() >= np.floor(x) and xs.max() <= np.ceil(x + w) - 1
        assert ys.min() >= np.floor(y) and ys.max() <= np.ceil(y + h) - 1
        assert xs.max() - xs.min() + 1 >= w - 2 and ys.max() - ys.min() + 1 >= h - 2
    np.testing.assert_allclose(s.gt[0, 2:], [30.4, 20.7])


def test_motion_kinds():
    st = S.make_sequence(2, n_frames=30, motion="static")
    assert np.ptp(st.gt[:, 0]) == 0
    for motion in ("walk", "bounce"):
        s = S.make_sequence(2, n_frames=60, motion=motion, speed=4.0)
        step = np.linalg.norm(np.diff(s.gt[:, :2], axis=0), axis=1)
        assert step.mean() > 1.0 and step.max() <= 4.0 * 4
        W, H = s.size
        assert (s.gt[:, 0] >= 0).all() and (s.gt[:, 0] + s.gt[:, 2] <= W + 1e-9).all()
        assert (s.gt[:, 1] >= 0).all() and (s.gt[:, 1] + s.gt[:, 3] <= H + 1e-9).all()
    with pytest.raises(ValueError):
        S.make_sequence(0, motion="teleport")
    with pytest.raises(TypeError):
        S.make_sequence(0, occlussion=True)


def test_scale_change():
    s = S.make_sequence(4, n_frames=100, scale_change=0.5)
    area = s.gt[:, 2] * s.gt[:, 3]
    assert area.max() / area.min() > 1.5
    ratio = s.gt[:, 2] / s.gt[:, 3]
    np.testing.assert_allclose(ratio, ratio[0])     # aspect ratio kept
    assert np.ptp(S.make_sequence(4, n_frames=100).gt[:, 2]) == 0


def test_leave_view_clipped_then_invalid():
    s = S.make_sequence(6, n_frames=100, leave_view=True)
    W, H = s.size
    assert s.valid[0] and s.valid[-1] and not s.valid.all()
    assert np.isnan(s.gt[~s.valid]).all()
    g = s.gt[s.valid]
    assert (g[:, 0] >= 0).all() and (g[:, 1] >= 0).all()
    assert (g[:, 0] + g[:, 2] <= W + 1e-9).all() and (g[:, 1] + g[:, 3] <= H + 1e-9).all()
    partial = s.valid & (s.visibility < 0.99)
    assert partial.any()                              # partly out: clipped box
    assert (s.gt[partial, 2] * s.gt[partial, 3] < s.boxes[partial, 2] * s.boxes[partial, 3]).all()
    assert (s.visibility[~s.valid] < 0.05).all()


def test_occlusion_and_distractor():
    s = S.make_sequence(9, n_frames=100, occlusion=True, distractor=True)
    assert s.visibility.min() < 0.5           # the patch covers the target
    assert s.valid.all()                      # occluded targets keep their box
    assert s.occluder_boxes.shape == (100, 4) and s.distractor_boxes.shape == (100, 4)
    np.testing.assert_allclose(s.distractor_boxes[:, 2:], s.boxes[:, 2:])  # same size
    assert S.make_sequence(9, n_frames=10).visibility.min() == 1.0


def test_illumination_and_blur_change_frames():
    base = S.make_sequence(11, n_frames=40, noise=0.0)
    lit = S.make_sequence(11, n_frames=40, noise=0.0, illumination=0.5)
    np.testing.assert_array_equal(base.frame(0), lit.frame(0))  # gain 1 on frame 0
    assert abs(lit.frame(10).mean() - base.frame(10).mean()) > 10
    blur = S.make_sequence(11, n_frames=40, noise=0.0, blur=9.0)
    sharp_grad = np.abs(np.diff(base.frame(20).astype(float), axis=1)).mean()
    blur_grad = np.abs(np.diff(blur.frame(20).astype(float), axis=1)).mean()
    assert blur_grad < sharp_grad
    np.testing.assert_array_equal(base.frame(0), blur.frame(0))


def test_cheap_to_make_and_render():
    t0 = time.perf_counter()
    s = S.make_sequence(12, n_frames=100, size=(320, 240), **ALL)
    t1 = time.perf_counter()
    for i in range(len(s)):
        s.frame(i)
    t2 = time.perf_counter()
    assert t1 - t0 < 0.25
    assert t2 - t1 < 2.0     # ~1-2 ms a frame on one core; generous for loaded machines


def test_write_sequence_round_trip(tmp_path):
    s = S.make_sequence(13, n_frames=12, size=(64, 48), leave_view=True, scale_change=True)
    out = S.write_sequence(s, tmp_path / "syn", ext="png")
    assert (out / "img" / "0001.png").is_file() and (out / "img" / "0012.png").is_file()
    loaded = D.load_sequence(out)
    assert loaded.layout == "otb" and loaded.name == "syn" and len(loaded) == 12
    np.testing.assert_array_equal(loaded.valid, s.valid)
    np.testing.assert_allclose(loaded.gt[s.valid], s.gt[s.valid], atol=5e-5)
    np.testing.assert_array_equal(loaded.frame(5), s.frame(5))   # png: lossless
    assert loaded.size == s.size
    jpg = D.load_otb(S.write_sequence(s, tmp_path / "syn_jpg"))
    assert np.abs(jpg.frame(3).astype(int) - s.frame(3).astype(int)).mean() < 6


def test_evaluators_accept_it():
    s = S.make_sequence(14, n_frames=50, leave_view=True)
    pred = np.where(s.valid[:, None], s.gt, 0.0)
    score = M.evaluate_sequence(pred, s.gt, s.valid)
    assert score.auc == pytest.approx(20 / 21) and score.precision20 == 1.0
    assert score.n_scored == int(s.valid.sum())
