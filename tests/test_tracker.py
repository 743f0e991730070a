"""Algorithm 1: config numbers, state shapes, selection by variant, pool updates, boxes."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rdt_jax import crops, matchers, policy, tracker
from rdt_jax.config import TrackerConfig
from rdt_jax.errors import InputError
from rdt_jax.matchers.base import PoolOut


def test_paper_numbers():
    c = TrackerConfig()
    assert c.pool_size == 4
    assert c.interval == 50
    assert c.scales == pytest.approx((1.05, 1.0, 1 / 1.05))
    assert c.shift == 0.2 and c.shift_include_center is False   # four shifted crops averaged
    assert c.keep_initial is True
    assert c.variant == "rdt"
    assert c.scale_lr == 1.0 and c.scale_penalty == 1.0 and c.subcell is False
    assert matchers.get("ycnn").search_factor == 2.0
    assert matchers.get("ycnn").template_size == 48 and matchers.get("ycnn").search_size == 120
    hash(c)
    assert c.digest() == TrackerConfig().digest() != c.replace(interval=20).digest()


def test_bad_config():
    with pytest.raises(InputError, match="unknown variant"):
        TrackerConfig(variant="best")
    for kw, msg in [({"interval": "20"}, "interval must be an integer, not '20'"),
                    ({"interval": 2.5}, "interval must be an integer, not 2.5"),
                    ({"pool_size": True}, "pool_size must be an integer, not True"),
                    ({"scale_lr": "0.5"}, "scale_lr must be a number"),
                    ({"keep_initial": 1}, "keep_initial must be True or False, not 1"),
                    ({"variant": 3}, "variant must be a string, not 3")]:
        with pytest.raises(InputError, match=msg):
            TrackerConfig(**kw)
    c = TrackerConfig(interval=np.int64(20), scale_lr=np.float32(0.5), keep_initial=np.bool_(True))
    assert type(c.interval) is int and type(c.scale_lr) is float and type(c.keep_initial) is bool
    assert c.digest() == TrackerConfig(interval=20, scale_lr=0.5).digest()
    from rdt_jax.config import MAX_INTERVAL, MAX_POOL_SIZE
    for kw in ({"interval": 0}, {"interval": MAX_INTERVAL + 1}, {"interval": 2 ** 31}):
        with pytest.raises(InputError, match=r"interval must be in \[1, 10,000,000\] frames"):
            TrackerConfig(**kw)
    for kw in ({"pool_size": 0}, {"pool_size": MAX_POOL_SIZE + 1}):
        with pytest.raises(InputError, match=r"pool_size must be in \[1, 64\]"):
            TrackerConfig(**kw)
    assert TrackerConfig(interval=MAX_INTERVAL, pool_size=MAX_POOL_SIZE).pool_size == 64
    for kw, msg in [({"scale_lr": float("nan")}, "scale_lr"), ({"scale_lr": 1.5}, "scale_lr"),
                    ({"scale_penalty": 0.0}, "scale_penalty"), ({"scale_penalty": float("inf")}, "scale_penalty"),
                    ({"shift": -0.1}, "shift"), ({"min_size": 0.0}, "min_size"),
                    ({"scales": (1.0, float("nan"))}, "scales"), ({"scales": (1.0, -1.0)}, "scales")]:
        with pytest.raises(InputError, match=msg):
            TrackerConfig(**kw)
    # the bounds themselves are allowed: no damping / frozen size, the paper's rule
    TrackerConfig(scale_lr=0.0, scale_penalty=1.0, shift=0.0)


def _setup(variant="ml", name="ncc", **kw):
    m = matchers.get(name)
    cfg = TrackerConfig(variant=variant, **kw)
    p = tracker.Params(m.init_params(jax.random.PRNGKey(0)), policy.init_policy(jax.random.PRNGKey(1)))
    rs = np.random.RandomState(0)
    frame = (rs.rand(120, 160, 3) * 255).astype(np.uint8)
    st = tracker.init_state(p, frame, jnp.array([60.0, 40.0, 30.0, 20.0]), jax.random.PRNGKey(2), m, cfg)
    return m, cfg, p, frame, st


def test_state_shapes_and_step():
    m, cfg, p, frame, st = _setup("rdt")
    assert st.valid.tolist() == [True, False, False, False]
    assert st.crops.shape == (4, 32, 32, 3)
    np.testing.assert_allclose(np.asarray(st.box), [75, 50, 30, 20])
    st2, box, info = tracker.step(p, st, frame, m, cfg)
    assert box.shape == (4,) and info.maps.shape == (4, 31, 31)
    assert info.boxes.shape == (4, 4) and info.scores.shape == (4,) and info.probs.shape == (4,)
    assert int(info.chosen) == 0          # the only valid template
    assert int(st2.frame_index) == 1
    # a static frame: the target stays where it is
    np.testing.assert_allclose(np.asarray(box), [60, 40, 30, 20], atol=1.5)


def test_pool_update_every_K_and_oldest_replaced_keep_initial():
    m, cfg, p, frame, st = _setup("ml", interval=2)
    added = []
    for i in range(12):
        st, _, _ = tracker.step(p, st, frame, m, cfg)
        added.append(np.asarray(st.valid).sum())
    assert added[:6] == [1, 2, 2, 3, 3, 4]        # frames 2, 4, 6 add templates
    # the initial template (slot 0) is never replaced; the others rotate, oldest first
    assert int(st.ages[0]) == 12
    assert sorted(np.asarray(st.ages[1:]).tolist()) == [0, 2, 4]


def test_pool_discards_initial_when_flag_off():
    m, cfg, p, frame, st = _setup("ml", interval=1, keep_initial=False)
    for _ in range(5):
        st, _, _ = tracker.step(p, st, frame, m, cfg)
    assert int(st.ages.max()) < 5


def test_single_variant_has_one_slot_and_never_updates():
    m, cfg, p, frame, st = _setup("single", interval=1)
    for _ in range(3):
        st, _, info = tracker.step(p, st, frame, m, cfg)
    assert st.valid.shape == (1,) and int(info.chosen) == 0


def _fake_out(peaks, boxes):
    return PoolOut(jnp.zeros((len(peaks), 31, 31)), jnp.asarray(boxes, jnp.float32),
                   jnp.asarray(peaks, jnp.float32))


def test_select_by_variant():
    boxes = [[10, 10, 4, 4], [50, 50, 4, 4], [30, 30, 4, 4], [0, 0, 4, 4]]
    out = _fake_out([0.2, 0.9, 0.5, 0.99], boxes)
    valid = jnp.array([True, True, True, False])
    sc = jnp.array([0.1, 0.2, 0.8, 0.9])
    k = jax.random.PRNGKey(0)
    gt = jnp.array([30.0, 30.0, 4.0, 4.0])
    assert int(tracker.select(TrackerConfig(variant="ml"), out, sc, valid, k, gt)) == 1
    assert int(tracker.select(TrackerConfig(variant="rdt"), out, sc, valid, k, gt)) == 2
    assert int(tracker.select(TrackerConfig(variant="single"), out, sc, valid, k, gt)) == 0
    assert int(tracker.select(TrackerConfig(variant="oracle"), out, sc, valid, k, gt)) == 2
    picks = {int(tracker.select(TrackerConfig(variant="rand"), out, sc, valid, jax.random.PRNGKey(i), gt))
             for i in range(40)}
    assert picks == {0, 1, 2}
    # sampling follows pi = s / sum(s): template 2 about 0.8 / 1.1 of the time
    cfg = TrackerConfig(variant="rdt", sample=True)
    draws = [int(tracker.select(cfg, out, sc, valid, jax.random.PRNGKey(i), gt)) for i in range(300)]
    assert 3 not in draws
    assert 0.6 < np.mean(np.asarray(draws) == 2) < 0.85


def test_sanitize_box_never_nan_or_empty():
    prev = jnp.array([10.0, 10.0, 5.0, 5.0])
    b = tracker.sanitize_box(jnp.array([jnp.nan, 1.0, 2.0, 3.0]), prev, (100, 100), 4.0)
    np.testing.assert_allclose(np.asarray(b), np.asarray(prev))
    b = tracker.sanitize_box(jnp.array([-500.0, 900.0, 0.0, 1e6]), prev, (100, 200), 4.0)
    assert np.asarray(b).tolist() == [0.0, 100.0, 4.0, 100.0]


def test_box_iou_and_conversions():
    a = jnp.array([5.0, 5.0, 10.0, 10.0])
    b = jnp.array([10.0, 5.0, 10.0, 10.0])
    np.testing.assert_allclose(float(tracker.box_iou(a, b)), 50 / 150, rtol=1e-6)
    xywh = jnp.array([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(np.asarray(tracker.cxcywh_to_xywh(tracker.xywh_to_cxcywh(xywh))), xywh)


def test_scale_pyramid_picks_larger_scale_for_growing_target():
    """A target that grew 5 % is matched best at scale 1.05 (paper's rule: size jumps)."""
    m = matchers.get("ncc")
    rs = np.random.RandomState(3)
    tex = (rs.rand(24, 24, 3) * 255).astype(np.float32)
    import cv2
    def frame_with(side):
        f = np.full((160, 160, 3), 128, np.float32)
        t = cv2.resize(tex, (side, side), interpolation=cv2.INTER_LINEAR)
        o = 80 - side // 2
        f[o:o + side, o:o + side] = t
        return f.astype(np.uint8)
    cfg = TrackerConfig(variant="single")
    p = tracker.Params({}, None)
    st = tracker.init_state(p, frame_with(40), jnp.array([60.0, 60.0, 40.0, 40.0]), jax.random.PRNGKey(0), m, cfg)
    _, box, _ = tracker.step(p, st, frame_with(46), m, cfg)
    assert float(box[2]) > 40.5
    _, box, _ = tracker.step(p, st, frame_with(34), m, cfg)
    assert float(box[2]) < 39.5
    # damping: half the change
    cfg2 = cfg.replace(scale_lr=0.5)
    st = tracker.init_state(p, frame_with(40), jnp.array([60.0, 60.0, 40.0, 40.0]), jax.random.PRNGKey(0), m, cfg2)
    _, box2, _ = tracker.step(p, st, frame_with(46), m, cfg2)
    np.testing.assert_allclose(float(box2[2]), 41.0, atol=1e-3)


def test_moving_target_is_followed_and_shift_direction():
    m = matchers.get("ncc")
    rs = np.random.RandomState(1)
    bg = (rs.rand(200, 200, 3) * 60).astype(np.uint8)
    tex = (rs.rand(20, 20, 3) * 255).astype(np.uint8)
    def frame(x, y):
        f = bg.copy()
        f[y:y + 20, x:x + 20] = tex
        return f
    cfg = TrackerConfig(variant="single")
    p = tracker.Params({}, None)
    st = tracker.init_state(p, frame(80, 80), jnp.array([80.0, 80.0, 20.0, 20.0]), jax.random.PRNGKey(0), m, cfg)
    st, box, _ = tracker.step(p, st, frame(86, 77), m, cfg)
    np.testing.assert_allclose(np.asarray(box[:2]), [86, 77], atol=1.0)


def test_step_is_jitted_once_per_frame_shape():
    m, cfg, p, frame, st = _setup("ml")
    tracker.step(p, st, frame, m, cfg)
    n0 = tracker.step._cache_size()
    for _ in range(3):
        st, _, _ = tracker.step(p, st, frame, m, cfg)
    assert tracker.step._cache_size() == n0


def test_pool_entries_carry_their_score_against_the_initial_template():
    """``ref_quality``: a template admitted to the pool is scored against slot 0's template
    (the initial one), and the initial one against itself. The backbone is replaced by a
    cheap stand-in (features from a subsampled crop): only the wiring is under test."""
    import dataclasses as dc
    from rdt_jax import crops
    from rdt_jax.matchers.xcorr import RefQualityHead, XCorrNanoMatcher

    @dc.dataclass(frozen=True)
    class Cheap(XCorrNanoMatcher):
        def embed_template(self, params, template, train=False, rng=None):
            return jnp.tile(template[::16, ::16] / 255.0, (1, 1, 22))[..., :64]   # (2, 2, 64)

    m = Cheap(template_size=32, search_size=64, head_kind="dw", dw_hidden=8, ref_quality=True)
    mp = m.init_params(jax.random.PRNGKey(0))
    r3 = mp["ref_quality"]["r3"]
    mp = dict(mp, ref_quality=dict(mp["ref_quality"], r3=dict(
        kernel=jnp.full_like(r3["kernel"], 0.5), bias=jnp.zeros((1,)))))
    p = tracker.Params(mp, None)
    cfg = TrackerConfig(variant="ml", interval=2)
    frame = (np.random.RandomState(0).rand(120, 160, 3) * 255).astype(np.uint8)
    st = tracker.init_state(p, frame, jnp.array([60.0, 40.0, 30.0, 20.0]),
                            jax.random.PRNGKey(2), m, cfg)
    f = tracker.to_float_frame(frame)
    admit = jax.jit(tracker.admit, static_argnames=("matcher", "cfg"))
    st = admit(p, st, f, jnp.array([90.0, 60.0, 30.0, 20.0]), crops.mean_colour(f), m, cfg)
    assert st.valid.tolist() == [True, True, False, False]
    feat, bias = np.asarray(st.pool["feat"]), np.asarray(st.pool["bias"])
    assert feat.shape == (4, 2, 2, 64) and bias.shape == (4,)
    np.testing.assert_allclose(feat[:2], np.stack([m.embed_template(mp, c) for c in st.crops[:2]]),
                               atol=1e-6)
    q = lambda a, b: float(RefQualityHead().apply({"params": mp["ref_quality"]}, a, b))
    np.testing.assert_allclose(bias[:2], [q(feat[0], feat[0]), q(feat[1], feat[0])],
                               rtol=1e-4, atol=1e-6)
    assert abs(bias[1] - bias[0]) > 1e-4


def test_prepare_frame_keeps_uint8_and_sanitises_float():
    u8 = jnp.asarray(_textured_square_frame(0))
    assert tracker.prepare_frame(u8) is u8
    f = jnp.array([[[np.nan, np.inf, -np.inf], [300.0, -4.0, 7.5]]], jnp.float32)
    out = tracker.prepare_frame(f)
    assert out.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(out), [[[0, 255, 0], [255, 0, 7.5]]])


@pytest.mark.exact
def test_step_on_uint8_frame_equals_step_on_its_float_copy():
    m = matchers.get("ncc")
    cfg = TrackerConfig(variant="ml", interval=1)      # admits a template on every step
    p = tracker.Params({}, None)
    f0, f1 = _textured_square_frame(3), np.roll(_textured_square_frame(3), (4, -3), (0, 1))
    box = jnp.array([2.0, 2.0, 40.0, 40.0])            # the search crops leave the frame: padding
    outs = []
    for conv in (lambda a: jnp.asarray(a), lambda a: jnp.asarray(a, jnp.float32)):
        st = tracker.init_state(p, conv(f0), box, jax.random.PRNGKey(0), m, cfg)
        st, b, info = tracker.step(p, st, conv(f1), m, cfg)
        outs.append((np.asarray(b), np.asarray(info.maps), np.asarray(st.crops)))
    for a, b in zip(*outs):
        np.testing.assert_array_equal(a, b)


def _textured_square_frame(seed: int) -> np.ndarray:
    """A 160×160 grey uint8 frame with a smooth random 40×40 texture at (60, 60)."""
    import cv2
    rs = np.random.RandomState(seed)
    tex = cv2.resize((rs.rand(8, 8, 3) * 255).astype(np.float32), (40, 40), interpolation=cv2.INTER_LINEAR)
    f = np.full((160, 160, 3), 128, np.float32)
    f[60:100, 60:100] = tex
    return f.astype(np.uint8)


def test_scale_from_initial_keeps_the_initial_templates_size():
    """A template cut from a box 25 % too large sees the target small, so it grows the box;
    with ``scale_from="initial"`` the box keeps that template's position and takes the
    initial template's size."""
    from rdt_jax import crops
    m = matchers.get("ncc")
    frame = _textured_square_frame(3)
    p = tracker.Params({}, None)
    with pytest.raises(ValueError, match="scale_from"):
        TrackerConfig(scale_from="largest")
    cfg = TrackerConfig(variant="oracle")
    st = tracker.init_state(p, frame, jnp.array([60.0, 60.0, 40.0, 40.0]), jax.random.PRNGKey(0), m, cfg)
    ff = tracker.to_float_frame(jnp.asarray(frame))
    st = tracker.admit(p, st, ff, jnp.array([80.0, 80.0, 50.0, 50.0]), crops.mean_colour(ff), m, cfg)
    # the oracle takes the template whose box is the "ground truth": a box far larger than
    # any template gives picks the one that grew the box most, slot 1 (cut too large)
    _, box, info = tracker.step(p, st, frame, m, cfg, gt_box=np.array([55.0, 55.0, 50.0, 50.0]))
    b = np.asarray(info.boxes)
    assert int(info.chosen) == 1
    assert b[1, 2] > b[0, 2] + 1 and b[0, 2] == pytest.approx(40.0, abs=0.5)
    np.testing.assert_allclose(np.asarray(box)[2:], b[1, 2:], atol=1e-3)        # the paper's rule
    _, box, info = tracker.step(p, st, frame, m, cfg.replace(scale_from="initial"),
                                gt_box=np.array([55.0, 55.0, 50.0, 50.0]))
    box = np.asarray(box)
    assert int(info.chosen) == 1
    np.testing.assert_allclose(box[2:], b[0, 2:], atol=1e-3)
    np.testing.assert_allclose(box[:2] + box[2:] / 2, b[1, :2], atol=1e-3)
    # "blend": the size is the geometric mean of the two templates' sizes, the position
    # still the chosen template's
    _, box, info = tracker.step(p, st, frame, m, cfg.replace(scale_from="blend"),
                                gt_box=np.array([55.0, 55.0, 50.0, 50.0]))
    box = np.asarray(box)
    assert int(info.chosen) == 1
    np.testing.assert_allclose(box[2:], np.sqrt(b[0, 2:] * b[1, 2:]), atol=1e-3)
    assert b[0, 2] + 0.5 < box[2] < b[1, 2] - 0.5
    np.testing.assert_allclose(box[:2] + box[2:] / 2, b[1, :2], atol=1e-3)


def test_admit_from_initial_cuts_the_new_template_at_the_initial_templates_box():
    """The paper cuts each new template at the tracked box; ``admit_from="initial"`` cuts
    it at the box the initial template gives in that frame, even when another template
    steered the box."""
    from rdt_jax import crops
    m = matchers.get("ncc")
    frame = _textured_square_frame(4)
    p = tracker.Params({}, None)
    with pytest.raises(ValueError, match="admit_from"):
        TrackerConfig(admit_from="chosen")
    cfg = TrackerConfig(variant="oracle", interval=1)
    st = tracker.init_state(p, frame, jnp.array([60.0, 60.0, 40.0, 40.0]), jax.random.PRNGKey(0), m, cfg)
    ff = tracker.to_float_frame(jnp.asarray(frame))
    fill = crops.mean_colour(ff)
    st = tracker.admit(p, st, ff, jnp.array([88.0, 80.0, 50.0, 50.0]), fill, m, cfg)   # offset template
    gt = np.array([63.0, 55.0, 50.0, 50.0])         # where the offset template points
    outs = {}
    for mode in ("box", "initial"):
        new, box, info = tracker.step(p, st, frame, m, cfg.replace(admit_from=mode), gt_box=gt)
        b = np.asarray(info.boxes)
        assert int(info.chosen) == 1 and abs(b[1, 0] - b[0, 0]) > 4      # the offset one steered
        assert int(np.sum(np.asarray(new.valid))) == 3
        outs[mode] = np.asarray(new.crops[2])
        bx = np.asarray(box)
        cut = np.r_[bx[:2] + bx[2:] / 2, bx[2:]] if mode == "box" else b[0]    # centre form
        want = m.crop_template(ff, jnp.asarray(cut, jnp.float32), fill)
        np.testing.assert_allclose(outs[mode], np.asarray(want), atol=1e-3)
    assert np.abs(outs["box"] - outs["initial"]).mean() > 1.0


def test_template_mix_blends_each_new_pool_entry_with_the_initial_one():
    """``template_mix=w``: a new template's pool entry is ``w * initial + (1 - w) * new``;
    0 (the paper) stores the new template alone; the initial entry is never changed."""
    from rdt_jax import crops
    m = matchers.get("ncc")
    frame = _textured_square_frame(5)
    p = tracker.Params({}, None)
    with pytest.raises(ValueError, match="template_mix"):
        TrackerConfig(template_mix=1.5)
    ff = tracker.to_float_frame(jnp.asarray(frame))
    fill = crops.mean_colour(ff)
    cut = jnp.array([88.0, 80.0, 50.0, 50.0])
    entries = {}
    for w in (0.0, 0.25, 1.0):
        cfg = TrackerConfig(template_mix=w)
        st = tracker.init_state(p, frame, jnp.array([60.0, 60.0, 40.0, 40.0]), jax.random.PRNGKey(0), m, cfg)
        st = tracker.admit(p, st, ff, cut, fill, m, cfg)
        first, new = (jax.tree_util.tree_map(lambda x, i=i: np.asarray(x[i]), st.pool) for i in (0, 1))
        entries[w] = (first, new)
    f0, raw = entries[0.0]
    want = m.pool_embed(p.matcher, m.crop_template(ff, cut, fill), None)
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, np.asarray(b), atol=1e-5), raw, want)
    assert max(np.abs(a - b).max() for a, b in zip(jax.tree_util.tree_leaves(raw),
                                                    jax.tree_util.tree_leaves(f0))) > 1e-2
    for w, (first, new) in entries.items():
        jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, atol=1e-6), first, f0)
        jax.tree_util.tree_map(lambda n, a, b, w=w: np.testing.assert_allclose(n, w * a + (1 - w) * b, atol=1e-5),
                               new, f0, raw)


def _reference_pool(m, params, frame, box, pool, fill, cfg):
    """``evaluate_pool`` written the direct way: every template embeds its own shifted
    search crops (what the shared, scale-skipping implementation must reproduce). Each
    part is jitted only to compile it once instead of dispatching op by op."""
    scales = jnp.asarray(cfg.scales, jnp.float32)
    emb = lambda w: m.embed_search(params, m.crop_search(frame, w, fill))
    unit = int(np.argmin(np.abs(np.asarray(cfg.scales) - 1.0)))

    @jax.jit
    def scale_peaks(pool):
        s_embs = jax.vmap(lambda sc: emb(m.search_window(box, sc)))(scales)
        maps = jax.vmap(lambda t: jax.vmap(lambda s: m.head(params, t, s))(s_embs))(pool)
        peaks_s = maps.reshape(maps.shape[0], len(cfg.scales), -1).max(-1)
        pen = jnp.where(jnp.arange(len(cfg.scales)) == unit, 1.0, cfg.scale_penalty)
        return peaks_s, scales[jnp.argmax(peaks_s * pen[None], axis=1)]
    peaks_s, best_scale = scale_peaks(pool)         # (N, S), (N,)
    offs = [(0.0, -1.0), (0.0, 1.0), (-1.0, 0.0), (1.0, 0.0)] + ([(0.0, 0.0)] if cfg.shift_include_center else [])

    @jax.jit
    def one(t, sc):
        cs = []
        for o in offs:
            c = box[:2] + jnp.asarray(o) * cfg.shift * box[2:]
            w = m.search_window(jnp.concatenate([c, box[2:]]), sc)
            off, _ = m.peak_offset(m.head(params, t, emb(w)), cfg.subcell)
            cs.append(w[:2] + off * w[2:])
        return jnp.stack(cs).mean(0)
    centres = jnp.stack([one(jax.tree_util.tree_map(lambda a: a[i], pool), best_scale[i])
                         for i in range(peaks_s.shape[0])])
    wh = box[2:][None] * (1.0 + cfg.scale_lr * (best_scale[:, None] - 1.0))
    return np.asarray(jnp.concatenate([centres, wh], 1)), np.asarray(peaks_s[:, unit]), np.asarray(best_scale)


@pytest.mark.parametrize("kw", [{}, {"shift_include_center": True, "subcell": True}])
def test_evaluate_pool_shares_search_crops_exactly(kw):
    """Templates cut at different sizes pick different scales; the shared search crops
    (and the skipped scales) give the same boxes and peaks as the direct computation,
    tracking one frame and batched over frames by ``vmap`` (as in the rollouts)."""
    m = matchers.get("ncc")
    cfg = TrackerConfig(variant="ml", scales=(1.1, 1.0, 1 / 1.1, 0.8), **kw)
    rs = np.random.RandomState(5)
    f = jnp.asarray((rs.rand(160, 200, 3) * 255).astype(np.float32))
    fill = f.mean((0, 1))
    box = jnp.array([100.0, 80.0, 40.0, 30.0])
    pool = jax.jit(lambda f: jax.vmap(lambda t: m.embed_template({}, t))(jnp.stack(
        [m.crop_template(f, box * jnp.array([1, 1, s, s]), fill) for s in (1.0, 0.8, 1.25, 1.0)])))(f)
    want_boxes, want_peaks, best = _reference_pool(m, {}, f, box, pool, fill, cfg)
    assert len(set(best.round(4).tolist())) >= 2          # the templates disagree on the scale
    one = jax.jit(lambda fr: m.evaluate_pool({}, fr, box, pool, fill, cfg))
    out = one(f)
    np.testing.assert_allclose(np.asarray(out.boxes), want_boxes, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(np.asarray(out.peaks), want_peaks, rtol=1e-5, atol=1e-6)
    batched = jax.jit(jax.vmap(lambda fr: m.evaluate_pool({}, fr, box, pool, fill, cfg)))(jnp.stack([f, f[::-1]]))
    np.testing.assert_allclose(np.asarray(batched.boxes[0]), want_boxes, rtol=1e-5, atol=1e-4)
    # the second frame of the batch: as tracked alone (itself checked against the direct
    # computation on the first frame above)
    np.testing.assert_allclose(np.asarray(batched.boxes[1]), np.asarray(one(f[::-1]).boxes), rtol=1e-5, atol=1e-4)
    assert not np.allclose(np.asarray(batched.boxes[1]), want_boxes)       # another frame, other boxes


@pytest.mark.parametrize("kw", [{}, {"shift_include_center": True, "scales": (1.2, 1.0, 0.8)}])
def test_crop_windows_list_every_crop_evaluate_pool_makes(kw):
    """Every window ``evaluate_pool`` crops (recorded from inside the jitted call) is one
    that ``crop_windows`` lists, so the padding colour is computed whenever a crop reads it;
    with templates that pick different scales, so that several scales' shifts are cut."""
    base = type(matchers.get("ncc"))
    seen = []

    class Recording(base):
        def crop_search(self, frame, window, fill):
            jax.debug.callback(lambda w: seen.append(np.asarray(w).reshape(-1, 4)), window)
            return super().crop_search(frame, window, fill)
    m = Recording()
    cfg = TrackerConfig(variant="ml", **kw)
    params = m.init_params(jax.random.PRNGKey(0))
    rs = np.random.RandomState(6)
    f = jnp.asarray((rs.rand(240, 320, 3) * 255).astype(np.uint8))
    box = jnp.array([150.0, 110.0, 30.0, 24.0])
    ts = [m.crop_template(f, box * jnp.array([1, 1, s, s]), crops.mean_colour(f)) for s in (1.0, 0.7, 1.4)]
    pool = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[m.pool_embed(params, t) for t in ts])
    out = jax.block_until_ready(jax.jit(lambda b: m.evaluate_pool(params, f, b, pool, crops.mean_colour(f), cfg))(box))
    jax.effects_barrier()
    # the templates picked different scales, so more than one scale's shifts were cut
    assert len(set(np.round(np.asarray(out.boxes)[:, 2], 3).tolist())) >= 2, out.boxes
    assert m.crop_windows(box, cfg) is None              # Recording replaces crop_search
    listed = np.asarray(base().crop_windows(box, cfg))
    assert listed.ndim == 2 and listed.shape[1] == 4
    cropped = np.concatenate(seen)
    assert len(cropped) >= 2
    for w in cropped:
        assert np.min(np.abs(listed - w).max(1)) < 1e-3, (w, listed)


def test_nanotrack_crop_windows_is_its_search_crop():
    """nanotrack's ``evaluate_pool`` crops one window, the one ``crop_windows`` lists
    (recorded eagerly, stopping before the network runs)."""
    seen = []

    class Stop(Exception):
        pass

    class Recording(type(matchers.get("nanotrack"))):
        def crop_search(self, frame, window, fill):
            seen.append(np.asarray(window))
            raise Stop
    f = jnp.zeros((240, 320, 3), jnp.uint8)
    box = jnp.array([150.0, 110.0, 30.0, 24.0])
    with pytest.raises(Stop):
        Recording().evaluate_pool(None, f, box, None, jnp.zeros(3), TrackerConfig())
    listed = np.asarray(matchers.get("nanotrack").crop_windows(box, TrackerConfig()))
    assert listed.shape == (1, 4) and len(seen) == 1
    np.testing.assert_allclose(seen[0], listed[0], rtol=1e-6)
    assert listed[0, 2] > box[2] and listed[0, 3] > box[3]     # the search window holds the box


def test_crop_windows_unknown_for_a_matcher_with_its_own_evaluate_pool():
    class Own(type(matchers.get("ncc"))):
        def evaluate_pool(self, params, frame, box, pool, fill, cfg):
            return super().evaluate_pool(params, frame, box, pool, fill, cfg)
    class OwnCrop(type(matchers.get("ncc"))):
        def crop_search(self, frame, window, fill):
            return super().crop_search(frame, window, fill)

    class OwnTemplate(type(matchers.get("ncc"))):
        def crop_template(self, frame, box, fill):
            return super().crop_template(frame, box, fill)

    class OwnNano(type(matchers.get("nanotrack"))):
        def crop_search(self, frame, window, fill):
            return super().crop_search(frame, window, fill)
    b = jnp.array([50.0, 50.0, 10.0, 10.0])
    for own in (Own, OwnCrop, OwnNano):
        assert own().crop_windows(b, TrackerConfig()) is None, own
    assert OwnTemplate().template_windows(b) is None
    assert OwnTemplate().crop_windows(b, TrackerConfig()).shape == (3 + 12, 4)
    assert matchers.get("ncc").crop_windows(b, TrackerConfig()).shape == (3 + 12, 4)
    assert matchers.get("nanotrack").crop_windows(b, TrackerConfig()).shape == (1, 4)
    np.testing.assert_array_equal(matchers.get("ncc").template_windows(b),
                                  matchers.get("ncc").template_window(b)[None])


@pytest.mark.exact
def test_step_with_lazy_padding_equals_step_with_the_mean_everywhere(monkeypatch):
    """The padding colour is computed only where a crop reads it (``crops.padding_colour``):
    boxes, maps and pool crops are bit for bit those of the mean computed every frame, for
    a target that walks off the frame's corner while templates are admitted (interval 2)."""
    m = matchers.get("ncc")
    cfg = TrackerConfig(variant="ml", interval=2)
    p = tracker.Params({}, None)
    base = _textured_square_frame(4)
    frames = [np.roll(base, (-12 * i, -12 * i), (0, 1)) for i in range(7)]

    def run(step, init_state):
        st = init_state(p, jnp.asarray(frames[0]), jnp.array([60.0, 60.0, 40.0, 40.0]),
                        jax.random.PRNGKey(0), m, cfg)
        out = []
        for fr in frames[1:]:
            st, b, info = step(p, st, jnp.asarray(fr), m, cfg)
            out.append((np.asarray(b), np.asarray(info.maps), np.asarray(st.crops)))
        return out
    lazy = run(tracker.step, tracker.init_state)
    traced = []

    def mean_everywhere(f, w):
        traced.append(w)
        return tracker.crops.mean_colour(f)
    monkeypatch.setattr(tracker.crops, "padding_colour", mean_everywhere)
    # new functions, so that jit traces them afresh (jitting ``__wrapped__`` reuses the trace)
    eager = run(jax.jit(lambda p, s, f, matcher, cfg: tracker.step.__wrapped__(p, s, f, matcher, cfg),
                        static_argnames=("matcher", "cfg")),
                jax.jit(lambda p, f, b, r, matcher, cfg: tracker.init_state.__wrapped__(p, f, b, r, matcher, cfg),
                        static_argnames=("matcher", "cfg")))
    assert len(traced) >= 3         # init_state, the step and its admission ran the patched fill
    assert lazy[-1][0][0] < 10                             # the box ended at the corner
    for a, b in zip(lazy, eager):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)


def test_options_that_use_the_initial_template_need_keep_initial():
    from rdt_jax import InputError, Tracker
    for kw in ({"scale_from": "blend"}, {"admit_from": "initial"}, {"template_mix": 0.5}):
        with pytest.raises(InputError, match="keep_initial=False lets the pool discard"):
            TrackerConfig(keep_initial=False, **kw)
        TrackerConfig(**kw)                                 # with the initial template kept
    TrackerConfig(keep_initial=False)                       # the paper's rules need no anchor
    with pytest.raises(InputError, match="reference head"):
        Tracker(matcher="xcorr_nano", variant="ml", keep_initial=False)   # shipped: ref_quality
    # the shipped ncc policy reads the is-initial flag and the agreement with slot 0
    with pytest.raises(InputError, match=r"policy reads slot 0 as the initial template \(n_extra=3\)"):
        Tracker.from_pretrained(matcher="ncc", variant="rdt", keep_initial=False)
    Tracker.from_pretrained(matcher="ncc", variant="ml", keep_initial=False)      # no policy read


def test_a_map_that_says_nothing_moves_nothing():
    """Flat maps (a blank frame: NCC gives 0.5 everywhere, up to round-off) tie at every
    cell and every scale: the box stays, it neither walks to the top-left nor grows."""
    from rdt_jax import Tracker
    f = np.full((120, 160, 3), 128, np.uint8)
    for v in ("ml", "single"):
        t = Tracker(matcher="ncc", variant=v)
        with pytest.warns(UserWarning, match="covers a flat, one-colour region"):
            t.init(f, (60, 40, 20, 20))
        for _ in range(4):
            b = t.update(f)
        np.testing.assert_allclose(b, (60, 40, 20, 20), atol=1e-3)
    m = matchers.get("ncc")
    off, peak = m.peak_offset(jnp.full((31, 31), 0.5).at[0, 0].add(1e-7).at[30, 30].add(-1e-7))
    np.testing.assert_allclose(off, 0.0, atol=1e-7)
    off, _ = m.peak_offset(jnp.zeros((31, 31)).at[3, 28].set(1.0))       # a real peak still wins
    np.testing.assert_allclose(off, ((28 / 30 - 0.5) * m.map_span, (3 / 30 - 0.5) * m.map_span), atol=1e-6)
    off, _ = m.peak_offset(jnp.zeros((31, 31)).at[0, 15].set(1.0), subcell=True)  # on the border
    np.testing.assert_allclose(off, (0.0, -0.5 * m.map_span), atol=1e-6)
