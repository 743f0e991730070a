"""Matching-network training: xcorr matcher, pair geometry, train step, exact resume."""
import dataclasses
import functools
import os
import signal
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rdt_jax import crops, matchers, pairs, synthetic, train_matching, weights
from rdt_jax.errors import InputError
from rdt_jax.matchers.xcorr import XCorrMatcher, XCorrNanoMatcher, correlate, resize_matrix

REPO = Path(__file__).resolve().parents[1]


def _config(name, *args):
    from conftest import load_module
    return load_module(REPO / "experiments" / "configs" / f"{name}.py").get_config(*args)


# --------------------------------------------------------------------------- xcorr

def test_xcorr_registered_shapes_and_range():
    m = matchers.get("xcorr")
    assert isinstance(m, XCorrMatcher) and m.learned
    p = jax.eval_shape(m.init_params, jax.random.PRNGKey(0))
    n = sum(x.size for x in jax.tree_util.tree_leaves(p))
    assert 15_000 < n < 60_000
    t = jax.ShapeDtypeStruct((48, 48, 3), jnp.float32)
    s = jax.ShapeDtypeStruct((96, 96, 3), jnp.float32)
    te, se = jax.eval_shape(m.embed_template, p, t), jax.eval_shape(m.embed_search, p, s)
    assert te.shape == (12, 12, 32) and se.shape == (24, 24, 32)
    assert m.corr_size == 13
    assert jax.eval_shape(m.head, p, te, se).shape == (31, 31)
    # values on a small net of the same geometry
    small = XCorrMatcher(template_size=16, search_size=32, channels=(4, 4, 4, 4))
    ps = small.init_params(jax.random.PRNGKey(0))
    ts = jax.random.uniform(jax.random.PRNGKey(1), (16, 16, 3)) * 255
    ss = jax.random.uniform(jax.random.PRNGKey(2), (32, 32, 3)) * 255
    te, se = jax.jit(small.embed_template)(ps, ts), jax.jit(small.embed_search)(ps, ss)
    h = jax.jit(small.head)(ps, te, se)
    assert h.shape == (31, 31) and float(h.min()) >= 0 and float(h.max()) <= 1
    np.testing.assert_allclose(np.asarray(jax.nn.sigmoid(jax.jit(small.logits)(ps, te, se))),
                               np.asarray(h), atol=1e-6)
    # one pixel scale on both crops, and the span the valid correlation covers
    assert m.template_size / (1 + m.template_context) == m.search_size / m.search_factor
    assert m.map_span == (m.search_size - m.template_size) / m.search_size
    with pytest.raises(ValueError):
        XCorrMatcher(map_span=1.0)


def test_xcorr_nano_shapes_frozen_backbone_and_export():
    m = matchers.get("xcorr_nano")
    assert isinstance(m, XCorrNanoMatcher) and m.learned and m.stride == 16
    assert m.template_size / (1 + m.template_context) == m.search_size / m.search_factor == 64
    p = m.init_params(jax.random.PRNGKey(0))
    t = jax.ShapeDtypeStruct((128, 128, 3), jnp.float32)
    s = jax.ShapeDtypeStruct((256, 256, 3), jnp.float32)
    te, se = jax.eval_shape(m.embed_template, p, t), jax.eval_shape(m.embed_search, p, s)
    assert te.shape == (8, 8, 64) and se.shape == (16, 16, 64) and m.corr_size == 9
    assert jax.eval_shape(m.head, p, te, se).shape == (31, 31)
    # values on small crops of the same geometry (the backbone is fully convolutional)
    small = XCorrNanoMatcher(template_size=32, search_size=64)
    t = jax.random.uniform(jax.random.PRNGKey(1), (32, 32, 3)) * 255
    s = jax.random.uniform(jax.random.PRNGKey(2), (64, 64, 3)) * 255

    @jax.jit
    def logits(q):
        return small.logits(q, small.embed_template(q, t), small.embed_search(q, s))

    h = jax.nn.sigmoid(logits(p))
    assert h.shape == (31, 31) and 0 <= float(h.min()) <= float(h.max()) <= 1
    g = jax.jit(jax.grad(lambda q: logits(q).sum()))(p)
    bb = max(float(jnp.abs(x).max()) for x in jax.tree_util.tree_leaves(g["backbone"]))
    ad = max(float(jnp.abs(x).max()) for x in jax.tree_util.tree_leaves(g["features"]))
    assert bb == 0.0 and ad > 0.0                    # only the adjust layers learn
    # a weights file stores the trained layers; the backbone comes from the shipped file
    q = small.export_params(p)
    assert "backbone" not in q and set(q) == {"features", "gain", "bias"}
    np.testing.assert_allclose(np.asarray(logits(q)), np.asarray(logits(p)), rtol=1e-5, atol=1e-5)


def test_xcorr_nano_dw_head_shapes_gradients_and_export():
    from rdt_jax.matchers.xcorr import dw_correlate
    k1, k2 = jax.random.split(jax.random.PRNGKey(5))
    s = jax.random.normal(k1, (7, 8, 3))
    t = jax.random.normal(k2, (3, 4, 3))
    d = jax.jit(dw_correlate)(t, s)
    assert d.shape == (5, 5, 3)
    np.testing.assert_allclose(np.asarray(d.sum(-1)), np.asarray(jax.jit(_ref_corr)(t, s)), atol=1e-4)
    np.testing.assert_allclose(float(d[1, 2, 0]), float((t[..., 0] * s[1:4, 2:6, 0]).sum()), rtol=1e-5)
    with pytest.raises(ValueError):
        XCorrNanoMatcher(head_kind="fc")
    small = XCorrNanoMatcher(template_size=32, search_size=64, head_kind="dw", dw_hidden=8)
    p = small.init_params(jax.random.PRNGKey(0))
    assert p["head"]["dw1"]["kernel"].shape == (64, 8)
    ti = jax.random.uniform(jax.random.PRNGKey(1), (32, 32, 3)) * 255
    si = jax.random.uniform(jax.random.PRNGKey(2), (64, 64, 3)) * 255

    @jax.jit
    def logits(q):
        return small.logits(q, small.embed_template(q, ti), small.embed_search(q, si))

    z = logits(p)
    assert z.shape == (31, 31) and bool(jnp.all(jnp.isfinite(z)))
    assert abs(float(z.mean()) + 4.0) < 0.5          # starts near sigmoid(-4)
    g = jax.jit(jax.grad(lambda q: logits(q).sum()))(p)
    bb = max(float(jnp.abs(x).max()) for x in jax.tree_util.tree_leaves(g["backbone"]))
    hd = max(float(jnp.abs(x).max()) for x in jax.tree_util.tree_leaves(g["head"]))
    ad = max(float(jnp.abs(x).max()) for x in jax.tree_util.tree_leaves(g["features"]))
    assert bb == 0.0 and hd > 0.0 and ad > 0.0
    assert set(small.export_params(p)) == {"features", "head"}


def _ref_corr(t, s):
    h, w, _ = t.shape
    oy, ox = s.shape[0] - h + 1, s.shape[1] - w + 1
    return jnp.stack([jnp.stack([(t * s[y:y + h, x:x + w]).sum() for x in range(ox)])
                      for y in range(oy)])


def test_correlate_matches_reference_value_and_gradient():
    k1, k2 = jax.random.split(jax.random.PRNGKey(3))
    s = jax.random.normal(k1, (7, 8, 3))
    t = jax.random.normal(k2, (3, 4, 3))
    np.testing.assert_allclose(np.asarray(jax.jit(correlate)(t, s)),
                               np.asarray(jax.jit(_ref_corr)(t, s)), atol=1e-4)
    f = lambda fn: (lambda a, b: jnp.sin(fn(a, b)).sum())
    g = jax.jit(jax.grad(f(correlate), argnums=(0, 1)))(t, s)
    r = jax.jit(jax.grad(f(_ref_corr), argnums=(0, 1)))(t, s)
    for a, b in zip(g, r):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-4)
    # a template cut out of the search map peaks where it was cut
    t2 = s[3:6, 2:6]
    c = np.asarray(jax.jit(correlate)(t2, s))
    assert np.unravel_index(c.argmax(), c.shape) == (3, 2)


def test_resize_matrix_is_corner_aligned():
    m = resize_matrix(13, 31)
    np.testing.assert_allclose(m.sum(1), 1.0, atol=1e-6)
    assert m[0, 0] == 1.0 and m[-1, -1] == 1.0 and m[15, 6] == pytest.approx(1.0)


# --------------------------------------------------------------------------- pairs

def _synthetic_cache(geo, opts, n_seq=2, n_frames=10):
    seqs = [synthetic.make_sequence(s, n_frames=n_frames, size=(160, 120)) for s in range(n_seq)]
    r = pairs.region_radius(geo, opts)
    size = int(np.ceil(2 * r * geo.px_per_box))
    return seqs, pairs.RegionCache.build(seqs, r, size, threads=1)


def test_pair_crops_match_tracking_crops():
    """Crops made from the cached regions equal the matcher's own crops of the frame."""
    m = matchers.get("xcorr")
    geo = pairs.Geometry.from_matcher(m)
    opts = pairs.PairOptions()
    seqs, cache = _synthetic_cache(geo, opts, n_seq=1)
    frame = seqs[0].frame(3).astype(np.float32)
    fill = np.asarray(crops.mean_colour(jnp.asarray(frame)))
    box = cache.boxes[3]
    np.testing.assert_allclose(np.asarray(m.template_window(jnp.asarray(box, jnp.float32))),
                               geo.template_window(box), rtol=1e-5)
    ref_t = np.asarray(m.crop_template(jnp.asarray(frame), jnp.asarray(box, jnp.float32), fill))
    got_t = cache.crop(3, geo.template_window(box), geo.template_size)
    win = geo.search_window(box, 1.1) + np.array([7.0, -5.0, 0, 0])
    np.testing.assert_allclose(np.asarray(m.search_window(jnp.asarray(box, jnp.float32), 1.1)),
                               geo.search_window(box, 1.1), rtol=1e-5)
    ref_s = np.asarray(m.crop_search(jnp.asarray(frame), jnp.asarray(win, jnp.float32), fill))
    got_s = cache.crop(3, win, geo.search_size)
    # two bilinear resamplings (region, then crop) and uint8 storage against one
    assert np.abs(got_t - ref_t).mean() < 4.0
    assert np.abs(got_s - ref_s).mean() < 4.0


@pytest.mark.parametrize("name", ["xcorr", "xcorr_nano", "ycnn"])
def test_regions_cover_every_window_misaligned_pairs_ask_for(name):
    """Every template and search window a sequence pair crops, misaligned ones included
    (shifted by up to misalign_shift target sides), lies inside its frame's region."""
    geo = pairs.Geometry.from_matcher(matchers.get(name))
    opts = pairs.PairOptions(p_still=0.0, p_misalign=1.0, augment=True)
    r = pairs.region_radius(geo, opts)
    assert r > pairs.region_radius(geo, pairs.PairOptions(p_still=0.0)) + opts.misalign_shift - 1e-9
    seq = synthetic.make_sequence(1, n_frames=30, size=(320, 240), scale_change=0.3)
    cache = pairs.RegionCache.build([seq], r, 8, threads=1)
    sampler = pairs.PairSampler(geo, opts, cache, None, seed=0)
    worst = []
    crop = cache.crop

    def spy(k, window, size, pre=None, flip=False):
        b = cache.boxes[k]
        lo = (window[:2] - window[2:] / 2 - (b[:2] - r * b[2:])) / b[2:]
        hi = ((b[:2] + r * b[2:]) - (window[:2] + window[2:] / 2)) / b[2:]
        worst.append(min(lo.min(), hi.min()))       # < 0: the window leaves the region
        return crop(k, window, size, pre, flip)

    cache.crop = spy
    for i in range(300):
        sampler._sequence_pair(np.random.default_rng([0, 0, i]), False, True)
    assert len(worst) == 600 and min(worst) >= -1e-9


def test_scale_aware_heights_fall_with_the_search_windows_scale_mismatch():
    geo = pairs.Geometry.from_matcher(matchers.get("xcorr"))
    wh = np.array([30.0, 20.0])
    win = np.array([0.0, 0.0, *(wh * geo.search_factor)])
    assert pairs.scale_height(win, wh, geo, 2.0) == pytest.approx(1.0)
    big = win * np.array([1, 1, 1.25, 1.25])
    small = win * np.array([1, 1, 1 / 1.25, 1 / 1.25])
    assert pairs.scale_height(big, wh, geo, 2.0) == pytest.approx(1 / 1.25 ** 2)
    assert pairs.scale_height(small, wh, geo, 2.0) == pytest.approx(1 / 1.25 ** 2)
    assert pairs.scale_height(big, wh, geo, 4.0) == pytest.approx(1 / 1.25 ** 4)
    # anisotropic: the geometric mean of the sides decides
    assert pairs.scale_height(win * np.array([1, 1, 1.5, 1 / 1.5]), wh, geo, 2.0) == pytest.approx(1.0)
    # in batches: off, every aligned height is 1; on, each is its pair's window mismatch
    base = pairs.PairOptions(p_negative=0.0, p_still=0.0)
    _, cache = _synthetic_cache(geo, base, n_seq=1)
    on = dataclasses.replace(base, scale_power=2.0)
    off_b = pairs.PairSampler(geo, base, cache, None, seed=1).batch(0, 12)
    smp = pairs.PairSampler(geo, on, cache, None, seed=1)
    on_b = smp.batch(0, 12)
    assert np.all(off_b.heights == 1.0)
    np.testing.assert_array_equal(on_b.searches, off_b.searches)    # same stream, other heights
    assert 1 / 1.25 ** 2 - 1e-6 <= on_b.heights.min() < 0.97 and on_b.heights.max() <= 1.0
    for i in range(12):
        t, s_, cell, cell_px, wh_i, h = smp.pair(np.random.default_rng([1, 0, i]))
        win_side = cell_px * (geo.map_size - 1) / geo.map_span
        assert h == pytest.approx(pairs.scale_height(np.r_[0, 0, win_side], wh_i, geo, 2.0))
        assert on_b.heights[i] == pytest.approx(h, rel=1e-6)


def test_target_cell_inverts_peak_offset_and_respects_span():
    m = matchers.get("xcorr")
    geo = pairs.Geometry.from_matcher(m)
    win = np.array([100.0, 80.0, 90.0, 60.0])
    target = np.array([110.0, 74.0])
    cell = pairs.target_cell(target, win, geo)
    g = pairs.gaussian_map(np.round(cell), 31, 1.5)
    assert g.max() == pytest.approx(1.0)
    off, peak = m.peak_offset(jnp.asarray(g))
    back = win[:2] + np.asarray(off) * win[2:]
    cell_px = win[2:] * geo.map_span / 30
    assert np.all(np.abs(back - target) <= 0.5 * cell_px + 1e-6)
    # the crop centre is the middle cell; ycnn's span is the whole crop
    assert np.allclose(pairs.target_cell(win[:2], win, geo), 15.0)
    gy = pairs.Geometry.from_matcher(matchers.get("ycnn"))
    assert np.allclose(pairs.target_cell(win[:2] + win[2:] / 2, win, gy), 30.0)


def test_sampler_is_deterministic_and_covers_the_grid():
    m = matchers.get("xcorr")
    geo = pairs.Geometry.from_matcher(m)
    opts = pairs.PairOptions(p_still=0.0)
    _, cache = _synthetic_cache(geo, opts)
    smp = pairs.PairSampler(geo, opts, cache, None, seed=5)
    a, b, c = smp.batch(7, 16), smp.batch(7, 16), smp.batch(8, 16)
    np.testing.assert_array_equal(a.searches, b.searches)
    np.testing.assert_array_equal(a.targets, b.targets)
    assert not np.array_equal(a.searches, c.searches)
    assert a.templates.shape == (16, 48, 48, 3) and a.searches.shape == (16, 96, 96, 3)
    assert a.targets.shape == (16, 31, 31)
    cells = np.concatenate([smp.batch(i, 16).cells for i in range(4)])
    cells = cells[np.all(np.isfinite(cells), 1)]
    assert cells.min() < 8 and cells.max() > 22       # targets all over the map
    assert np.all((cells > -0.01) & (cells < 30.01))


def test_split_is_by_sequence():
    cfg = _config("matching")
    tr, va = set(cfg.train_sequences), set(cfg.val_sequences)
    assert len(va) == 8 and not tr & va
    data = Path(cfg.data_root)
    if data.is_dir():
        assert tr | va == {p.name for p in data.iterdir() if p.is_dir()}
    bad = _config("matching_smoke")
    bad.train_sequences = ("Crossing",)
    bad.val_sequences = ("Crossing",)
    with pytest.raises(ValueError, match="both"):
        train_matching.build_samplers(bad, train_matching.make_matcher(bad))


# --------------------------------------------------------------------------- training

def test_train_step_runs_and_overfits_a_batch():
    cfg = _config("matching_smoke")
    cfg.learning_rate = 1e-2
    m = train_matching.make_matcher(cfg)
    train_s, _, _, _ = train_matching.build_samplers(cfg, m)
    batch = train_s.batch(0, 8).arrays()
    state = train_matching.create_state(m, cfg, jax.random.PRNGKey(0))
    step = train_matching.make_train_step(m, 0)
    losses = []
    for _ in range(60):  # noqa: B007
        state, met = step(state, batch)
        losses.append(float(met["loss"]))
    assert int(state.step) == 60 and np.all(np.isfinite(losses))
    # soft Gaussian labels: the loss cannot go below their own entropy
    y = np.clip(batch["targets"], 1e-7, 1 - 1e-7)
    floor = float(np.mean(-(y * np.log(y) + (1 - y) * np.log(1 - y))))
    assert np.mean(losses[-5:]) - floor < 0.7 * (np.mean(losses[:3]) - floor)


def test_interrupted_run_resumes_to_identical_params(tmp_path):
    cfg = _config("matching_smoke")
    cfg.val_every = 0          # held-out pairs only at the end: keeps the test short
    full = train_matching.train(cfg, tmp_path / "full", progress=False)
    assert full["step"] == cfg.num_steps and full["stopped"] is None

    def kill_at_4(step, state):
        if step == 4:
            os.kill(os.getpid(), signal.SIGTERM)

    part = train_matching.train(cfg, tmp_path / "part", hooks=[kill_at_4], progress=False)
    assert part["stopped"] == "SIGTERM" and part["step"] == 4
    log_path = tmp_path / "part" / "metrics.jsonl"
    with open(log_path, "a") as f:          # what a run killed past its checkpoint leaves
        f.write('{"kind": "train", "step": 5, "loss": 1e9}\n')

    def twice_at_5(step, state):            # the second signal acts at once
        if step == 5:
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)

    again = train_matching.train(cfg, tmp_path / "part", hooks=[twice_at_5], progress=False)
    assert again["stopped"] == "SIGINT" and again["step"] == 5
    assert not [ln for ln in log_path.read_text().splitlines() if '"loss": 1e9' in ln]
    rest = train_matching.train(cfg, tmp_path / "part", progress=False)
    assert rest["step"] == cfg.num_steps
    for a, b in zip(jax.tree_util.tree_leaves(full["params"]),
                    jax.tree_util.tree_leaves(rest["params"])):
        np.testing.assert_array_equal(a, b)

    run = tmp_path / "part"
    kinds = {__import__("json").loads(ln)["kind"] for ln in (run / "metrics.jsonl").read_text().splitlines()}
    assert {"train", "val", "info"} <= kinds
    assert (run / "curve.png").is_file()
    meta, params, _ = weights.load(run / "xcorr_last.npz")
    assert meta["matcher"] == "xcorr" and meta["matcher_kwargs"]["search_size"] == 32
    assert meta["val_sequences"] == [] and meta["step"] == cfg.num_steps
    m = XCorrMatcher(**{k: (tuple(v) if isinstance(v, list) else v)
                        for k, v in meta["matcher_kwargs"].items()})
    weights.check_like(run / "xcorr_last.npz", m.init_params(jax.random.PRNGKey(0)), params,
                       "matcher")
    # export of the latest checkpoint equals the run's own export (float16 both)
    out = train_matching.export_latest(cfg, run, tmp_path / "exp.npz")
    _, p2, _ = weights.load(out)
    for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(p2)):
        np.testing.assert_array_equal(a, b)
    # a resume with other settings is refused, naming them; a longer run is a resume
    import pytest
    from rdt_jax.errors import InputError
    with pytest.raises(InputError, match="exp_dir is a folder; give a file name"):
        (tmp_path / "exp_dir").mkdir()
        train_matching.export_latest(cfg, run, tmp_path / "exp_dir")
    with pytest.raises(InputError, match=r"exp.npz is a file, not a folder"):
        train_matching.export_latest(cfg, run, tmp_path / "exp.npz" / "x.npz")
    other = _config("matching_smoke")
    other.val_every, other.learning_rate = 0, 0.5
    with pytest.raises(InputError, match=r"started with learning_rate=0.0001 \(now 0.5\)"):
        train_matching.train(other, run, progress=False)
    (run / "config.json").unlink()          # a checkpoint of another shape: one line too
    other.learning_rate, other.matcher_kwargs.channels = cfg.learning_rate, (4, 4, 4, 4)
    with pytest.raises(InputError, match="does not fit this config's network"):
        train_matching.train(other, run, progress=False)
    # a run stopped after its last checkpoint but before its exports does them when rerun
    (run / "xcorr_last.npz").unlink()
    again = train_matching.train(cfg, run, progress=False)
    assert again["step"] == cfg.num_steps and weights.load(run / "xcorr_last.npz")[0]["step"] == 6


def test_bad_matching_settings_are_one_line_before_anything_is_written(tmp_path):
    import pytest
    from rdt_jax.errors import InputError
    for key, value, msg in [("batch_size", 0, "batch_size must be an integer >= 1"),
                            ("log_every", 0, "log_every must be"), ("ckpt_every", 0, "ckpt_every"),
                            ("num_steps", -3, "num_steps must be an integer >= 0"),
                            ("learning_rate", -1.0, "learning_rate must be positive"),
                            ("track_use", "paper,bogus", "track_use names bogus"),
                            ("data_root", str(tmp_path / "none"), "data_root .* is not a folder"),
                            ("data_root", str(tmp_path), "training sequences not found in .*: a$")]:
        cfg = _config("matching_smoke")
        cfg.train_sequences = ("a",)
        setattr(cfg, key, value)
        with pytest.raises(InputError, match=msg):
            train_matching.train(cfg, tmp_path / "run", progress=False)
    (tmp_path / "a").mkdir()                 # training sequences there, a validation one not
    cfg = _config("matching_smoke")
    cfg.data_root, cfg.train_sequences, cfg.val_sequences = str(tmp_path), ("a",), ("a", "v1", "v2")
    with pytest.raises(InputError, match="validation sequences not found in .*: v1, v2$"):
        train_matching.train(cfg, tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()
    for key, value, msg in [("p_flip", 2.0, r"pairs.p_flip must be a probability in \[0, 1\], got 2.0"),
                            ("p_negative", -0.1, "pairs.p_negative must be a probability"),
                            ("p_still", -1.0, "pairs.p_still must be a weight >= 0"),
                            ("sigma", 0.0, r"pairs.sigma must be > 0, got 0.0"),
                            ("max_gap", -5, r"pairs.max_gap must be an integer >= 0 \(frames\), got -5"),
                            ("misalign_gap", -2, "pairs.misalign_gap must be an integer >= 0"),
                            ("shift_jitter", -1.0, "pairs.shift_jitter must be >= 0")]:
        cfg = _config("matching_smoke")
        cfg.pairs[key] = value
        with pytest.raises(InputError, match=msg):
            train_matching.check_config(cfg)
    cfg = _config("matching_smoke")
    cfg.synthetic_sequences, cfg.extra_stills = 0, False        # and no train_sequences
    with pytest.raises(InputError, match="no training data: give train_sequences, synthetic_sequences >= 1"):
        train_matching.check_config(cfg)
    cfg = _config("matching_smoke")
    cfg.pairs.p_sequence, cfg.pairs.p_still = 0.0, 0.0
    with pytest.raises(InputError, match="p_sequence \\+ pairs.p_still must be > 0"):
        train_matching.check_config(cfg)
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError, match="is a file"):
        train_matching.train(_config("matching_smoke"), tmp_path / "file", progress=False)


def test_validation_tracking_is_logged_and_exports_the_best(tmp_path, capsys):
    """A run that tracks its validation sequences (as ``make train-matching`` does every
    ``track_every`` steps and at the end) logs the tracking AUC and exports the best step
    (the ncc baseline goes through the same ``track_auc``; off here to keep the test short).
    Without held-out pairs (``val_batches=0``) no peak error is printed (no "nan")."""
    import json
    import warnings

    from conftest import synthetic_sequences
    cfg = _config("matching_smoke")
    cfg.num_steps, cfg.ckpt_every, cfg.val_every, cfg.val_batches = 2, 2, 0, 0
    cfg.data_root = str(synthetic_sequences(tmp_path / "data", seeds=(5,), n_frames=6))
    cfg.val_sequences = ("syn5",)
    cfg.track_every, cfg.track_at_end, cfg.track_baseline = 100, True, False   # at the end
    cfg.track_max_frames, cfg.track_use = 5, "paper"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = train_matching.train(cfg, tmp_path / "run", progress=False)
    assert out["step"] == 2
    printed = capsys.readouterr()
    assert "nan" not in (printed.out + printed.err).lower()
    assert "peak error" not in printed.out
    assert not [w for w in caught if "legend" in str(w.message)]   # the plot's empty panel
    recs = [json.loads(ln) for ln in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert not [r for r in recs if r["kind"] == "val"]        # no empty validation records
    track = [r for r in recs if r["kind"] in ("track", "baseline")]
    assert [r["kind"] for r in track] == ["track"]
    for r in track:
        assert 0.0 <= r["auc"] <= 1.0 and 0.0 <= r["precision20"] <= 1.0
        assert list(r["sequences"]) == ["syn5"] and r["fps"] > 0
    meta, _, _ = weights.load(tmp_path / "run" / "xcorr.npz")
    assert meta["val_auc"] == max(r["auc"] for r in track if r["kind"] == "track")


def test_tracking_checks_read_the_weights_as_the_file_stores_them(tmp_path, monkeypatch):
    """``as_stored``: the exported part rounded to float16, the rest untouched; the
    validation tracking check tracks with exactly the exported file's weights."""
    from conftest import synthetic_sequences
    m = XCorrMatcher(template_size=16, search_size=32, channels=(8, 8, 8, 8))
    p = jax.tree_util.tree_map(lambda x: np.asarray(x) + np.float32(1e-4),
                               m.init_params(jax.random.PRNGKey(0)))
    extra = np.full(3, 1.0001, np.float32)

    class Backboned:                  # as XCorrNanoMatcher: a frozen part is not exported
        def export_params(self, params):
            return {k: v for k, v in params.items() if k != "frozen"}
    s = train_matching.as_stored(Backboned(), {**p, "frozen": extra})
    assert s["frozen"] is extra                              # not exported: left alone
    assert train_matching.as_stored(m, {"frozen": extra})["frozen"][0] == 1.0   # exported: rounded
    for a, b in zip(jax.tree_util.tree_leaves(p), jax.tree_util.tree_leaves({k: s[k] for k in p})):
        assert b.dtype == np.float32 and b.shape == a.shape
        np.testing.assert_array_equal(b, a.astype(np.float16).astype(np.float32))
    assert any(not np.array_equal(a, b) for a, b in
               zip(jax.tree_util.tree_leaves(p), jax.tree_util.tree_leaves({k: s[k] for k in p})))
    seen = []
    real = train_matching.track_auc

    def spy(matcher, params, *a, **k):
        seen.append(params)
        return real(matcher, params, *a, **k)
    monkeypatch.setattr(train_matching, "track_auc", spy)
    cfg = _config("matching_smoke")
    cfg.num_steps, cfg.ckpt_every, cfg.val_every = 2, 2, 0
    cfg.data_root = str(synthetic_sequences(tmp_path / "data", seeds=(5,), n_frames=6))
    cfg.val_sequences = ("syn5",)
    cfg.track_every, cfg.track_at_end, cfg.track_baseline = 100, True, False
    cfg.track_max_frames, cfg.track_use = 5, "paper"
    train_matching.train(cfg, tmp_path / "run", progress=False)
    _, stored, _ = weights.load(tmp_path / "run" / "xcorr.npz")
    assert len(seen) == 1
    for a, b in zip(jax.tree_util.tree_leaves(stored), jax.tree_util.tree_leaves(seen[0])):
        np.testing.assert_array_equal(a, np.asarray(b))


def test_misaligned_templates_peak_at_their_content_with_iou_height():
    m = matchers.get("xcorr")
    geo = pairs.Geometry.from_matcher(m)
    opts = pairs.PairOptions(p_still=0.0, p_negative=0.0, p_misalign=1.0, misalign_scale=1.0,
                             max_gap=0)
    _, cache = _synthetic_cache(geo, opts, n_seq=1)
    smp = pairs.PairSampler(geo, opts, cache, None, seed=3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        tmpl, _, tgt, win, wh, h, _ = smp._sequence_pair(rng, False, True)
        # Δ = 0: the template was cut around `tgt` at the target's size, in the same frame
        k = int(np.argmin([np.abs(b[2:] - wh).sum() + np.abs(
            cache.crop(j, geo.template_window(np.r_[tgt, wh]), geo.template_size) - tmpl).mean()
            for j, b in enumerate(cache.boxes)]))
        np.testing.assert_allclose(
            cache.crop(k, geo.template_window(np.r_[tgt, wh]), geo.template_size), tmpl)
        assert h == pytest.approx(pairs.box_iou_np(np.r_[tgt, wh], cache.boxes[k]))
        assert 0.0 < h <= 1.0
    # batch targets peak at the pair's height (< 1 for a shifted crop); off: all heights 1
    b = smp.batch(0, 16)
    peak = b.targets.reshape(16, -1).max(1)     # the Gaussian's grid maximum is >= 0.89
    assert np.all(peak <= b.heights + 1e-6) and np.all(peak >= 0.88 * b.heights)
    assert b.heights.min() < 0.9 and b.heights.max() <= 1.0
    off = pairs.PairSampler(geo, pairs.PairOptions(p_still=0.0, p_negative=0.0), cache, None, 3)
    assert np.all(off.batch(0, 8).heights == 1.0)
    assert pairs.box_iou_np(np.array([0, 0, 2, 2.0]), np.array([1, 0, 2, 2.0])) == pytest.approx(1 / 3)


def test_xcorr_nano_head_only_params_work_inside_jit_first():
    """A head-only weights file (the backbone is looked up from the shipped NanoTrack
    file) evaluated first inside jit must not cache tracers (a second call would fail)."""
    from rdt_jax.matchers import xcorr
    m = XCorrNanoMatcher(head_kind="dw")
    p = m.export_params(m.init_params(jax.random.PRNGKey(0)))
    xcorr._nano_backbone.cache_clear()
    assert "backbone" not in p
    t = jnp.zeros((m.template_size, m.template_size, 3))
    s = jnp.zeros((m.search_size, m.search_size, 3))
    f = jax.jit(lambda p, t, s: m.head(p, m.embed_template(p, t), m.embed_search(p, s)))
    assert f(p, t, s).shape == (31, 31)
    assert jax.jit(lambda p, t: m.embed_template(p, t))(p, t + 1).shape[-1] > 0


def test_peak_ranking_hand_computed():
    maps = np.zeros((3, 2, 2), np.float32)
    maps[0, 0, 0], maps[1, 1, 1], maps[2, 0, 1] = 0.9, 0.5, 0.7
    # heights 1.0 > 0.6 > 0.3: comparisons with a gap > 0.2 are (0,1), (0,2), (1,2)
    r = train_matching.peak_ranking(maps, np.array([1.0, 0.6, 0.3]))
    assert r["pairs"] == 3
    assert r["rank_agreement"] == pytest.approx(2 / 3)    # 0.9>0.5, 0.9>0.7, but 0.5<0.7
    np.testing.assert_allclose(r["corr"], np.corrcoef([0.9, 0.5, 0.7], [1.0, 0.6, 0.3])[0, 1])
    flipped = train_matching.peak_ranking(maps, np.array([0.3, 0.6, 1.0]))
    assert flipped["rank_agreement"] == pytest.approx(1 / 3)


def test_quality_head_moves_peak_height_not_position_and_fine_tunes_alone(tmp_path):
    import ml_collections
    base = XCorrNanoMatcher(template_size=32, search_size=64, head_kind="dw", dw_hidden=8)
    qm = XCorrNanoMatcher(template_size=32, search_size=64, head_kind="dw", dw_hidden=8,
                          quality=True)
    p = qm.init_params(jax.random.PRNGKey(0))
    assert p["quality"]["q1"]["kernel"].shape == (64, 8)
    assert p["quality"]["q2"]["kernel"].shape == (2 * 2 * 8, 32)
    ti = jax.random.uniform(jax.random.PRNGKey(1), (32, 32, 3)) * 255
    si = jax.random.uniform(jax.random.PRNGKey(2), (64, 64, 3)) * 255

    # the backbone and adjust layers are shared: embed once, compare the heads
    te, se = jax.jit(qm.embed_template)(p, ti), jax.jit(qm.embed_search)(p, si)

    @functools.partial(jax.jit, static_argnums=0)
    def logits(m, q):
        return m.logits(q, te, se)

    no_q = {k: v for k, v in p.items() if k != "quality"}
    z0, zq = logits(base, no_q), logits(qm, p)
    np.testing.assert_allclose(np.asarray(zq), np.asarray(z0), atol=1e-6)   # starts at 0
    p2 = dict(p, quality=jax.tree_util.tree_map(lambda a: a, p["quality"]))
    p2["quality"]["q3"] = dict(p["quality"]["q3"], bias=jnp.array([-1.5]))
    z2 = logits(qm, p2)
    np.testing.assert_allclose(np.asarray(z2 - z0), -1.5, atol=1e-5)        # a constant shift
    assert int(jnp.argmax(z2)) == int(jnp.argmax(z0))
    # fine-tuning: init_from a weights file without the group; only `quality` trains
    w = weights.save(tmp_path / "w.npz", "xcorr_nano", {}, base.export_params(no_q))
    cfg = ml_collections.ConfigDict({"learning_rate": 1e-2, "trainable": "quality"})
    st = train_matching.create_state(qm, cfg, jax.random.PRNGKey(3))
    st = st.replace(params=train_matching.init_from_file(st.params, w))
    np.testing.assert_allclose(np.asarray(st.params["head"]["dw1"]["kernel"]),
                               np.asarray(no_q["head"]["dw1"]["kernel"]), atol=1e-6)
    # one optimiser step with a gradient on every parameter: only `quality` may move
    new = jax.jit(lambda s: s.apply_gradients(grads=jax.tree_util.tree_map(jnp.ones_like, s.params)))(st)
    moved = {k: max(float(jnp.abs(a - b).max()) for a, b in zip(
        jax.tree_util.tree_leaves(new.params[k]), jax.tree_util.tree_leaves(st.params[k])))
        for k in st.params}
    assert moved["quality"] > 0 and moved["head"] == moved["features"] == moved["backbone"] == 0.0
    with pytest.raises(ValueError, match="not in"):
        train_matching.create_state(qm, ml_collections.ConfigDict(
            {"learning_rate": 1e-3, "trainable": "nope"}), jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="not in this matcher"):
        train_matching.init_from_file(no_q, weights.save(tmp_path / "q.npz", "xcorr_nano", {},
                                                         qm.export_params(p)))


def test_misalign_gap_caps_only_misaligned_pairs():
    """``misalign_gap`` bounds |Δ| for misaligned pairs; aligned pairs keep ``max_gap``."""
    m = matchers.get("xcorr")
    geo = pairs.Geometry.from_matcher(m)
    opts = pairs.PairOptions(p_still=0.0, p_negative=0.0, max_gap=30, misalign_gap=2)
    _, cache = _synthetic_cache(geo, opts, n_seq=1, n_frames=40)
    smp = pairs.PairSampler(geo, opts, cache, None, seed=3)
    calls, crop = [], cache.crop
    cache.crop = lambda k, *a, **kw: calls.append(k) or crop(k, *a, **kw)
    rng = np.random.default_rng(0)
    gaps = {True: [], False: []}
    for _ in range(40):
        for mis in (True, False):
            calls.clear()
            smp._sequence_pair(rng, False, mis)
            gaps[mis].append(abs(calls[1] - calls[0]))      # template frame, search frame
    assert max(gaps[True]) <= 2 and max(gaps[False]) > 2
    # 0 (the default) leaves the misaligned pairs' gap at max_gap
    assert pairs.PairOptions().misalign_gap == 0


def test_export_latest_without_a_checkpoint_is_an_input_error(tmp_path):
    from rdt_jax.errors import InputError
    with pytest.raises(InputError, match="no checkpoint"):
        train_matching.export_latest(_config("matching_smoke"), tmp_path / "empty")
    assert not (tmp_path / "empty").exists()          # nothing made on the way


def test_reference_pairs_keep_the_stream_and_crop_the_true_box():
    """``with_ref`` adds a reference crop per pair, drawn last: every other array of the
    batch is the same as without it, and each reference is some frame's true-box crop."""
    m = matchers.get("xcorr")
    geo = pairs.Geometry.from_matcher(m)
    base = pairs.PairOptions(p_still=0.0, max_gap=5)
    _, cache = _synthetic_cache(geo, base, n_seq=1, n_frames=12)
    b0 = pairs.PairSampler(geo, base, cache, None, seed=1).batch(0, 6)
    ro = dataclasses.replace(base, with_ref=True, p_ref_self=0.5)
    b1 = pairs.PairSampler(geo, ro, cache, None, seed=1).batch(0, 6)
    assert b0.refs is None and "refs" not in b0.arrays()
    for k in ("templates", "searches", "targets", "cells"):
        np.testing.assert_array_equal(getattr(b0, k), getattr(b1, k))
    assert b1.refs.shape == b1.templates.shape and "refs" in b1.arrays()
    truth = [cache.crop(k, geo.template_window(cache.boxes[k]), geo.template_size, flip=f)
             for k in range(len(cache)) for f in (False, True)]
    for r in b1.refs:
        assert min(float(np.abs(r - t).max()) for t in truth) == 0.0


def test_ref_quality_is_a_per_template_constant_against_the_initial_template():
    from rdt_jax.matchers.xcorr import RefQualityHead
    m = XCorrNanoMatcher(template_size=32, search_size=64, head_kind="dw", dw_hidden=8,
                         ref_quality=True)
    p = m.init_params(jax.random.PRNGKey(0))
    assert p["ref_quality"]["r1"]["kernel"].shape == (3 * 64, 16)
    assert p["ref_quality"]["r2"]["kernel"].shape == (2 * 2 * 16, 32)
    # features as the backbone would give them (2×2 template, 4×4 search cells)
    t, r = (jax.random.normal(jax.random.PRNGKey(i), (2, 2, 64)) for i in (1, 3))
    se = jax.random.normal(jax.random.PRNGKey(2), (4, 4, 64))
    q = lambda pr, a, b: float(RefQualityHead().apply({"params": pr["ref_quality"]}, a, b))
    assert q(p, t, r) == 0.0                                                # starts at 0
    logits = jax.jit(m.logits)
    z0 = logits(p, t, se)
    p2 = dict(p, ref_quality=dict(p["ref_quality"], r3=dict(p["ref_quality"]["r3"],
                                                           bias=jnp.array([-2.0]))))
    entry = {"feat": t, "bias": jnp.float32(q(p2, t, r))}
    np.testing.assert_allclose(np.asarray(logits(p2, entry, se) - z0), -2.0, atol=1e-5)
    # with a non-zero last layer the score depends on the reference
    p3 = dict(p, ref_quality=dict(p["ref_quality"], r3=dict(
        kernel=jnp.ones_like(p["ref_quality"]["r3"]["kernel"]), bias=jnp.zeros((1,)))))
    assert q(p3, t, r) != q(p3, t, t)


@dataclasses.dataclass(frozen=True)
class _RefIsTemplate(XCorrMatcher):
    """A pool entry that is its reference's features (so the loss can only see refs)."""

    def pool_embed(self, params, template, ref=None, train=False, rng=None):
        return self.embed_template(params, template) if ref is None else ref


def test_train_step_and_predict_read_reference_templates():
    import ml_collections
    m = _RefIsTemplate(template_size=16, search_size=32, channels=(4, 4, 4, 4))
    st = train_matching.create_state(m, ml_collections.ConfigDict({"learning_rate": 1e-2}),
                                     jax.random.PRNGKey(0))
    ti, ri = (jax.random.uniform(jax.random.PRNGKey(i), (2, 16, 16, 3)) * 255 for i in (1, 2))
    si = jax.random.uniform(jax.random.PRNGKey(3), (2, 32, 32, 3)) * 255
    batch = {"templates": ti, "searches": si, "targets": jnp.zeros((2, 31, 31)), "refs": ri}
    step = train_matching.make_train_step(m)
    loss = lambda b: float(step(st, b)[1]["loss"])
    # the pool entry is the reference's features: the loss follows refs, not templates
    assert loss(batch) != loss(dict(batch, refs=ti))
    assert loss(batch) == loss(dict(batch, templates=ti[::-1]))
    predict = train_matching.make_predict(m)
    np.testing.assert_allclose(np.asarray(predict(st.params, ti, si, ri)),
                               np.asarray(predict(st.params, ri, si, ri)), atol=1e-6)


def test_script_reports_a_bad_override_on_one_line(tmp_path):
    import subprocess
    import sys
    for flag, msg in [("--config.num_step=5", "error: bad --config override: unknown key num_step "
                                              "(--config.num_step); Did you mean"),
                      ("--config.num_steps=abc", "error: bad flag: flag --config.num_steps=abc: invalid literal"),
                      ("--config.num_steps", "error: bad flag: Missing value for flag --config.num_steps"),
                      ("--config.batch_size=0", "error: batch_size must be an integer >= 1")]:
        r = subprocess.run([sys.executable, str(REPO / "experiments/train_matching.py"),
                            f"--config={REPO / 'experiments/configs/matching_smoke.py'}",
                            f"--workdir={tmp_path / 'run'}", flag],
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-1500:]
        assert [ln for ln in r.stderr.splitlines() if ln.startswith("error:")] and msg in r.stderr
        if "bad " in msg:                      # absl's own parser errors: one line, not two, exit 2
            assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_script_help_exits_0(tmp_path):
    """absl exits 1 after the help it was asked for; ``-h`` was an unknown flag."""
    import subprocess
    import sys
    for flag in ("--help", "-h"):
        r = subprocess.run([sys.executable, str(REPO / "experiments/train_matching.py"), flag],
                           capture_output=True, text=True, timeout=120, cwd=tmp_path)
        assert r.returncode == 0 and "--workdir" in r.stdout and not r.stderr, (flag, r.stderr[-500:])
    assert not list(tmp_path.iterdir())
    r = subprocess.run([sys.executable, str(REPO / "experiments/train_matching.py"),
                        f"--config={tmp_path / 'none.py'}"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr == f"error: no config file {tmp_path / 'none.py'}\n", r.stderr


@pytest.mark.parametrize("matcher, kwargs, msg", [
    ("ycnn", {"channels": (8, 8, 8, 8)}, r"'ycnn' does not take matcher_kwargs \['channels'\].*"
                                         r"--config=CONFIG.py:ycnn"),
    ("ncc", {}, "'ncc' has no trainable weights: nothing to train"),
    # its crop windows and cells are not the ones the pairs are built with
    ("nanotrack", {}, "'nanotrack' has its own template_window, search_window, which the training "
                      "pairs do not model")])
def test_a_matcher_that_cannot_train_is_refused_before_anything_is_written(tmp_path, matcher,
                                                                          kwargs, msg):
    from conftest import load_module
    cfg = load_module(REPO / "experiments/configs/matching_smoke.py").get_config()
    cfg.matcher, cfg.matcher_kwargs = matcher, kwargs     # e.g. --config.matcher= after a preset
    with pytest.raises(InputError, match=msg):
        train_matching.train(cfg, tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("name", ["xcorr", "ycnn"])
def test_still_pairs_put_the_label_where_the_template_centre_lands(name):
    """On an image whose pixels hold their own coordinates, the search crop at a still
    pair's labelled cell shows the frame point at the template's centre, through the
    pair's rotation, shear, scale and flip: the label follows the warp."""
    H, W = 200, 250
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    img = np.stack([xx + 0.5, yy + 0.5, np.full_like(xx, 100)], -1)
    geo = pairs.Geometry.from_matcher(matchers.get(name))
    opts = pairs.PairOptions(augment=False, p_sequence=0.0, p_still=1.0)
    stills = pairs.StillSet.__new__(pairs.StillSet)
    stills.images, stills.fills = [img], [img.reshape(-1, 3).mean(0)]
    sampler = pairs.PairSampler(geo, opts, None, stills, seed=0)
    T, S, errs, flips = geo.template_size, geo.search_size, [], 0
    for i in range(100):
        flip = i % 2 == 1
        tmpl, search, tgt, win, wh = sampler._still_pair(np.random.default_rng([1, i]), flip)
        centre = tmpl[T // 2 - 1:T // 2 + 1, T // 2 - 1:T // 2 + 1, :2].mean((0, 1))
        cell = pairs.target_cell(tgt, win, geo)
        if flip:                                  # the label is given in the unflipped crop
            cell[0] = geo.map_size - 1 - cell[0]
        x, y = (cell / (geo.map_size - 1) - 0.5) * geo.map_span * S + S / 2 - 0.5
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        if not (0 <= x0 < S - 1 and 0 <= y0 < S - 1):
            continue
        fx, fy = x - x0, y - y0
        v = (search[y0, x0] * (1 - fx) * (1 - fy) + search[y0, x0 + 1] * fx * (1 - fy)
             + search[y0 + 1, x0] * (1 - fx) * fy + search[y0 + 1, x0 + 1] * fx * fy)[:2]
        errs.append(np.abs(v - centre).max())
        flips += flip
    assert len(errs) > 80 and flips > 30
    assert max(errs) < 0.5                        # frame pixels (a wrong sign is tens off)


def test_a_signal_during_the_setup_is_caught_by_the_runs_handler(tmp_path, monkeypatch):
    """SIGINT before the loop (while the network compiles) reaches the run's flag, which the
    loop acts on at its first step, not a KeyboardInterrupt from inside JAX."""
    import os
    import signal
    cfg = _config("matching_smoke")
    check = train_matching.check_config
    seen = {}

    def check_then_signal(c):
        check(c)
        os.kill(os.getpid(), signal.SIGINT)

    def loop(*args):
        stopper = next(a for a in args if isinstance(a, train_matching._Stop))
        seen["flag"] = stopper.flag
        return {"step": 0, "stopped": "SIGINT"}
    monkeypatch.setattr(train_matching, "check_config", check_then_signal)
    monkeypatch.setattr(train_matching, "_train_loop", loop)
    before = signal.getsignal(signal.SIGINT)
    train_matching.train(cfg, tmp_path / "run", progress=False)
    assert seen == {"flag": True}
    assert signal.getsignal(signal.SIGINT) is before


def test_peak_calibration_scale_choice_scores_the_argmax_against_the_nearest_size():
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    from experiments import peak_calibration
    geo = pairs.Geometry.from_matcher(matchers.get("xcorr"))
    opts = pairs.PairOptions(p_still=0.0)
    _, cache = _synthetic_cache(geo, opts, n_seq=1)
    smp = pairs.PairSampler(geo, opts, cache, None, seed=0)
    calls = []

    def flat(params, t, s, ref):           # every scale's peak is equal: argmax is the first
        calls.append(s.shape)
        return np.zeros((len(s), 31, 31), np.float32)
    ok, near = peak_calibration.scale_choice(smp, flat, None, 2, size_error=0.1)
    assert ok.shape == near.shape == (64,) and calls[0] == (32, geo.search_size, geo.search_size, 3)
    np.testing.assert_array_equal(ok, near == 0)
    assert set(near) == {0, 1, 2}          # ±10 % off: each of 1/1.05, 1 and 1.05 is sometimes nearest
    _, near0 = peak_calibration.scale_choice(smp, flat, None, 1, size_error=0.0)
    assert np.all(near0 == 1)              # the previous size is right: 1.0 is nearest


def test_a_diverging_run_stops_with_one_error_and_keeps_no_nan_weights(tmp_path):
    """learning_rate=1e30: the loss or weights stop being finite within the first steps; the
    run stops with ``TrainingDiverged`` before saving that step (no weights file, no
    checkpoint holding it). A non-finite setting is refused before anything is written."""
    from conftest import load_module
    from rdt_jax.errors import TrainingDiverged

    def _smoke_config():
        return load_module(REPO / "experiments/configs/matching_smoke.py").get_config()
    cfg = _smoke_config()
    cfg.learning_rate, cfg.val_every, cfg.val_batches = 1e30, 0, 0
    with pytest.raises(TrainingDiverged, match=r"not finite at step \d+ \(learning_rate=1e\+30: too large\?\)"):
        train_matching.train(cfg, tmp_path / "nan", progress=False)
    assert not list((tmp_path / "nan").glob("*.npz"))
    cfg = _smoke_config()
    for key, value, name in (("learning_rate", float("inf"), "learning_rate"),
                             ("max_minutes", float("nan"), "max_minutes")):
        cfg = _smoke_config()
        cfg[key] = value
        with pytest.raises(InputError, match=f"{name} must be a finite number"):
            train_matching.train(cfg, tmp_path / "bad", progress=False)
    cfg = _smoke_config()
    cfg.pairs.sigma = float("nan")
    with pytest.raises(InputError, match="pairs.sigma must be a finite number"):
        train_matching.train(cfg, tmp_path / "bad", progress=False)
    assert not (tmp_path / "bad").exists()


def test_a_data_error_leaves_no_new_run_folder(tmp_path):
    """A corrupt training frame fails the run before its first step: a run folder this call
    made is removed again (nothing written), one that was there before is kept."""
    from rdt_jax import datasets
    s = synthetic.make_sequence(5, n_frames=6, size=(96, 72), target_size=(20, 20), name="cut")
    synthetic.write_sequence(s, tmp_path / "data" / "cut")
    f = sorted((tmp_path / "data" / "cut" / "img").iterdir())[3]
    f.write_bytes(f.read_bytes()[:200])
    cfg = _config("matching_smoke")
    cfg.data_root, cfg.train_sequences = str(tmp_path / "data"), ("cut",)
    with pytest.raises(datasets.FrameError, match="0004.jpg"):
        train_matching.train(cfg, tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("kept")
    with pytest.raises(datasets.FrameError):
        train_matching.train(cfg, tmp_path / "mine", progress=False)
    assert (tmp_path / "mine" / "notes.txt").read_text() == "kept"
