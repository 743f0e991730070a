"""Focused unit tests for public functions no other test names: shapes, dtypes, signs and
error reports, against values computed by hand (in the comments), not by running the code.

Kept fast (no network is built, no frame is tracked): ``Tracker.from_pretrained``'s choice
of matcher and variant is checked on a subclass that records its constructor arguments,
plus one real construction with the cheap ``ncc`` matcher.
"""
import dataclasses
import json
import math
import types

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rdt_jax import api, benchmark, config, datasets, evaluation, metrics, pairs, reinforce
from rdt_jax import tracker, train_matching, train_policy, visualize
from rdt_jax.errors import InputError
from rdt_jax.integrations import vot
from rdt_jax.matchers import nanotrack


# =============================================================================== api
class TestAsRgbUint8:
    def test_uint8_rgb_passes_through(self):
        img = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
        out = api.as_rgb_uint8(img)
        assert out.shape == (2, 3, 3) and out.dtype == np.uint8
        np.testing.assert_array_equal(out, img)
        assert out.flags.c_contiguous

    @pytest.mark.parametrize("shape", [(2, 3), (2, 3, 1)])
    def test_gray_is_repeated_to_three_channels(self, shape):
        img = np.array([[0, 10, 20], [30, 40, 250]], np.uint8).reshape(shape)
        out = api.as_rgb_uint8(img)
        assert out.shape == (2, 3, 3) and out.dtype == np.uint8
        for c in range(3):
            np.testing.assert_array_equal(out[:, :, c], [[0, 10, 20], [30, 40, 250]])

    def test_rgba_drops_alpha(self):
        img = np.zeros((1, 2, 4), np.uint8)
        img[0, 0] = (1, 2, 3, 255)
        img[0, 1] = (4, 5, 6, 0)
        out = api.as_rgb_uint8(img)
        np.testing.assert_array_equal(out, [[[1, 2, 3], [4, 5, 6]]])

    def test_bgr_reverses_channels(self):
        img = np.array([[[10, 20, 30]]], np.uint8)
        out = api.as_rgb_uint8(img, color="bgr")
        np.testing.assert_array_equal(out, [[[30, 20, 10]]])
        assert out.flags.c_contiguous          # a reversed view would not be

    def test_bgra_drops_alpha_and_reverses_channels(self):
        img = np.array([[[10, 20, 30, 0], [40, 50, 60, 255]]], np.uint8)
        out = api.as_rgb_uint8(img, color="bgr")
        np.testing.assert_array_equal(out, [[[30, 20, 10], [60, 50, 40]]])
        assert out.shape == (1, 2, 3) and out.flags.c_contiguous

    def test_non_contiguous_input(self):
        base = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3)
        view = base[::2, ::3]                  # strided: (2, 2, 3)
        for color, ref in (("rgb", view), ("bgr", view[:, :, ::-1])):
            out = api.as_rgb_uint8(view, color=color)
            np.testing.assert_array_equal(out, ref)
            assert out.flags.c_contiguous

    def test_uint16_scaled_by_1_over_257(self):
        # 65535 / 257 = 255, 257 / 257 = 1, 514 / 257 = 2, 0 -> 0
        img = np.array([[0, 257, 514, 65535]], np.uint16)
        out = api.as_rgb_uint8(img)
        np.testing.assert_array_equal(out[:, :, 0], [[0, 1, 2, 255]])
        assert out.dtype == np.uint8

    def test_bool_is_0_or_255(self):
        out = api.as_rgb_uint8(np.array([[True, False]]))
        np.testing.assert_array_equal(out[0, :, 1], [255, 0])

    def test_float_unit_range_is_scaled_and_nan_is_zero(self):
        # 0.2 * 255 = 51, 0.4 * 255 = 102, 1.0 * 255 = 255; NaN -> 0
        img = np.array([[0.0, 0.2, 0.4, 1.0, np.nan]], np.float32)
        out = api.as_rgb_uint8(img)
        np.testing.assert_array_equal(out[0, :, 2], [0, 51, 102, 255, 0])

    def test_float_beyond_unit_range_is_clipped_not_scaled(self):
        # max 300 > 1: no scaling; -5 -> 0, 100 -> 100, 300 -> 255
        img = np.array([[-5.0, 100.0, 300.0]], np.float64)
        out = api.as_rgb_uint8(img)
        np.testing.assert_array_equal(out[0, :, 0], [0, 100, 255])

    def test_other_ints_are_clipped(self):
        out = api.as_rgb_uint8(np.array([[-5, 100, 300]], np.int32))
        np.testing.assert_array_equal(out[0, :, 0], [0, 100, 255])
        assert out.dtype == np.uint8

    @pytest.mark.parametrize("img,msg", [
        ([[1, 2], [3, 4]], "numpy array"),
        (np.zeros((4, 4, 2), np.uint8), "shape"),
        (np.zeros((2, 4, 4, 3), np.uint8), "shape"),
        (np.zeros((4,), np.uint8), "shape"),
        (np.zeros((0, 4, 3), np.uint8), "empty"),
        (np.zeros((4, 0), np.uint8), "empty"),
        (np.zeros((4, 4, 3), np.complex64), "dtype"),
        (np.full((4, 4), "a"), "dtype"),
    ])
    def test_bad_images_raise_input_error(self, img, msg):
        with pytest.raises(InputError, match=msg):
            api.as_rgb_uint8(img)

    def test_bad_color_raises(self):
        with pytest.raises(InputError, match="color must be 'rgb' or 'bgr'"):
            api.as_rgb_uint8(np.zeros((2, 2, 3), np.uint8), color="hsv")


class TestCheckBox:
    def test_returns_float32_box(self):
        for box in ([1, 2, 3, 4], (1.0, 2.0, 3.0, 4.0), np.array([[1, 2, 3, 4]])):
            b = api.check_box(box, (10, 20))
            assert b.shape == (4,) and b.dtype == np.float32
            np.testing.assert_array_equal(b, [1, 2, 3, 4])

    def test_image_hw_is_height_then_width(self):
        # image 50 high, 100 wide: x = 80 is inside, y = 60 is below the image
        np.testing.assert_array_equal(api.check_box((80, 10, 5, 5), (50, 100)), [80, 10, 5, 5])
        with pytest.raises(InputError, match="outside the 100x50 image"):
            api.check_box((10, 60, 5, 5), (50, 100))

    @pytest.mark.parametrize("box", [(-10, 0, 10.5, 5), (0, -10, 5, 10.5), (99.5, 49.5, 1, 1)])
    def test_partly_inside_is_accepted(self, box):
        api.check_box(box, (50, 100))

    @pytest.mark.parametrize("box", [(100, 0, 5, 5), (0, 50, 5, 5), (-10, 0, 10, 5), (0, -10, 5, 10)])
    def test_touching_or_outside_is_rejected(self, box):
        with pytest.raises(InputError, match="outside"):
            api.check_box(box, (50, 100))

    @pytest.mark.parametrize("box,msg", [
        ((1, 2, 3), "4 numbers.*got 3 values"),
        ((1, 2, 3, 4, 5), "4 numbers.*got 5 values"),
        ("abcd", "4 numbers"),
        (None, "4 numbers.*got None$"),
        ((1, 2, 0, 4), "positive width and height"),
        ((1, 2, 3, -4), "positive width and height"),
        ((np.nan, 2, 3, 4), "NaN or infinite"),
        ((1, 2, np.inf, 4), "NaN or infinite"),
        ((-1e39, 1, 2e39, 4), "too large"),      # finite in float64, inf in float32
    ])
    def test_bad_boxes(self, box, msg):
        with pytest.raises(InputError, match=msg):
            api.check_box(box, (50, 100))


def test_default_weights_and_policy_paths():
    assert api.default_weights("xcorr") == api.WEIGHTS_DIR / "xcorr.npz"
    assert api.default_weights("xcorr_nano") == api.WEIGHTS_DIR / "xcorr_nano.npz"
    assert api.default_weights("xcorr").is_file()
    # ncc has no network; nanotrack's file has another name (nanotrack_v2.npz)
    assert api.default_weights("ncc") is None
    assert api.default_weights("nanotrack") is None
    assert api.default_weights("no_such_matcher") is None
    assert api.default_policy("ncc") == api.WEIGHTS_DIR / "policy_ncc.npz"
    assert api.default_policy("xcorr_nano") == api.WEIGHTS_DIR / "policy_xcorr_nano.npz"
    assert api.default_policy("ycnn") is None
    assert api.default_policy("no_such_matcher") is None


class TestMatcherFor:
    def test_shipped_file_options_are_used(self):
        # the shipped xcorr_nano.npz was trained with head_kind="dw", channels [96, 64]
        m = api.matcher_for("xcorr_nano")
        assert m.name == "xcorr_nano"
        assert m.head_kind == "dw" and api.matchers.get("xcorr_nano").head_kind == "xcorr"
        assert m.channels == (96, 64) and isinstance(m.channels, tuple)   # JSON list -> tuple

    def test_no_weights_gives_the_default_matcher(self):
        assert api.matcher_for("ncc") == api.matchers.get("ncc")

    def test_explicit_file_options(self, tmp_path):
        p = api.weights.save(tmp_path / "n.npz", "ncc", {"template_size": 40}, None)
        m = api.matcher_for("ncc", p)
        assert m.template_size == 40 and m.search_size == api.matchers.get("ncc").search_size
        assert api.matcher_for("ncc", str(p)).template_size == 40

    def test_options_of_another_matcher_are_ignored(self, tmp_path):
        p = api.weights.save(tmp_path / "x.npz", "xcorr", {"template_size": 40}, None)
        assert api.matcher_for("ncc", p) == api.matchers.get("ncc")

    def test_unfit_options_raise_input_error(self, tmp_path):
        p = api.weights.save(tmp_path / "bad.npz", "ncc", {"no_such_option": 1}, None)
        with pytest.raises(InputError, match="matcher options do not fit 'ncc'"):
            api.matcher_for("ncc", p)

    def test_corrupt_file_falls_back_to_defaults(self, tmp_path):
        p = tmp_path / "junk.npz"
        p.write_bytes(b"not a zip")
        assert api.matcher_for("ncc", p) == api.matchers.get("ncc")

    def test_unknown_matcher(self):
        with pytest.raises(InputError, match="unknown matcher"):
            api.matcher_for("no_such_matcher")
        with pytest.raises(InputError, match="unknown matcher 'no_such_matcher'; choose from .*xcorr_nano"):
            api.Tracker(matcher="no_such_matcher")


class _RecordingTracker(api.Tracker):
    """Records the constructor arguments instead of building networks."""

    def __init__(self, **kw):
        self.kw = kw


class TestFromPretrained:
    def test_defaults_to_the_best_matcher_and_its_best_variant(self):
        t = _RecordingTracker.from_pretrained()
        name = api._default_matcher()
        assert t.kw == {"matcher": name, "variant": api.BEST_VARIANT[name]}
        if "nanotrack" in api.matchers.names():
            # README: NanoTrack (shipped pretrained) validated best, with "single"
            assert t.kw == {"matcher": "nanotrack", "variant": "single"}

    def test_matcher_picks_its_best_variant(self):
        assert _RecordingTracker.from_pretrained(matcher="xcorr_nano").kw["variant"] == "rdt"
        assert _RecordingTracker.from_pretrained(matcher="xcorr").kw["variant"] == "ml"
        assert _RecordingTracker.from_pretrained(matcher="ncc").kw["variant"] == "single"
        # a matcher without a validated entry: the highest peak
        assert _RecordingTracker.from_pretrained(matcher="other").kw["variant"] == "ml"

    def test_explicit_variant_and_keywords_win(self):
        t = _RecordingTracker.from_pretrained(matcher="xcorr_nano", variant="ml", seed=3, interval=9)
        assert t.kw == {"matcher": "xcorr_nano", "variant": "ml", "seed": 3, "interval": 9}
        t = _RecordingTracker.from_pretrained(variant="rand")
        assert t.kw == {"matcher": api._default_matcher(), "variant": "rand"}

    def test_builds_a_real_tracker(self):
        t = api.Tracker.from_pretrained(matcher="ncc", interval=7)
        assert isinstance(t, api.Tracker)
        assert t.matcher.name == "ncc"
        assert t.config.variant == "single" and t.config.interval == 7
        assert t.params.policy is None          # "single" loads no policy
        assert t.description == "matcher=ncc variant=single"


# =============================================================================== benchmark
def test_usable_boxes():
    gt = np.array([[1, 1, 5, 5],
                   [0, 1, 5, 5],        # x = 0: the toolkit needs x > 0 as well
                   [1, -1, 5, 5],
                   [1, 1, 0, 5],
                   [1, 1, 5, -2],
                   [np.nan, 1, 5, 5],
                   [1, 1, np.inf, 5],
                   [2, 3, 4, 5]], np.float64)
    ok = benchmark.usable_boxes(gt)
    assert ok.shape == (8,) and ok.dtype == bool
    np.testing.assert_array_equal(ok, [1, 0, 0, 0, 0, 0, 0, 1])
    valid = np.array([0, 1, 1, 1, 1, 1, 1, 1], bool)
    np.testing.assert_array_equal(benchmark.usable_boxes(gt, valid), [0, 0, 0, 0, 0, 0, 0, 1])
    one = benchmark.usable_boxes([1, 2, 3, 4])          # a single box -> (1,)
    assert one.shape == (1,) and one[0]


def test_check_protocol():
    assert benchmark.check_protocol("ope") == "ope"
    assert benchmark.check_protocol("TRE") == "tre"
    assert benchmark.check_protocol("Sre") == "sre"
    for bad in ("otb", "", " ope", None):
        with pytest.raises(benchmark.BenchmarkError, match="unknown protocol.*ope, tre, sre"):
            benchmark.check_protocol(bad)


def _seq_result(times):
    runs = [benchmark.Run(0, (1.0, 1.0, 2.0, 2.0), f"r{i}") for i in range(len(times))]
    boxes = [np.zeros((max(len(t), 1), 4)) for t in times]
    return benchmark.SeqResult("trk", "ope", "s", runs, boxes, [np.asarray(t, float) for t in times])


def test_n_updates_leaves_out_the_init_slot_and_the_first_update():
    # slot 0 of each run is its init frame, slot 1 its first update (compilation):
    # runs of 4, 2, 1 and 0 slots -> 2 + 1 (a lone update is kept) + 0 + 0 updates
    r = _seq_result([[0.0, 0.5, 0.1, 0.1], [0.0, 0.3], [0.0], []])
    assert r.n_updates == 3 and isinstance(r.n_updates, int)
    assert r.seconds == pytest.approx(0.5)
    assert _seq_result([]).n_updates == 0


def test_fps_of_without_timing_is_nan():
    assert math.isnan(benchmark.fps_of([]))
    assert math.isnan(benchmark.fps_of([_seq_result([[0.0]]), _seq_result([])]))
    ext = benchmark.external_result("peer", "s", np.ones((5, 4)))
    assert math.isnan(benchmark.fps_of([ext]))


def test_fps_of_pools_runs_and_leaves_each_runs_first_update_out():
    # the layout run_protocol stores: [0.0 (init frame), first update, later updates...]
    # run 1: first 1.0 s (compilation), then 3 x 0.1 s; run 2: first 1.0 s, then 1 x 0.2 s
    # -> 4 later updates in 0.5 s = 8 fps (pooled; the mean of 10 and 5 fps would be 7.5)
    r1 = _seq_result([[0.0, 1.0, 0.1, 0.1, 0.1]])
    r2 = _seq_result([[0.0, 1.0, 0.2]])
    assert benchmark.fps_of([r1, r2]) == pytest.approx(8.0)


class _StillSeq:
    """A sequence of ``n`` constant frames with a fixed ground-truth box."""

    def __init__(self, n=5, hw=(60, 80), name="still"):
        self.name = name
        self.gt = np.tile([10.0, 10.0, 20.0, 20.0], (n, 1))
        self.valid = np.ones(n, bool)
        self._hw = hw

    @property
    def size(self):
        return (self._hw[1], self._hw[0])

    def __len__(self):
        return len(self.gt)

    def frame(self, i):
        return np.full(self._hw + (3,), 100, np.uint8)


def test_fps_of_through_run_protocol_excludes_compilation(monkeypatch):
    clock = {"t": 0.0, "calls": 0}

    class Trk:
        def init(self, img, box):
            self.box = tuple(box)

        def update(self, img):
            clock["calls"] += 1
            clock["t"] += 1.0 if clock["calls"] == 1 else 0.1     # the first update compiles
            return self.box

    monkeypatch.setattr(evaluation, "time", types.SimpleNamespace(perf_counter=lambda: clock["t"]))
    r = benchmark.run_protocol(Trk(), _StillSeq(5), "ope")
    assert r.n_updates == 3                    # frames 2..4 (frame 1's update compiles)
    # updates after the first, per second: 3 / 0.3 s = 10 (not 4 / 1.3 s)
    assert benchmark.fps_of([r]) == pytest.approx(10.0)


# =============================================================================== config
def test_tracker_config_to_dict_round_trip():
    cfg = config.TrackerConfig(pool_size=3, interval=7, scales=(1.1, 1, 0.9), variant="ml",
                               template_mix=0.25, scale_from="blend", admit_from="initial")
    d = cfg.to_dict()
    assert set(d) == {f.name for f in dataclasses.fields(config.TrackerConfig)}
    assert d["pool_size"] == 3 and d["interval"] == 7 and d["variant"] == "ml"
    assert d["scales"] == (1.1, 1.0, 0.9) and all(type(s) is float for s in d["scales"])
    assert config.TrackerConfig(**d) == cfg
    # through JSON (scales become a list) and back: equal, same digest
    back = config.TrackerConfig(**json.loads(json.dumps(d)))
    assert back == cfg and back.digest() == cfg.digest() and isinstance(back.scales, tuple)
    d["pool_size"] = 99                          # a copy: the config is unchanged
    assert cfg.pool_size == 3
    assert config.TrackerConfig().to_dict()["variant"] == "rdt"


# =============================================================================== datasets
def _mk(d, files=(), dirs=()):
    d.mkdir(parents=True)
    for f in dirs:
        (d / f).mkdir()
    for f in files:
        (d / f).write_text("1,2,3,4\n")
    return d


def test_detect_layout(tmp_path):
    t = tmp_path
    assert datasets.detect_layout(_mk(t / "otb", ["groundtruth_rect.txt"], ["img"])) == "otb"
    assert datasets.detect_layout(_mk(t / "otb1", ["groundtruth_rect.1.txt"], ["img"])) == "otb"
    # OTB's name wins over LaSOT's when both annotation files are there
    assert datasets.detect_layout(_mk(t / "both", ["groundtruth_rect.txt", "groundtruth.txt"],
                                      ["img"])) == "otb"
    assert datasets.detect_layout(_mk(t / "lasot", ["groundtruth.txt"], ["img"])) == "lasot"
    for marker in ("absence.label", "cover.label", "meta_info.ini"):
        assert datasets.detect_layout(_mk(t / f"got_{marker}", ["groundtruth.txt", marker])) == "got10k"
    assert datasets.detect_layout(_mk(t / "vot_color", ["groundtruth.txt"], ["color"])) == "vot"
    assert datasets.detect_layout(_mk(t / "vot_flat", ["groundtruth.txt", "00000001.jpg"])) == "vot"
    assert datasets.detect_layout(str(t / "vot_flat")) == "vot"          # str paths too
    # no layout
    assert datasets.detect_layout(_mk(t / "gt_only", ["groundtruth.txt", "notes.txt"])) is None
    assert datasets.detect_layout(_mk(t / "img_only", [], ["img"])) is None
    assert datasets.detect_layout(_mk(t / "hidden", ["groundtruth.txt", ".0001.jpg"])) is None
    assert datasets.detect_layout(t / "does_not_exist") is None
    assert datasets.detect_layout(t / "gt_only" / "notes.txt") is None           # a file
    # an OTB folder's annotation file is that target's sequence
    assert datasets.detect_layout(t / "otb" / "groundtruth_rect.txt") == "otb"
    assert datasets.detect_layout(t / "lasot" / "groundtruth.txt") is None


# =============================================================================== evaluation
def test_write_json(tmp_path):
    p = tmp_path / "a" / "b" / "out.json"
    obj = {"x": 1, "y": [1.5, None, True], "s": "é"}
    evaluation.write_json(p, obj)                 # makes the parent folders
    assert json.loads(p.read_text()) == obj
    assert p.read_text().startswith('{\n  "x": 1')  # indent 2
    evaluation.write_json(p, [3])                 # overwrites
    assert json.loads(p.read_text()) == [3]
    assert sorted(f.name for f in p.parent.iterdir()) == ["out.json"]    # no temporary left
    q = tmp_path / "bad.json"
    with pytest.raises(TypeError):
        evaluation.write_json(q, {"x": object()})
    assert not q.exists() and not q.with_suffix(".tmp").exists()


# =============================================================================== vot
class _Rect:
    type = "rectangle"

    def bounds(self):
        return (3, 4, 10, 20)


class _Poly:
    type = "polygon"

    def __init__(self, pts):
        self.pts = pts

    def size(self):
        return len(self.pts)

    def get(self, i):
        return self.pts[i]


class _Mask:
    type = "mask"

    def __init__(self, m, off):
        self.m, self.off = m, off

    def array(self, normalize=False):
        return self.m

    def offset(self):
        return self.off


def test_region_to_box():
    b = vot.region_to_box(_Rect())
    assert b == (3.0, 4.0, 10.0, 20.0) and all(type(v) is float for v in b)
    # polygon corners: x in [10, 30], y in [5, 25] -> (10, 5, 20, 20)
    assert vot.region_to_box(_Poly([(10, 5), (30, 8), (28, 25), (12, 22)])) == (10.0, 5.0, 20.0, 20.0)
    assert vot.region_to_box(_Poly([])) is None
    # mask: rows 2..4, columns 3..7 set, offset (10, 20) -> x 13, y 22, w 5 px, h 3 px
    m = np.zeros((8, 10), np.uint8)
    m[2:5, 3:8] = 1
    assert vot.region_to_box(_Mask(m, (10, 20))) == (13.0, 22.0, 5.0, 3.0)
    assert vot.region_to_box(_Mask(np.zeros((4, 4), np.uint8), (0, 0))) is None
    assert vot.region_to_box(types.SimpleNamespace(type="special")) is None


# =============================================================================== nanotrack
def test_hard_swish_values_and_sign():
    x = jnp.array([-4.0, -3.0, -1.5, -1.0, 0.0, 1.0, 3.0, 5.0], jnp.float32)
    y = nanotrack.hard_swish(x)
    # x * clip(x + 3, 0, 6) / 6: -1.5 * 1.5 / 6 = -0.375, -1 * 2 / 6 = -1/3, 1 * 4 / 6 = 2/3
    np.testing.assert_allclose(np.asarray(y), [0, 0, -0.375, -1 / 3, 0, 2 / 3, 3, 5], rtol=1e-6, atol=1e-7)
    assert y.shape == x.shape and y.dtype == jnp.float32
    assert np.all(np.asarray(y)[2:4] < 0)          # negative on (-3, 0)


def test_hard_sigmoid_values():
    x = jnp.array([-4.0, -3.0, 0.0, 1.5, 3.0, 6.0], jnp.float32)
    y = nanotrack.hard_sigmoid(x)
    # clip(x / 6 + 0.5, 0, 1)
    np.testing.assert_allclose(np.asarray(y), [0, 0, 0.5, 0.75, 1, 1], rtol=1e-6, atol=1e-7)
    assert y.shape == x.shape and y.dtype == jnp.float32


def _np_depthwise(x, k, stride):
    """Direct definition: zero padding k//2, correlation (no kernel flip), per channel."""
    n = k.shape[0]
    p = n // 2
    h, w, c = x.shape
    xp = np.pad(x, ((p, p), (p, p), (0, 0)))
    ho, wo = (h + 2 * p - n) // stride + 1, (w + 2 * p - n) // stride + 1
    out = np.zeros((ho, wo, c))
    for yy in range(ho):
        for xx in range(wo):
            for ch in range(c):
                out[yy, xx, ch] = np.sum(xp[yy * stride: yy * stride + n, xx * stride: xx * stride + n, ch]
                                         * k[:, :, 0, ch])
    return out


class TestDepthwiseConv:
    def test_hand_computed_box_filter(self):
        x = jnp.ones((3, 3, 1), jnp.float32)
        k = jnp.ones((3, 3, 1, 1), jnp.float32)
        y = nanotrack.depthwise_conv(x, k, 1)
        assert y.shape == (3, 3, 1)
        np.testing.assert_allclose(np.asarray(y)[:, :, 0], [[4, 6, 4], [6, 9, 6], [4, 6, 4]])

    def test_orientation_is_correlation(self):
        # kernel tap at (0, 0) reads the pixel up-left: out[y, x] = x_in[y - 1, x - 1]
        x = jnp.arange(9, dtype=jnp.float32).reshape(3, 3, 1)
        k = jnp.zeros((3, 3, 1, 1), jnp.float32).at[0, 0, 0, 0].set(1.0)
        y = nanotrack.depthwise_conv(x, k, 1)
        np.testing.assert_array_equal(np.asarray(y)[:, :, 0], [[0, 0, 0], [0, 0, 1], [0, 3, 4]])

    @pytest.mark.parametrize("ksize,stride,out_hw", [(3, 1, (7, 9)), (3, 2, (4, 5)), (5, 1, (7, 9)),
                                                     (5, 2, (4, 5))])
    def test_matches_numpy(self, ksize, stride, out_hw):
        rng = np.random.default_rng(ksize * 10 + stride)
        x = rng.normal(size=(7, 9, 4)).astype(np.float32)
        k = rng.normal(size=(ksize, ksize, 1, 4)).astype(np.float32)
        y = nanotrack.depthwise_conv(jnp.asarray(x), jnp.asarray(k), stride)
        assert y.shape == out_hw + (4,) and y.dtype == jnp.float32
        np.testing.assert_allclose(np.asarray(y), _np_depthwise(x, k, stride), rtol=1e-5, atol=1e-5)

    def test_leading_axes_broadcast(self):
        rng = np.random.default_rng(0)
        x = rng.normal(size=(2, 5, 6, 3)).astype(np.float32)
        shared = rng.normal(size=(3, 3, 1, 3)).astype(np.float32)
        y = np.asarray(nanotrack.depthwise_conv(jnp.asarray(x), jnp.asarray(shared), 2))
        assert y.shape == (2, 3, 3, 3)
        for b in range(2):
            np.testing.assert_allclose(y[b], _np_depthwise(x[b], shared, 2), rtol=1e-5, atol=1e-5)
        per_branch = rng.normal(size=(2, 3, 3, 1, 3)).astype(np.float32)    # one kernel per branch
        y = np.asarray(nanotrack.depthwise_conv(jnp.asarray(x), jnp.asarray(per_branch), 1))
        assert y.shape == (2, 5, 6, 3)
        for b in range(2):
            np.testing.assert_allclose(y[b], _np_depthwise(x[b], per_branch[b], 1), rtol=1e-5, atol=1e-5)


def test_expected_shapes():
    s = nanotrack.expected_shapes()
    assert all(isinstance(v, tuple) for v in s.values())
    # stem 3x3 conv 3 -> 16; block 1: no expansion, depthwise 3x3 on 16, SE 16 -> 8 -> 16
    assert s["backbone/stem/kernel"] == (3, 3, 3, 16) and s["backbone/stem/bias"] == (16,)
    assert "backbone/block1/expand/kernel" not in s
    assert s["backbone/block1/dw/kernel"] == (3, 3, 1, 16)
    assert s["backbone/block1/se/fc1/kernel"] == (16, 8) and s["backbone/block1/se/fc2/kernel"] == (8, 16)
    # block 2: 16 -> 72 expansion, depthwise 3x3, 72 -> 24; block 4: 24 -> 96, dw 5x5, SE 24
    assert s["backbone/block2/expand/kernel"] == (16, 72)
    assert s["backbone/block2/project/kernel"] == (72, 24)
    assert s["backbone/block4/dw/kernel"] == (5, 5, 1, 96)
    assert s["backbone/block4/se/fc1/kernel"] == (96, 24)
    assert s["backbone/block8/project/kernel"] == (144, 48)
    # head: 2 branches; 8 x 8 = 64 correlation channels; tower width 96, depth 6
    assert s["head/kernel/kernel"] == (2, 48, 48)
    assert s["head/ca_fc1/kernel"] == (2, 64, 64)
    assert s["head/dw_0/kernel"] == (2, 3, 3, 1, 64) and s["head/pw_0/kernel"] == (2, 64, 96)
    assert s["head/dw_5/kernel"] == (2, 3, 3, 1, 96) and "head/dw_6/kernel" not in s
    assert s["head/cls_pred/kernel"] == (96, 2) and s["head/reg_pred/kernel"] == (96, 4)
    # the shipped file holds exactly these arrays
    with np.load(nanotrack.default_weights_path(), allow_pickle=False) as z:
        shipped = {k: tuple(z[k].shape) for k in z.files if k != "__config__"}
    assert shipped == s


# =============================================================================== metrics
def test_scored_mask():
    gt = np.array([[0, 0, 5, 5],          # x, y = 0 are fine here (only w, h > 0)
                   [-3, 1, 5, 5],
                   [1, 1, 0, 5],
                   [1, 1, 5, -1],
                   [np.nan, 1, 5, 5],
                   [1, 1, 5, np.inf],
                   [2, 3, 4, 5]], np.float64)
    ok = metrics.scored_mask(gt)
    assert ok.shape == (7,) and ok.dtype == bool
    np.testing.assert_array_equal(ok, [1, 1, 0, 0, 0, 0, 1])
    valid = np.array([1, 0, 1, 1, 1, 1, 1], bool)
    np.testing.assert_array_equal(metrics.scored_mask(gt, valid), [1, 0, 0, 0, 0, 0, 1])
    # an explicit valid=True never rescues an unusable box
    np.testing.assert_array_equal(metrics.scored_mask(gt, np.ones(7, bool)), ok)
    assert metrics.scored_mask([1, 2, 3, 4]).shape == (1,)
    with pytest.raises(ValueError, match="valid has 2 entries for 7 frames"):
        metrics.scored_mask(gt, [True, False])
    with pytest.raises(ValueError, match=r"boxes must be \(N, 4\)"):
        metrics.scored_mask(np.zeros((3, 3)))


# =============================================================================== pairs
class TestRegionOf:
    H, W = 33, 41                 # odd sides: the mean of 0..40 (x) and 0..32 (y) is an integer

    def frame(self):
        f = np.zeros((self.H, self.W, 3), np.uint8)
        f[:, :, 0] = np.arange(self.W)[None, :]
        f[:, :, 1] = np.arange(self.H)[:, None]
        f[:, :, 2] = 7
        return f

    def test_unit_scale_window_is_a_plain_crop(self):
        # box centre (20, 16), 8 x 8, radius 1 -> window 16 x 16 around it: x 12..27, y 8..23
        reg, fill = pairs.RegionCache.region_of(self.frame(), np.array([20.0, 16.0, 8.0, 8.0]), 1.0, 16)
        assert reg.shape == (16, 16, 3) and reg.dtype == np.uint8
        assert fill.shape == (3,) and fill.dtype == np.float32
        np.testing.assert_array_equal(fill, [20.0, 16.0, 7.0])         # mean of 0..40, 0..32, 7
        np.testing.assert_array_equal(reg, self.frame()[8:24, 12:28])

    def test_outside_the_frame_is_the_mean_colour(self):
        # window x -4..11, y -4..11: its first 4 rows and columns lie outside the frame
        reg, fill = pairs.RegionCache.region_of(self.frame(), np.array([4.0, 4.0, 8.0, 8.0]), 1.0, 16)
        np.testing.assert_array_equal(reg[:4].reshape(-1, 3), np.tile([20, 16, 7], (64, 1)))
        np.testing.assert_array_equal(reg[:, :4].reshape(-1, 3), np.tile([20, 16, 7], (64, 1)))
        np.testing.assert_array_equal(reg[4:, 4:], self.frame()[0:12, 0:12])


class TestShrink:
    def test_halves_a_wide_image_by_area(self):
        small = np.arange(8 * 16 * 3, dtype=np.uint8).reshape(8, 16, 3)
        img = np.repeat(np.repeat(small, 2, 0), 2, 1)         # (16, 32): constant 2x2 blocks
        out = pairs.StillSet.shrink(img, 16)                   # longest side 32 -> 16
        assert out.shape == (8, 16, 3) and out.dtype == np.uint8
        np.testing.assert_array_equal(out, small)

    def test_small_images_are_kept(self):
        img = np.arange(10 * 20 * 3, dtype=np.uint8).reshape(10, 20, 3)[:, ::-1]   # not contiguous
        out = pairs.StillSet.shrink(img, 20)
        assert out.flags.c_contiguous
        np.testing.assert_array_equal(out, img)
        np.testing.assert_array_equal(pairs.StillSet.shrink(img, 500), img)

    def test_short_side_never_below_8(self):
        img = np.zeros((10, 200, 3), np.uint8)
        # scale 0.1: width 200 -> 20, height 10 -> 1, raised to 8
        assert pairs.StillSet.shrink(img, 20).shape == (8, 20, 3)
        # tall: (200, 10) -> (20, 8)
        assert pairs.StillSet.shrink(np.zeros((200, 10, 3), np.uint8), 20).shape == (20, 8, 3)


# =============================================================================== reinforce
def test_empty_replay():
    r = reinforce.empty_replay(5, 3, pool=4, n_extra=6)
    for mem, cap in ((r.success, 5), (r.failure, 3)):
        assert mem.maps.shape == (cap, 4, 31, 31) and mem.maps.dtype == jnp.float32
        assert mem.valid.shape == (cap, 4) and mem.valid.dtype == jnp.bool_
        assert mem.extra.shape == (cap, 4, 6) and mem.extra.dtype == jnp.float32
        assert mem.action.shape == (cap,) and mem.action.dtype == jnp.int32
        assert mem.weight.shape == (cap,) and mem.weight.dtype == jnp.float32
        assert mem.tiou.shape == (cap, 4) and bool(jnp.all(jnp.isnan(mem.tiou)))
        assert mem.size.shape == () and int(mem.size) == 0 and mem.size.dtype == jnp.int32
        assert mem.ptr.shape == () and int(mem.ptr) == 0
        assert not bool(mem.valid.any()) and float(jnp.abs(mem.maps).sum()) == 0.0
    assert reinforce.empty_replay(2, 2, pool=1).success.extra.shape == (2, 1, 3)   # n_extra 3


class TestMemorySampleFrames:
    def test_empty_memory_draws_are_not_real(self):
        mem = reinforce.empty_replay(4, 4, pool=2).success
        maps, valid, extra, tiou, real = reinforce.memory_sample_frames(mem, jax.random.PRNGKey(0), 5)
        assert maps.shape == (5, 2, 31, 31) and valid.shape == (5, 2) and extra.shape == (5, 2, 3)
        assert tiou.shape == (5, 2) and real.shape == (5,) and real.dtype == jnp.bool_
        assert not bool(real.any()) and bool(jnp.all(jnp.isnan(tiou)))

    def test_draws_only_stored_decisions_with_their_ious(self):
        mem = reinforce.empty_replay(4, 4, pool=2).success
        ids = jnp.array([1.0, 2.0, 3.0])
        maps = jnp.broadcast_to(ids[:, None, None, None], (3, 2, 31, 31))
        extra = jnp.broadcast_to(ids[:, None, None], (3, 2, 3))
        tiou = jnp.stack([ids / 10, ids / 10 + 0.05], -1)          # (3, 2)
        keep = jnp.array([True, False, True])                       # decisions 1 and 3 stored
        mem = reinforce.memory_add(mem, maps, jnp.ones((3, 2), bool), jnp.zeros(3, jnp.int32),
                                   jnp.ones(3), keep, extra, tiou)
        assert int(mem.size) == 2
        m, v, e, t, real = reinforce.memory_sample_frames(mem, jax.random.PRNGKey(1), 64)
        assert m.shape == (64, 2, 31, 31) and t.shape == (64, 2) and real.shape == (64,)
        drawn = np.asarray(m[:, 0, 0, 0])
        assert set(drawn.tolist()) == {1.0, 3.0}                   # never the dropped one, nor empty slots
        np.testing.assert_allclose(np.asarray(t[:, 0]), drawn / 10, rtol=1e-6)
        np.testing.assert_allclose(np.asarray(t[:, 1]), drawn / 10 + 0.05, rtol=1e-6)
        np.testing.assert_array_equal(np.asarray(e[:, 1, 2]), drawn)
        assert bool(real.all()) and bool(v.all())


# =============================================================================== tracker
def test_effective_pool_size():
    C = config.TrackerConfig
    assert tracker.effective_pool_size(C(variant="single", pool_size=4)) == 1
    assert tracker.effective_pool_size(C(variant="rdt", pool_size=4)) == 4
    assert tracker.effective_pool_size(C(variant="ml", pool_size=7)) == 7
    assert tracker.effective_pool_size(C(variant="oracle", pool_size=2)) == 2
    assert tracker.effective_pool_size(C(variant="rand", pool_size=1)) == 1
    assert type(tracker.effective_pool_size(C())) is int


def _state(valid, ages):
    n = len(valid)
    return tracker.TrackerState(
        pool={"a": jnp.arange(n * 2, dtype=jnp.float32).reshape(n, 2), "b": jnp.zeros((n,), jnp.int32)},
        crops=jnp.zeros((n, 2, 2, 3), jnp.float32),
        valid=jnp.asarray(valid, bool), ages=jnp.asarray(ages, jnp.int32),
        box=jnp.array([5.0, 5.0, 4.0, 4.0]), frame_index=jnp.zeros((), jnp.int32),
        rng=jax.random.PRNGKey(0))


class TestAddTemplate:
    emb = {"a": jnp.array([-1.0, -2.0]), "b": jnp.array(7, jnp.int32)}
    crop = jnp.full((2, 2, 3), 9.0)

    def added(self, valid, ages, keep_initial=True):
        s = _state(valid, ages)
        new = tracker.add_template(s, self.emb, self.crop, config.TrackerConfig(
            pool_size=len(valid), keep_initial=keep_initial))
        return s, new

    def slot_of(self, s, new):
        """The one slot that changed, checking that nothing else did."""
        a = np.asarray(new.pool["a"])
        changed = [i for i in range(a.shape[0]) if not np.array_equal(a[i], np.asarray(s.pool["a"])[i])]
        assert len(changed) == 1
        k = changed[0]
        np.testing.assert_array_equal(a[k], [-1, -2])
        assert int(new.pool["b"][k]) == 7
        np.testing.assert_array_equal(np.asarray(new.crops[k]), np.full((2, 2, 3), 9.0))
        assert bool(new.valid[k]) and int(new.ages[k]) == 0
        for i in set(range(a.shape[0])) - {k}:
            assert int(new.ages[i]) == int(s.ages[i]) and bool(new.valid[i]) == bool(s.valid[i])
            assert float(jnp.abs(new.crops[i]).sum()) == 0.0
        assert new.pool["a"].shape == s.pool["a"].shape and new.pool["a"].dtype == s.pool["a"].dtype
        return k

    def test_first_empty_slot(self):
        s, new = self.added([True, True, False, False], [5, 3, 0, 0])
        assert self.slot_of(s, new) == 2
        np.testing.assert_array_equal(np.asarray(new.valid), [1, 1, 1, 0])
        s, new = self.added([True, False, True, False], [5, 0, 3, 0])
        assert self.slot_of(s, new) == 1

    def test_full_pool_replaces_the_oldest_but_keeps_the_initial(self):
        # slot 0 is the oldest (9) but kept; the oldest of slots 1..3 is slot 2 (7)
        s, new = self.added([True] * 4, [9, 4, 7, 2], keep_initial=True)
        assert self.slot_of(s, new) == 2

    def test_full_pool_without_keep_initial_replaces_slot_0(self):
        s, new = self.added([True] * 4, [9, 4, 7, 2], keep_initial=False)
        assert self.slot_of(s, new) == 0

    def test_one_slot_pool_is_replaced(self):
        s, new = self.added([True], [3], keep_initial=True)
        assert self.slot_of(s, new) == 0


# =============================================================================== train_matching
def test_pair_loss_values_and_sign():
    sp = lambda x: math.log1p(math.exp(-abs(x)))          # log(1 + e^-|x|)
    # zero logits: log 2 per cell
    loss = train_matching.pair_loss(jnp.zeros((3, 3)), jnp.zeros((3, 3)))
    assert loss.shape == () and float(loss) == pytest.approx(math.log(2), rel=1e-6)
    # cells (x=2, z=1) and (x=-1, z=0): both agree -> (sp(2) + sp(1)) / 2
    loss = train_matching.pair_loss(jnp.array([[2.0, -1.0]]), jnp.array([[1.0, 0.0]]))
    assert float(loss) == pytest.approx((sp(2) + sp(1)) / 2, rel=1e-6)
    # a negative pair (all-zero target) and logit +3 everywhere: 3 + sp(3) per cell
    loss = train_matching.pair_loss(jnp.full((2, 2), 3.0), jnp.zeros((2, 2)))
    assert float(loss) == pytest.approx(3 + sp(3), rel=1e-6)
    # sign: a map that agrees with a Gaussian target beats its negation
    g = np.arange(7, dtype=np.float32) - 3
    target = jnp.asarray(np.exp(-0.5 * (g[:, None] ** 2 + g[None, :] ** 2) / 1.5 ** 2))
    agree = 6.0 * (target - 0.5)
    good, bad = float(train_matching.pair_loss(agree, target)), float(train_matching.pair_loss(-agree, target))
    assert good < bad


def test_peak_errors_hand_computed():
    m = 3
    maps = np.zeros((4, m, m), np.float32)
    maps[0, 0, 2] = 1     # peak row 0, col 2
    maps[1, 2, 2] = 1     # peak row 2, col 2
    maps[2, 1, 1] = 1     # peak row 1, col 1
    maps[3, 1, 1] = 1     # negative pair: ignored
    cells = np.array([[0.0, 0.0], [0.5, 0.5], [1.0, 1.0], [np.nan, np.nan]])    # (col, row)
    cell_px = np.array([[1.5, 2.0], [1.5, 2.0], [1.0, 1.0], [1.0, 1.0]])        # px per cell (x, y)
    box_wh = np.array([[6.0, 6.0], [25.0, 25.0], [4.0, 9.0], [5.0, 5.0]])
    z = np.zeros((4, 1, 1, 3), np.float32)
    batch = pairs.Batch(z, z, maps, cells, cell_px, box_wh)
    r = train_matching.peak_errors(maps, batch)
    # pair 0: (2 - 0) * 1.5 = 3 px in x, 0 in y -> 3 px; / sqrt(36) = 0.5
    # pair 1: (1.5 * 1.5, 1.5 * 2) = (2.25, 3) -> 3.75 px; / 25 = 0.15
    # pair 2: on the cell -> 0 px; 0
    assert r["err_px"] == pytest.approx((3 + 3.75 + 0) / 3)
    assert r["err_px_median"] == pytest.approx(3.0)
    assert r["err_box"] == pytest.approx((0.5 + 0.15 + 0) / 3)
    assert r["within_quarter"] == pytest.approx(2 / 3)
    assert all(type(v) is float for v in r.values())


# =============================================================================== train_policy
def test_usable_frames():
    gt = np.array([[1, 1, 5, 5],
                   [-4, 0, 2, 2],       # any finite position
                   [1, 1, 1, 5],        # w = 1: not larger than 1 px
                   [1, 1, 5, 1.5],
                   [np.nan] * 4,
                   [1, 1, -3, 5],
                   [1, 1, np.inf, 5],
                   [1, np.nan, 5, 5]], np.float32)
    idx = train_policy.usable_frames(gt)
    np.testing.assert_array_equal(idx, [0, 1, 3])
    assert idx.dtype.kind == "i"


def _canvas(n, bad=(), name="c"):
    gt = np.tile(np.array([4.0, 4.0, 10.0, 10.0], np.float32), (n, 1))
    gt[list(bad)] = np.nan
    return train_policy.Canvas(name, np.zeros((n, 1, 1, 3), np.uint8), gt)


class TestSampleBatch:
    def test_starts_and_lengths(self):
        c = _canvas(40, bad=[0, 1, 2, 3, 4, 20])
        got, starts, lengths = train_policy.sample_batch(np.random.RandomState(0), [c], 300, 5, 12)
        assert got is c
        assert starts.shape == (300,) and lengths.shape == (300,)
        assert starts.dtype == np.int32 and lengths.dtype == np.int32
        assert set(starts.tolist()) <= set(range(5, 35)) - {20}        # valid, >= 5 frames left
        assert lengths.min() >= 5 and lengths.max() <= 12
        assert np.all(starts + lengths <= 40)
        assert lengths.min() == 5 and lengths.max() == 12               # both ends drawn

    def test_lengths_cut_at_the_sequence_end(self):
        c = _canvas(10)
        _, starts, lengths = train_policy.sample_batch(np.random.RandomState(1), [c], 300, 3, 50)
        assert set(starts.tolist()) <= set(range(0, 7))                # 10 - 3 = 7
        assert np.all(starts + lengths <= 10) and lengths.min() >= 3
        assert np.any(starts + lengths == 10)                           # some were cut at the end
        assert np.any(lengths > 7)                                      # longer than the shortest cut

    def test_picks_one_of_the_sequences(self):
        cs = [_canvas(30, name="a"), _canvas(30, name="b")]
        rs = np.random.RandomState(2)
        names = {train_policy.sample_batch(rs, cs, 4, 5, 10)[0].name for _ in range(20)}
        assert names == {"a", "b"}

    def test_a_sequence_valid_only_on_its_last_frame_is_refused(self):
        c = _canvas(10, bad=range(9))
        with pytest.raises(InputError, match="before its last frame"):
            train_policy.sample_batch(np.random.RandomState(0), [c], 4, 3, 5)

    def test_episodes_stay_within_the_sequence(self):
        c = _canvas(10, bad=list(range(8)))          # frames 8 and 9 valid: start 8, length 2
        _, starts, lengths = train_policy.sample_batch(np.random.RandomState(0), [c], 4, 3, 5)
        np.testing.assert_array_equal(starts, 8)
        np.testing.assert_array_equal(lengths, 2)


# =============================================================================== visualize
class _ColourSeq:
    """Frame i is filled with RGB (10 i, 20, 30); 60 x 80."""

    def __init__(self, n=5, fail=()):
        self.n, self.fail = n, set(fail)

    def __len__(self):
        return self.n

    def frame(self, i):
        if i in self.fail:
            raise datasets.FrameError(f"f{i}.jpg")
        f = np.zeros((60, 80, 3), np.uint8)
        f[:] = (10 * i, 20, 30)
        return f


class _TinySeq:
    """Two 24 x 16 frames."""

    def __len__(self):
        return 2

    def frame(self, i):
        return np.full((12, 18, 3), 90, np.uint8)


def test_write_strip(tmp_path):
    boxes = np.tile([30.0, 20.0, 15.0, 15.0], (5, 1))     # clear of the "#i" text at the top left
    gt = np.tile([55.0, 35.0, 15.0, 15.0], (5, 1))
    p = visualize.write_strip(_ColourSeq(5), boxes, tmp_path / "sub" / "strip.png", gt=gt, n=3, height=60)
    assert p == tmp_path / "sub" / "strip.png" and p.is_file()
    img = cv2.imread(str(p))                      # BGR
    assert img.shape == (60, 3 * 80, 3)           # 3 tiles at their own size (scale 1)
    # tiles show frames linspace(0, 4, 3) = 0, 2, 4; background RGB (10 i, 20, 30) -> BGR
    for k, i in enumerate((0, 2, 4)):
        np.testing.assert_array_equal(img[55, 80 * k + 75], (30, 20, 10 * i))
        np.testing.assert_array_equal(img[20, 80 * k + 38], visualize.PRED)     # top edge of the box
        np.testing.assert_array_equal(img[35, 80 * k + 62], visualize.GT)       # top edge of gt
    # half height: tiles 30 x 40; a label adds a 22-pixel bar
    q = visualize.write_strip(_ColourSeq(5), boxes, tmp_path / "s2.png", n=4, height=30, label="x")
    assert cv2.imread(str(q)).shape == (22 + 30, 4 * 40, 3)
    # a sequence shorter than n: each frame once; a tiny frame is drawn at the tile's size
    r = visualize.write_strip(_ColourSeq(3), boxes, tmp_path / "s3.png", n=6, height=60)
    assert cv2.imread(str(r)).shape == (60, 3 * 80, 3)
    tiny = visualize.write_strip(_TinySeq(), np.tile([8.0, 4.0, 6.0, 6.0], (2, 1)),
                                 tmp_path / "tiny.png", n=6, height=180)
    img = cv2.imread(str(tiny))
    assert img.shape == (180, 2 * 270, 3)
    inside = img[4 * 15 + 10: 10 * 15 - 10, 8 * 15 + 10: 14 * 15 - 10]      # inside the box
    assert (inside == visualize.PRED).all(-1).mean() < 0.05           # a line, not a blob


def test_write_strip_leaves_an_unreadable_frame_out(tmp_path):
    """The demo tracked past a corrupt frame, then failed on it while drawing the strip."""
    from rdt_jax.datasets import FrameError

    class Broken(_ColourSeq):
        def frame(self, i):
            if i == 2:
                raise FrameError(f"f{i}.jpg", "cannot decode image")
            return super().frame(i)
    boxes = np.tile([30.0, 20.0, 15.0, 15.0], (5, 1))
    p = visualize.write_strip(Broken(5), boxes, tmp_path / "s.png", n=3, height=60)
    assert cv2.imread(str(p)).shape == (60, 2 * 80, 3)          # frames 0 and 4; 2 left out

    class Dead(_ColourSeq):
        def frame(self, i):
            raise FrameError(f"f{i}.jpg", "cannot decode image")
    with pytest.raises(OSError, match="none of the frames it shows can be read"):
        visualize.write_strip(Dead(5), boxes, tmp_path / "d.png", n=3, height=60)


def test_write_strip_legend_names_green_only_where_ground_truth_is_drawn(tmp_path, monkeypatch):
    said = []
    real = cv2.putText
    scales = []
    monkeypatch.setattr(cv2, "putText", lambda img, text, *a, **k: (said.append(text), scales.append(a[2]),
                                                                   real(img, text, *a, **k))[2])
    boxes = np.tile([30.0, 20.0, 15.0, 15.0], (5, 1))
    for gt, want in [(np.tile([55.0, 35.0, 15.0, 15.0], (5, 1)), "x  (red: tracker, green: ground truth)"),
                     (np.full((5, 4), np.nan), "x  (red: tracker)"), (None, "x  (red: tracker)")]:
        said.clear()
        visualize.write_strip(_ColourSeq(5), boxes, tmp_path / "s.png", gt=gt, n=2, height=30, label="x")
        assert said[-1] == want, said
    long = "a label far wider than a strip of two small tiles " * 3     # shrunk to fit, not cut
    visualize.write_strip(_ColourSeq(5), boxes, tmp_path / "s.png", n=2, height=30, label=long)
    assert said[-1].startswith(long) and scales[-1] < 0.45
    assert cv2.getTextSize(said[-1], cv2.FONT_HERSHEY_SIMPLEX, scales[-1], 1)[0][0] <= 2 * 40 - 8 or \
        scales[-1] == 0.25                                               # the smallest it goes


def test_fit_text_shrinks_a_caption_to_the_frame():
    text = "matcher=nanotrack variant=single (nanotrack pretrained weights)"
    width = lambda s: cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, s, 1)[0][0]
    assert visualize.fit_text("#1", 300, 0.45, 1) == 0.45                  # fits: unchanged
    s = visualize.fit_text(text, 352, 0.45, 1)
    assert 0.25 <= s < 0.45 and width(s) <= 352
    assert visualize.fit_text(text, 20, 0.45, 1) == 0.25                   # never unreadable
    img = visualize.draw(np.zeros((240, 360, 3), np.uint8), [10, 40, 20, 20], text=text)
    assert not img[:40, -4:].any()                 # the caption ends inside the frame


def _video_frames(path):
    cap = cv2.VideoCapture(str(path))
    w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    n = 0
    while True:
        ok, _ = cap.read()
        if not ok:
            break
        n += 1
    cap.release()
    return n, (w, h)


def test_write_video(tmp_path):
    boxes = np.tile([10.0, 10.0, 20.0, 20.0], (5, 1))
    p = visualize.write_video(_ColourSeq(5), boxes, tmp_path / "v" / "out.mp4", fps=10)
    assert p.is_file() and p.stat().st_size > 0
    assert _video_frames(p) == (5, (80, 60))
    # a frame that cannot be decoded is left out
    q = visualize.write_video(_ColourSeq(5, fail=[2]), boxes, tmp_path / "v2.mp4", gt=boxes)
    assert _video_frames(q) == (4, (80, 60))
    # odd sides are padded to even ones, not cut (the encoder drops an odd row or column)
    o = visualize.write_video(_TinySeq(), boxes[:2], tmp_path / "odd.mp4")
    assert _video_frames(o) == (2, (18, 12))

    class Odd(_ColourSeq):
        def frame(self, i):
            return super().frame(i)[:59, :79]
    assert _video_frames(visualize.write_video(Odd(3), boxes[:3], tmp_path / "o2.mp4")) == (3, (80, 60))


def test_drift_frames_changes_only_the_range_and_grows_with_strength():
    rs = np.random.RandomState(0)
    frames = np.full((6, 8, 8, 3), 100, np.uint8)
    assert train_policy.drift_frames(rs, frames, 0, 6, 0.0) is frames       # strength 0: untouched
    out = train_policy.drift_frames(np.random.RandomState(0), frames, 2, 5, 0.5, knot=2)
    assert out.shape == frames.shape and out.dtype == np.uint8
    np.testing.assert_array_equal(frames, 100)                              # input not modified
    np.testing.assert_array_equal(out[[0, 1, 5]], 100)                      # outside [2, 5)
    assert np.any(out[2:5] != 100)
    dev = [np.abs(train_policy.drift_frames(np.random.RandomState(1), frames, 0, 6, s, knot=2)
                  .astype(float) - 100).mean() for s in (0.1, 0.8)]
    assert dev[0] < dev[1]


def test_aligned_empty_and_is_aligned():
    for shape, dtype in [((3, 5, 3), np.uint8), ((7,), np.float32), ((720, 1280, 3), np.uint8)]:
        a = datasets.aligned_empty(shape, dtype)
        assert a.shape == shape and a.dtype == dtype and a.flags.c_contiguous
        assert a.ctypes.data % datasets.ALIGN == 0 and datasets.is_aligned(a)
    assert datasets.ALIGN == 64
    raw = datasets.aligned_empty((65,))
    assert not datasets.is_aligned(raw[1:])                             # one byte off
    assert not datasets.is_aligned(datasets.aligned_empty((4, 4))[:, ::2])   # not contiguous


def test_swap_red_blue():
    img = np.array([[[1, 2, 3], [4, 5, 6]]], np.uint8)
    out = datasets.swap_red_blue(img)
    np.testing.assert_array_equal(out, [[[3, 2, 1], [6, 5, 4]]])
    assert out.dtype == np.uint8 and out.flags.c_contiguous and out is not img
    assert datasets.is_aligned(out)                                      # device_put takes it as it is
    np.testing.assert_array_equal(datasets.swap_red_blue(out), img)     # its own inverse
    np.testing.assert_array_equal(datasets.swap_red_blue(img[:, ::-1]), [[[6, 5, 4], [3, 2, 1]]])
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        datasets.swap_red_blue(np.zeros((2, 2, 4), np.uint8))


def test_to_uint8_rounds_as_the_api_does():
    # one rule for frames read from files and arrays given to Tracker.init / update
    f = np.array([[0.0, 0.6 / 255, 0.5, 1.0, np.nan, np.inf, -np.inf]], np.float32)
    np.testing.assert_array_equal(datasets.to_uint8(f), [[0, 1, 128, 255, 0, 255, 0]])
    np.testing.assert_array_equal(datasets.to_uint8(np.array([[128, 129, 65535]], np.uint16)),
                                  [[0, 1, 255]])                  # round(v / 257)
    np.testing.assert_array_equal(datasets.to_uint8(np.array([[128, 65535]], ">u2")), [[0, 255]])
    np.testing.assert_array_equal(datasets.to_uint8(np.array([[-5, 300]], np.int32)), [[0, 255]])
    np.testing.assert_array_equal(datasets.to_uint8(np.array([[True, False]])), [[255, 0]])
    with pytest.raises(TypeError, match="unsupported image dtype"):
        datasets.to_uint8(np.zeros((2, 2), np.complex64))
    img = np.random.RandomState(0).rand(4, 5, 3).astype(np.float32)
    np.testing.assert_array_equal(api.as_rgb_uint8(img), datasets.to_uint8(img))


def test_drift_canvas_dispatches_and_a_range_leaves_the_angles_as_they_are():
    frames = np.random.RandomState(2).randint(0, 256, (9, 12, 16, 3)).astype(np.uint8)
    gt = np.tile([4.0, 3.0, 6.0, 5.0], (9, 1)).astype(np.float32)
    c = train_policy.Canvas("c", frames, gt)
    full = train_policy.rotate_frames(np.random.RandomState(0), frames, gt, 0.5, knot=2)
    part = train_policy.drift_canvas(np.random.RandomState(0), c, "rotation", 0.5, 3, 7)
    part2 = train_policy.rotate_frames(np.random.RandomState(0), frames, gt, 0.5, knot=2, lo=3, hi=7)
    np.testing.assert_array_equal(part2[3:7], full[3:7])          # same angles inside the range
    np.testing.assert_array_equal(part2[[0, 1, 2, 7, 8]], frames[[0, 1, 2, 7, 8]])
    assert part.shape == frames.shape and np.any(part[3:7] != frames[3:7])
    np.testing.assert_array_equal(part[:3], frames[:3])
    colour = train_policy.drift_canvas(np.random.RandomState(0), c, "colour", 0.5, 2, 5)
    np.testing.assert_array_equal(colour, train_policy.drift_frames(np.random.RandomState(0), frames, 2, 5, 0.5))
    with pytest.raises(ValueError, match="drift_kind must be one of colour, rotation"):
        train_policy.drift_canvas(np.random.RandomState(0), c, "shear", 0.5)


# ===================================================== box forms, maps, weights, replay
def test_box_forms_by_hand():
    # x=1 y=2 w=3 h=4: centre (1 + 1.5, 2 + 2) = (2.5, 4)
    np.testing.assert_allclose(np.asarray(tracker.xywh_to_cxcywh(jnp.array([1.0, 2, 3, 4]))), [2.5, 4, 3, 4])
    c = jnp.array([[2.5, 4.0, 3.0, 4.0], [10.0, 20.0, 4.0, 2.0]])   # a batch of two
    out = np.asarray(tracker.cxcywh_to_xywh(c))
    assert out.shape == (2, 4)
    np.testing.assert_allclose(out, [[1, 2, 3, 4], [8, 19, 4, 2]])


def test_gaussian_map_width_by_hand():
    g = pairs.gaussian_map(np.array([3.0, 1.0]), 7, 1.5)        # (col 3, row 1)
    assert g.shape == (7, 7) and g.dtype == np.float32
    assert g[1, 3] == pytest.approx(1.0) and g.max() == g[1, 3]
    one = math.exp(-0.5 / 2.25)                                   # one cell away, sigma 1.5
    assert g[1, 4] == pytest.approx(one) and g[2, 3] == pytest.approx(one)
    assert g[2, 4] == pytest.approx(one * one)
    assert g[3, 1] < g[1, 3] and g[3, 1] == pytest.approx(math.exp(-0.5 * 8 / 2.25))


def test_check_like_refuses_missing_extra_and_non_finite_leaves():
    from rdt_jax import weights
    ref = {"a": np.zeros((2, 3), np.float32), "b": {"c": np.zeros(4, np.float32)}}
    weights.check_like("f.npz", ref, {"a": np.ones((2, 3)), "b": {"c": np.ones(4)}}, "matcher")
    with pytest.raises(InputError, match=r"unexpected \['.*z'\]"):
        weights.check_like("f.npz", ref, {"a": np.ones((2, 3)), "b": {"c": np.ones(4)}, "z": np.ones(1)},
                           "matcher")
    with pytest.raises(InputError, match=r"missing \['.*c'\]"):
        weights.check_like("f.npz", ref, {"a": np.ones((2, 3)), "b": {}}, "matcher")
    with pytest.raises(InputError, match="has shape"):
        weights.check_like("f.npz", ref, {"a": np.ones((3, 2)), "b": {"c": np.ones(4)}}, "matcher")
    with pytest.raises(InputError, match="contains NaN or inf"):
        weights.check_like("f.npz", ref, {"a": np.ones((2, 3)), "b": {"c": np.r_[1.0, np.nan, 0, 0]}},
                           "matcher")
    with pytest.raises(InputError, match="missing"):
        weights.check_like("f.npz", ref, None, "policy")


def test_memory_sample_draws_stored_decisions():
    mem = reinforce.empty_memory(8, 2)
    maps = jnp.stack([jnp.full((2, 31, 31), 3.0), jnp.full((2, 31, 31), 4.0)])
    mem = reinforce.memory_add(mem, maps, jnp.ones((2, 2), bool), jnp.array([1, 0]),
                               jnp.array([0.5, 0.25]), jnp.array([True, True]))
    m, v, a, w, e = reinforce.memory_sample(mem, jax.random.PRNGKey(1), 16)
    assert m.shape == (16, 2, 31, 31) and v.shape == (16, 2) and a.shape == (16,) and e.shape == (16, 2, 3)
    pairs_seen = {(int(ai), float(wi), float(mi[0, 0, 0])) for ai, wi, mi in zip(a, w, m)}
    assert pairs_seen <= {(1, 0.5, 3.0), (0, 0.25, 4.0)}             # only what was stored, paired
    assert len(pairs_seen) == 2 and bool(jnp.all(w > 0))


def test_reinforce_loss_sign_and_step():
    from rdt_jax import policy
    net = policy.PolicyNet()
    p = policy.init_policy(jax.random.PRNGKey(0), net)
    maps = jax.random.uniform(jax.random.PRNGKey(2), (3, 31, 31))
    valid = jnp.ones(3, bool)
    lp = float(policy.log_prob(p, maps, valid, 1, net))
    assert lp < 0
    for w in (0.7, -0.7):
        loss = float(reinforce.reinforce_loss(p, maps, valid, 1, w, None, net, False))
        assert loss == pytest.approx(-w * lp, rel=1e-5)
        g = jax.grad(lambda q: reinforce.reinforce_loss(q, maps, valid, 1, w, None, net, False))(p)
        q = jax.tree_util.tree_map(lambda x, d: x - 0.05 * d, p, g)     # one gradient step
        after = float(policy.log_prob(q, maps, valid, 1, net))
        assert (after > lp) if w > 0 else (after < lp)                  # success raises pi(a)
    assert float(reinforce.reinforce_loss(p, maps, valid, 1, 0.7, None, net, False)) > 0


def test_policy_net_from_config():
    cfg = {"policy_extra": 5, "policy_peak_gain": -1, "policy_init_gain": 2, "policy_softmax": True}
    net = train_policy.policy_net(cfg)
    assert (net.n_extra, net.softmax, net.peak_gain, net.init_gain) == (5, True, -1.0, 2.0)
    assert train_policy.policy_net({}) == __import__("rdt_jax.policy", fromlist=["x"]).PolicyNet()


def test_draw_colours_channels_and_scale():
    frame = np.zeros((40, 60, 3), np.uint8)
    frame[..., 0] = 200                                   # red in RGB
    img = visualize.draw(frame, [10, 5, 20, 10], gt=[30, 20, 10, 10], scale=2.0)
    assert img.shape == (80, 120, 3)
    assert img[0, 0].tolist() == [0, 0, 200]               # BGR: red is channel 2
    # predicted box (red) at twice its position: top-left corner (20, 10)
    assert img[10, 20].tolist() == list(visualize.PRED)
    assert img[40, 60].tolist() == list(visualize.GT)       # the ground truth's corner (60, 40)
    assert img[70, 10].tolist() == [0, 0, 200]              # off both boxes: the frame
