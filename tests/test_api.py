"""The Python API end to end on synthetic sequences, and its input checks."""
import warnings
import numpy as np
import pytest

from rdt_jax import InputError, Tracker, matchers, metrics, synthetic


@pytest.fixture(scope="module")
def seq():
    return synthetic.make_sequence(7, n_frames=60, size=(240, 180), motion="walk", speed=3.0,
                                   target_size=(32, 32))


@pytest.fixture(scope="module")
def ncc():
    return Tracker(matcher="ncc", variant="ml")


def test_follows_visible_target_far_better_than_static(seq, ncc):
    frames = [seq.frame(i) for i in range(len(seq))]
    boxes = ncc.track(frames, seq.gt[0])
    assert boxes.shape == (len(seq), 4)
    assert np.all(np.isfinite(boxes)) and np.all(boxes[:, 2:] > 0)
    ours = metrics.evaluate_sequence(boxes, seq.gt, seq.valid).auc
    static = metrics.evaluate_sequence(np.repeat(seq.gt[:1], len(seq), 0), seq.gt, seq.valid).auc
    assert ours > 0.6 and ours > static + 0.25, (ours, static)


@pytest.mark.parametrize("variant", ["ml", "rand", "single", "rdt"])
def test_every_variant_tracks(seq, variant):
    t = Tracker(matcher="ncc", variant=variant, interval=10)
    boxes = t.track([seq.frame(i) for i in range(30)], seq.gt[0])
    assert np.all(np.isfinite(boxes))
    assert t.info.chosen.shape == () and t.info.scores.shape[0] in (1, 4)
    auc = metrics.evaluate_sequence(boxes, seq.gt[:30], seq.valid[:30]).auc
    assert auc > 0.4


def test_rand_boxes_do_not_depend_on_the_sequences_tracked_before(seq):
    """Each ``init`` starts ``rand``'s choices from the same key: a sequence tracked second
    gives the boxes it gives first (as ``rdt eval --jobs`` and subsets rely on), a tracker
    with another seed gives other choices, and only the random variants' cache keys carry
    the stream's revision."""
    frames = [seq.frame(i) for i in range(28)]
    other = synthetic.make_sequence(3, n_frames=8, size=(240, 180), motion="walk", speed=3.0,
                                    target_size=(32, 32))
    fresh = Tracker(matcher="ncc", variant="rand", interval=5)
    first = fresh.track(frames, seq.gt[0])
    chosen_first = []
    fresh.init(frames[0], seq.gt[0])
    for f in frames[1:]:
        fresh.update(f)
        chosen_first.append(int(fresh.info.chosen))
    used = Tracker(matcher="ncc", variant="rand", interval=5)
    used.track([other.frame(i) for i in range(len(other))], other.gt[0])
    np.testing.assert_array_equal(used.track(frames, seq.gt[0]), first)
    assert len(set(chosen_first[10:])) > 1        # the choices are random, not constant
    reseeded = Tracker(matcher="ncc", variant="rand", interval=5, seed=1)
    reseeded.init(frames[0], seq.gt[0])
    chosen_other = []
    for f in frames[1:]:
        reseeded.update(f)
        chosen_other.append(int(reseeded.info.chosen))
    assert chosen_other != chosen_first
    ml = Tracker(matcher="ncc", variant="ml")
    assert ml.fingerprint() == _fingerprint(ml)                 # deterministic: no rng revision
    assert fresh.fingerprint() == _fingerprint(fresh, rng_revision=2)
    assert fresh.fingerprint() != _fingerprint(fresh)


def _fingerprint(t, **extra):
    """``Tracker.fingerprint`` written out: the cache key of a deterministic variant is the
    one it had before the random stream's revision existed."""
    import hashlib
    import json

    import jax
    from rdt_jax import api
    key = {"matcher": t.matcher.name, "config": t.config.to_dict(), "policy": repr(t.policy_net),
           "seed": t.seed, "revision": api.BOXES_REVISION, **extra}
    if t.matcher.name in api.MATCHER_REVISION:       # a matcher's own box revision (ncc: 2)
        key["matcher_revision"] = api.MATCHER_REVISION[t.matcher.name]
    h = hashlib.sha1(json.dumps(key, sort_keys=True).encode())
    for leaf in jax.tree_util.tree_leaves(t.params):
        a = np.asarray(leaf)
        h.update(str((a.shape, a.dtype)).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:12]


def test_oracle_needs_ground_truth(seq):
    t = Tracker(matcher="ncc", variant="oracle")
    t.init(seq.frame(0), seq.gt[0])
    with pytest.raises(InputError, match="ground truth"):
        t.update(seq.frame(1))
    box = t.update(seq.frame(1), gt_box=seq.gt[1])
    assert len(box) == 4


@pytest.mark.parametrize("seed", [-1, 2 ** 32, 2 ** 63, 1.5, "3", True, None])
def test_bad_seeds(seed):
    with pytest.raises(InputError, match="seed must be an integer"):
        Tracker(matcher="ncc", seed=seed)


def test_update_before_init():
    from rdt_jax.errors import NotInitializedError
    for call in ("update", "warm_up"):      # a RuntimeError as before, and an InputError
        for kind in (RuntimeError, InputError, NotInitializedError):
            with pytest.raises(kind, match=f"call init\\(image, box\\) before {call}"):
                getattr(Tracker(matcher="ncc"), call)(np.zeros((10, 10, 3), np.uint8))


@pytest.mark.parametrize("box,msg", [
    ((10, 10, 0, 5), "positive"),
    ((10, 10, -3, 5), "positive"),
    ((np.nan, 1, 2, 3), "NaN"),
    ((500, 500, 10, 10), "outside"),
    ((1, 2, 3), "4 numbers"),
    ("abc", "4 numbers"),
])
def test_bad_boxes(ncc, box, msg):
    with pytest.raises(InputError, match=msg):
        ncc.init(np.zeros((100, 100, 3), np.uint8), box)


@pytest.mark.parametrize("img,msg", [
    ([[1, 2], [3, 4]], "numpy array"),
    (np.zeros((10, 10, 2), np.uint8), "shape"),
    (np.zeros((0, 10, 3), np.uint8), "empty"),
    (np.zeros((4, 10, 10, 3), np.uint8), "shape"),
    (np.zeros((10, 10, 3), np.complex64), "dtype"),
])
def test_bad_images(ncc, img, msg):
    with pytest.raises(InputError, match=msg):
        ncc.init(img, (1, 1, 4, 4))


@pytest.mark.parametrize("img", [
    np.full((40, 50), 128, np.uint8),                      # grayscale
    np.full((40, 50, 1), 128, np.uint8),
    np.full((40, 50, 4), 128, np.uint8),                    # RGBA
    np.full((40, 50, 3), 40000, np.uint16),                 # 16-bit
    np.full((40, 50, 3), 0.5, np.float32),                  # float in [0, 1]
    np.where(np.eye(40, 50)[..., None] > 0, np.nan, 0.3).astype(np.float64) * np.ones(3),  # NaN
    np.zeros((32, 32, 3), np.uint8),                        # tiny, constant colour
])
def test_odd_images_give_valid_boxes(img):
    t = Tracker(matcher="ncc", variant="ml")
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        t.init(img, (5, 5, 10, 10))
    flat = np.ptp(img) == 0          # one value everywhere (a NaN diagonal is not): nothing to match
    assert [str(w.message).split(":")[0] for w in rec] == (
        ["box (5, 5, 10, 10) covers a flat, one-colour region"] if flat else [])
    for _ in range(2):
        b = np.asarray(t.update(img))
        assert np.all(np.isfinite(b)) and b[2] > 0 and b[3] > 0
        h, w = img.shape[:2]
        assert b[0] < w and b[1] < h and b[0] + b[2] > 0 and b[1] + b[3] > 0


def test_one_pixel_box_and_box_larger_than_frame():
    img = (np.random.RandomState(0).rand(60, 80, 3) * 255).astype(np.uint8)
    for box in [(10, 10, 1, 1), (-20, -20, 200, 200)]:
        t = Tracker(matcher="ncc", variant="ml")
        if box[2] < 4:
            with pytest.warns(UserWarning, match=r"box 1x1 is smaller than min_size \(4 px\): the boxes "
                                                 "from the first update on are at least 4 px a side"):
                t.init(img, box)
        else:
            t.init(img, box)
        b = np.asarray(t.update(img))
        assert np.all(np.isfinite(b)) and b[2] >= 4 and b[3] >= 4


def test_bgr_input_matches_rgb():
    s = synthetic.make_sequence(3, n_frames=5, size=(120, 90), target_size=(24, 24))
    a = Tracker(matcher="ncc", variant="ml").track([s.frame(i) for i in range(5)], s.gt[0])
    b = Tracker(matcher="ncc", variant="ml", color="bgr").track(
        [s.frame(i)[:, :, ::-1].copy() for i in range(5)], s.gt[0])
    np.testing.assert_allclose(a, b, atol=1e-4)


def test_bad_weights_file_named(tmp_path):
    p = tmp_path / "w.npz"
    p.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="w.npz"):
        Tracker(matcher="ycnn", weights=str(p))
    with pytest.raises(InputError, match="not found"):
        Tracker(matcher="ycnn", weights=str(tmp_path / "missing.npz"))


def test_mismatched_weights_named(tmp_path):
    import jax
    from rdt_jax import weights
    from rdt_jax.matchers import ycnn
    m = ycnn.YCNNMatcher(template_size=32)
    p = m.init_params(jax.random.PRNGKey(0))
    path = weights.save(tmp_path / "small.npz", "ycnn", {}, p, dtype="float16")
    with pytest.raises(InputError, match="small.npz.*fc1_kernel"):
        Tracker(matcher="ycnn", weights=str(path))


def test_every_matcher_has_a_validated_default_variant():
    from rdt_jax import api, matchers
    from rdt_jax.config import VARIANTS
    shipped = {n for n in matchers.names() if matchers._REGISTRY[n].__module__.startswith("rdt_jax.")}
    assert set(api.BEST_VARIANT) == shipped          # (plug-ins installed here default to ml)
    assert all(v in VARIANTS and v != "oracle" for v in api.BEST_VARIANT.values())
    # a matcher that defaults to `rdt` ships its policy
    for name, v in api.BEST_VARIANT.items():
        if v == "rdt":
            assert (api.WEIGHTS_DIR / f"policy_{name}.npz").is_file(), name


def test_matcher_rebuilt_from_the_weights_files_options(tmp_path):
    import jax
    from rdt_jax import weights
    from rdt_jax.matchers.xcorr import XCorrNanoMatcher
    from rdt_jax.train_matching import matcher_kwargs
    m = XCorrNanoMatcher(template_size=32, search_size=64, head_kind="dw", dw_hidden=8)
    p = m.export_params(m.init_params(jax.random.PRNGKey(0)))
    path = weights.save(tmp_path / "dw.npz", m.name, matcher_kwargs(m), p, dtype="float16")
    t = Tracker(matcher="xcorr_nano", weights=str(path), variant="single")
    assert t.matcher == m
    # a file of another matcher's options that the class does not take: one clear error
    bad = weights.save(tmp_path / "bad.npz", "ncc", {"no_such_option": 1}, {})
    with pytest.raises(InputError, match="bad.npz"):
        Tracker(matcher="ncc", weights=str(bad))


def test_fingerprint_tells_matcher_options_and_configs_apart():
    from rdt_jax.matchers.ncc import NCCMatcher
    a = Tracker(matcher="ncc", variant="ml").fingerprint()
    assert a == Tracker(matcher=NCCMatcher(), variant="ml").fingerprint()
    assert a != Tracker(matcher=NCCMatcher(template_size=40), variant="ml").fingerprint()
    assert a != Tracker(matcher="ncc", variant="single").fingerprint()
    from rdt_jax import api
    try:                                  # the code revision of the boxes is part of the key
        api.BOXES_REVISION += 1
        assert Tracker(matcher="ncc", variant="ml").fingerprint() != a
    finally:
        api.BOXES_REVISION -= 1
    # a matcher's own revision moves its key only
    x = Tracker(matcher="xcorr", variant="ml").fingerprint()
    revs = dict(api.MATCHER_REVISION)
    try:
        api.MATCHER_REVISION["ncc"] = revs.get("ncc", 1) + 1
        assert Tracker(matcher="ncc", variant="ml").fingerprint() != a
        assert Tracker(matcher="xcorr", variant="ml").fingerprint() == x
    finally:
        api.MATCHER_REVISION.clear()
        api.MATCHER_REVISION.update(revs)


def _copy_at(f, aligned: bool):
    """A copy of ``f`` at an ``ALIGN``-aligned address, or at an odd one."""
    from rdt_jax import datasets
    if aligned:
        out = datasets.aligned_empty(f.shape)
    else:
        out = np.empty(f.nbytes + 1, np.uint8)[1:].reshape(f.shape)
    out[...] = f
    return out


def test_frames_aligned_or_not_track_alike_and_stay_the_callers():
    """``update`` takes an aligned frame without a copy and copies any other into a
    buffer it reuses: the boxes are the same either way, and the caller's frames are
    never written."""
    from rdt_jax import datasets
    s = synthetic.make_sequence(4, n_frames=6, size=(120, 90), target_size=(24, 24))
    frames = [s.frame(i) for i in range(6)]
    aligned = [_copy_at(f, True) for f in frames]
    unaligned = [_copy_at(f, False) for f in frames]
    assert all(datasets.is_aligned(a) for a in aligned) and not any(datasets.is_aligned(u) for u in unaligned)
    before = [u.copy() for u in unaligned]
    ta, tu = Tracker(matcher="ncc", variant="ml"), Tracker(matcher="ncc", variant="ml")
    np.testing.assert_array_equal(ta.track(aligned, s.gt[0]), tu.track(unaligned, s.gt[0]))
    for u, b in zip(unaligned, before):
        np.testing.assert_array_equal(u, b)
    # unaligned frames of another size after the first: the buffer is reallocated to fit
    small = [f[:80, :100] for f in frames[:3]]
    assert tu._frame_buf.shape == (90, 120, 3)
    got = tu.track([_copy_at(f, False) for f in small], s.gt[0])
    assert tu._frame_buf.shape == (80, 100, 3) and datasets.is_aligned(tu._frame_buf)
    want = Tracker(matcher="ncc", variant="ml").track([_copy_at(f, True) for f in small], s.gt[0])
    np.testing.assert_array_equal(got, want)


def test_color_checked_when_built_and_matcher_taken_from_the_weights_file():
    from pathlib import Path
    with pytest.raises(InputError, match="color must be 'rgb' or 'bgr'"):
        Tracker(matcher="ncc", color="xyz")
    assert Tracker(matcher="ncc", color="BGR").color == "bgr"
    w = Path(__file__).resolve().parents[1] / "rdt_jax" / "weights"
    assert Tracker(weights=str(w / "xcorr.npz")).matcher.name == "xcorr"
    assert Tracker().matcher.name == "ncc"                       # no weights: the cheap default


def test_a_policy_file_loads_into_the_shipped_matcher_it_was_trained_on():
    """Policy files store no matcher options: the matcher is rebuilt as the shipped matcher
    file says (xcorr_nano's dw head), so its parameters load, and the tracker is the
    shipped matcher's with that policy named separately (same network and parameters)."""
    from pathlib import Path
    import jax
    w = Path(__file__).resolve().parents[1] / "rdt_jax" / "weights"
    t = Tracker(weights=str(w / "policy_xcorr_nano.npz"), variant="rdt")
    ref = Tracker(matcher="xcorr_nano", variant="rdt", policy_weights=str(w / "policy_xcorr_nano.npz"))
    assert t.matcher.name == "xcorr_nano"
    assert t.matcher == ref.matcher and t.policy_net == ref.policy_net
    assert t.fingerprint() == ref.fingerprint()             # config, weights and policy alike
    for a, b in zip(jax.tree_util.tree_leaves(t.params), jax.tree_util.tree_leaves(ref.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_from_weights_takes_the_files_matcher_and_rdt_for_a_policy(tmp_path):
    from pathlib import Path
    w = Path(__file__).resolve().parents[1] / "rdt_jax" / "weights"
    t = Tracker.from_weights(str(w / "policy_ncc.npz"))
    assert t.matcher.name == "ncc" and t.config.variant == "rdt"
    t = Tracker.from_weights(str(w / "xcorr.npz"))
    assert t.matcher.name == "xcorr" and t.config.variant == "ml"
    t = Tracker.from_weights(str(w / "xcorr.npz"), variant="single", interval=20)
    assert t.config.variant == "single" and t.config.interval == 20
    # nanotrack's converted file: its best variant, as --matcher nanotrack alone gives
    t = Tracker.from_weights(str(w / "nanotrack_v2.npz"), matcher="nanotrack")
    assert t.config.variant == "single" == Tracker.from_pretrained(matcher="nanotrack").config.variant
    # the shipped xcorr_nano file (or a copy): the shipped tracker, rdt, as --matcher xcorr_nano
    t = Tracker.from_weights(str(w / "xcorr_nano.npz"))
    assert t.matcher.name == "xcorr_nano" and t.config.variant == "rdt"
    import shutil
    shutil.copy(w / "xcorr_nano.npz", tmp_path / "copy.npz")
    assert Tracker.from_weights(str(tmp_path / "copy.npz")).config.variant == "rdt"
    # other xcorr_nano weights: the shipped policy read the shipped maps, so ml
    from rdt_jax import weights as weights_io
    meta, mp, _ = weights_io.load(w / "xcorr_nano.npz")
    import jax
    mine = jax.tree_util.tree_map(lambda a: np.asarray(a) * 1.01, mp)
    weights_io.save(tmp_path / "mine.npz", meta["matcher"], meta.get("matcher_kwargs", {}), mine,
                    dtype="float16")
    assert Tracker.from_weights(str(tmp_path / "mine.npz")).config.variant == "ml"
    assert Tracker.from_pretrained(matcher="xcorr_nano", weights=str(tmp_path / "mine.npz")).config.variant == "ml"
    assert Tracker.from_pretrained(matcher="xcorr_nano").config.variant == "rdt"
    # from_pretrained(weights=) is from_weights: the file's matcher, rdt for its policy
    t = Tracker.from_pretrained(weights=str(w / "policy_ncc.npz"))
    assert (t.matcher.name, t.config.variant) == ("ncc", "rdt")
    assert Tracker.from_pretrained(weights=str(w / "policy_ncc.npz"), variant="ml").config.variant == "ml"
    with pytest.raises(InputError, match="weights file not found"):
        Tracker.from_pretrained(weights=str(tmp_path / "missing.npz"))
    with pytest.raises(InputError, match="weights file not found"):
        Tracker.from_weights(str(tmp_path / "missing.npz"))
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a weights file")
    with pytest.raises(InputError, match="corrupt or not an .npz file"):
        Tracker.from_weights(str(junk))
    np.savez(tmp_path / "foreign.npz", a=np.zeros(2))          # an .npz without our record
    with pytest.raises(InputError, match="does not say which matcher"):
        Tracker.from_weights(str(tmp_path / "foreign.npz"))
    with pytest.raises(InputError, match="for matcher 'xcorr', not 'ycnn'"):
        Tracker.from_weights(str(w / "xcorr.npz"), matcher="ycnn")


def test_default_variant_rules():
    from rdt_jax.api import default_variant, BEST_VARIANT
    assert default_variant("nanotrack") == "single" and default_variant("xcorr_nano") == "rdt"
    assert default_variant("xcorr_nano", shipped=False) == "ml"         # the policy was not given
    assert default_variant("ncc", shipped=False) == "single"
    assert default_variant("not_listed") == "ml"
    for name in BEST_VARIANT:                                           # a policy asks for rdt
        assert default_variant(name, policy=True) == "rdt" == default_variant(name, True, False)


def test_weights_has_policy(tmp_path):
    from pathlib import Path
    from rdt_jax import api
    w = Path(__file__).resolve().parents[1] / "rdt_jax" / "weights"
    assert api.weights_has_policy(w / "policy_ncc.npz")
    assert not api.weights_has_policy(w / "xcorr.npz")
    assert not api.weights_has_policy(tmp_path / "missing.npz")
    with pytest.raises(InputError, match="holds no matcher parameters, and the shipped xcorr_nano"):
        Tracker(matcher=matchers.get("xcorr_nano"), variant="rdt",
                weights=str(w / "policy_xcorr_nano.npz"))


def test_a_frame_of_another_size_warns_once_and_tracks(seq, ncc):
    ncc.init(seq.frame(0), seq.gt[0])
    small = np.ascontiguousarray(seq.frame(1)[: 150, : 200])
    with pytest.warns(UserWarning, match=r"frame size changed from 240x180 at init to 200x150"):
        box = ncc.update(small)
    assert np.all(np.isfinite(box))
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ncc.update(small)                         # the same size again: no second warning


def test_policy_weights_ask_for_rdt():
    from rdt_jax.api import default_policy
    pw = str(default_policy("ncc"))
    assert Tracker.from_pretrained(matcher="ncc", policy_weights=pw).config.variant == "rdt"
    assert Tracker.from_pretrained(matcher="ncc").config.variant == "single"
    assert Tracker(matcher="ncc", seed=2 ** 32 - 1).seed == 2 ** 32 - 1


def test_a_failed_init_leaves_no_target_and_gt_rows_are_checked(seq, ncc):
    t = Tracker(matcher="ncc", variant="ml")
    t.init(seq.frame(0), seq.gt[0])
    t.update(seq.frame(1))
    with pytest.raises(InputError, match="outside"):
        t.init(seq.frame(2), (5000.0, 10.0, 20.0, 20.0))
    with pytest.raises(RuntimeError, match="init"):       # not the previous target
        t.update(seq.frame(3))
    o = Tracker(matcher="ncc", variant="oracle")
    frames = [seq.frame(i) for i in range(5)]
    with pytest.raises(InputError, match="gt has 3 rows for 5 frames"):
        o.track(frames, seq.gt[0], gt=seq.gt[:3])
    assert o.track(frames, seq.gt[0], gt=seq.gt[:5]).shape == (5, 4)
    assert t.track(frames, seq.gt[0], gt=seq.gt[:3]).shape == (5, 4)   # ml reads no gt


def test_warnings_name_the_callers_line_through_every_wrapper():
    """The min_size and frame-size warnings point at the user's call, whether it goes
    through Tracker, MultiTracker or the OpenCV-style TrackerRDT (not at rdt_jax's code)."""
    import warnings
    from rdt_jax import MultiTracker, TrackerRDT
    img = np.random.default_rng(0).integers(0, 255, (60, 80, 3), dtype=np.uint8)
    calls = [lambda: Tracker(matcher="ncc", variant="ml").init(img, (10, 10, 1, 1)),
             lambda: MultiTracker(matcher="ncc", variant="ml").init(img, [(10, 10, 1, 1)]),
             lambda: TrackerRDT.create(matcher="ncc", variant="ml").init(img[:, :, ::-1], (10, 10, 1, 1))]
    cv = TrackerRDT.create(matcher="ncc", variant="ml")
    cv.init(img, (10, 10, 20, 20))
    calls.append(lambda: cv.update(img[:40]))
    for call in calls:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            call()
        mine = [w for w in caught if "min_size" in str(w.message) or "frame size changed" in str(w.message)]
        assert mine and all(w.filename == __file__ for w in mine), [(w.filename, str(w.message)) for w in caught]


def test_a_flat_target_warns_once_at_init_and_a_textured_one_does_not():
    """A box on one flat colour gives the template nothing to match: ``init`` says so (the
    box is still tracked, and its boxes stay finite); texture anywhere under it does not
    warn, and a 1 px box is judged on the 4 px square about it."""
    from rdt_jax.api import MultiTracker, flat_target
    img = (np.random.RandomState(1).rand(60, 80, 3) * 255).astype(np.uint8)
    img[10:40, 20:60] = (90, 120, 30)
    img[45, 70] = (0, 0, 0)                       # one dark pixel in the textured part
    assert flat_target(img, np.array([22., 12., 30., 20.]))
    assert flat_target(img, np.array([25., 15., 1., 1.]))       # 1 px inside the patch
    assert not flat_target(img, np.array([15., 12., 30., 20.]))    # 5 px of texture
    assert not flat_target(img, np.array([5., 45., 1., 1.]))       # 1 px on noise
    assert not flat_target(img, np.array([69., 44., 2., 2.]))
    img2 = img.copy()
    img2[25, 30] = (91, 120, 30)                  # one grey level is still flat ...
    assert flat_target(img2, np.array([22., 12., 30., 20.]))
    img2[25, 30] = (92, 120, 30)                  # ... two are not
    assert not flat_target(img2, np.array([22., 12., 30., 20.]))
    img3 = np.full_like(img, 50)
    img3[50:, 70:] = img[50:, 70:]
    assert flat_target(img3, np.array([-100., -100., 130., 125.]))  # judged inside the frame
    assert not flat_target(img3, np.array([60., 40., 100., 100.]))
    t = Tracker(matcher="ncc", variant="single")
    with pytest.warns(UserWarning, match=r"box \(22, 12, 30, 20\) covers a flat, one-colour region") as rec:
        t.init(img, (22, 12, 30, 20))
    assert len(rec) == 1 and rec[0].filename == __file__          # the caller's line
    assert np.all(np.isfinite(t.update(img)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t.init(img, (15, 12, 30, 20))
        MultiTracker(tracker=t).init(img, [(15, 12, 30, 20)])
    with pytest.warns(UserWarning, match=r"target\(s\) 1 cover a flat"):
        MultiTracker(tracker=t).init(img, [(15, 12, 30, 20), (22, 12, 30, 20)])
