"""Matching network (paper's Table 1) and policy network: shapes, parameter count, split."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rdt_jax import policy
from rdt_jax.matchers import ycnn
from rdt_jax.matchers.ycnn import Branch, YCNNMatcher


def test_branch_layer_shapes():
    """Every layer's output shape for the 48 template and the 120 search input."""
    shapes = {}

    class Probe(Branch):
        pass

    for size, feat, skip in [(48, (2, 2, 64), (8, 8, 4)), (120, (5, 5, 64), (20, 20, 4))]:
        x = jnp.zeros((1, size, size, 3))
        b = Branch()
        p = b.init(jax.random.PRNGKey(0), x)
        _, inter = b.apply(p, x, capture_intermediates=True)
        got = {k: v["__call__"][0].shape for k, v in inter["intermediates"].items() if k != "__call__"}
        c1 = -(-size // 3)
        assert got["conv1"] == (1, c1, c1, 16)
        assert got["conv2"] == (1, c1 // 2, c1 // 2, 32)
        assert got["conv3"] == (1, c1 // 4, c1 // 4, 64)
        assert got["skip"] == (1,) + skip
        f, s = b.apply(p, x)
        assert f.shape == (1,) + feat and s.shape == (1,) + skip
        assert ycnn.branch_shapes(size) == (feat, skip)


def test_ycnn_parameter_count_and_fc_shapes():
    m = YCNNMatcher()
    p = m.init_params(jax.random.PRNGKey(0))
    n = sum(x.size for x in jax.tree_util.tree_leaves(p))
    # conv1 2368 + conv2 4640 + conv3 18496 + skip 68 + fc1 3712*2048+2048
    # + fc2 2048*2048+2048 + fc3 2048*961+961
    assert n == 13_795_237
    assert p["fc1_kernel"].shape == (3712, 2048)
    assert p["fc2"]["kernel"].shape == (2048, 2048)
    assert p["fc3"]["kernel"].shape == (2048, 961)


def test_ycnn_split_equals_unsplit():
    m = YCNNMatcher()
    p = m.init_params(jax.random.PRNGKey(1))
    k1, k2 = jax.random.split(jax.random.PRNGKey(2))
    t = jax.random.uniform(k1, (48, 48, 3)) * 255
    s = jax.random.uniform(k2, (120, 120, 3)) * 255
    split = m.head(p, m.embed_template(p, t), m.embed_search(p, s))
    ref = jax.nn.sigmoid(m.module.apply({"params": p}, t, s, method=ycnn.YCNN.unsplit))
    assert split.shape == (31, 31)
    np.testing.assert_allclose(np.asarray(split), np.asarray(ref), atol=1e-5)
    assert float(split.min()) >= 0 and float(split.max()) <= 1
    # the template embedding is what the first fc layer sees of the template: (2048,)
    assert m.embed_template(p, t).shape == (2048,)


def test_ycnn_dropout_only_in_training():
    m = YCNNMatcher()
    p = m.init_params(jax.random.PRNGKey(0))
    t, s = jnp.ones((48, 48, 3)) * 100, jnp.ones((120, 120, 3)) * 50
    te, se = m.embed_template(p, t), m.embed_search(p, s)
    a = m.logits(p, te, se)
    b = m.logits(p, te, se)
    np.testing.assert_array_equal(a, b)
    c = m.logits(p, te, se, train=True, rng=jax.random.PRNGKey(3))
    assert not np.allclose(a, c)


def test_policy_shapes_init_and_probabilities():
    p = policy.init_policy(jax.random.PRNGKey(0))
    assert p["Conv_0"]["kernel"].shape == (5, 5, 1, 4)
    assert p["Conv_1"]["kernel"].shape == (3, 3, 4, 8)
    assert p["Dense_0"]["kernel"].shape == (5 * 5 * 8, 128)
    assert p["Dense_1"]["kernel"].shape == (128, 1)
    # N(0, variance 0.1): std about 0.316 over the 25.6 k fc weights
    std = float(jnp.std(p["Dense_0"]["kernel"]))
    assert 0.30 < std < 0.33
    maps = jax.random.uniform(jax.random.PRNGKey(1), (4, 31, 31))
    sc = policy.scores(p, maps)
    assert sc.shape == (4,) and bool(jnp.all((sc > 0) & (sc < 1)))
    valid = jnp.array([True, True, True, False])
    pi = policy.probabilities(sc, valid)
    np.testing.assert_allclose(float(pi.sum()), 1.0, rtol=1e-6)
    assert float(pi[3]) == 0.0
    np.testing.assert_allclose(np.asarray(pi[:3]), np.asarray(sc[:3] / sc[:3].sum()), rtol=1e-6)


def test_policy_dropout_keep_07():
    net = policy.PolicyNet()
    assert net.keep_prob == 0.7
    p = policy.init_policy(jax.random.PRNGKey(0))
    maps = jnp.ones((1, 31, 31)) * 0.5
    a = policy.scores(p, maps)
    b = policy.scores(p, maps, train=True, rng=jax.random.PRNGKey(5))
    assert not np.allclose(a, b)


def _ncc_exact(g, tg, k=32):
    """float64 NCC of the zero-mean template ``tg`` over every k×k window of ``g``."""
    v = g.shape[0] - k + 1
    out = np.zeros((v, v))
    for i in range(v):
        for j in range(v):
            w = g[i:i + k, j:j + k] - g[i:i + k, j:j + k].mean()
            out[i, j] = (tg * w).sum() / (np.linalg.norm(tg) * np.linalg.norm(w))
    return out


def test_ncc_is_precise_in_bright_low_contrast_windows():
    from rdt_jax.matchers import ncc as nccmod
    m = nccmod.NCCMatcher()
    rs = np.random.RandomState(0)
    s = np.clip(245 + 1.2 * rs.randn(64, 64, 3), 0, 255).astype(np.float32)
    g = s.astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    tg = g[16:48, 16:48] - g[16:48, 16:48].mean()
    te, se = m.embed_template({}, jnp.asarray(s[16:48, 16:48])), m.embed_search({}, jnp.asarray(s))
    corr = jnp.fft.irfft2(se.spec * jnp.conj(te.spec), s=(64, 64))[:33, :33]
    got = np.asarray(corr / (te.norm * jnp.sqrt(se.local_ss)))
    np.testing.assert_allclose(got, _ncc_exact(g, tg), atol=1e-3)   # raw grey values: 0.045 off
    assert np.unravel_index(got.argmax(), got.shape) == (16, 16)


def test_ncc_flat_template_matches_nothing():
    """A uniform template (a saturated patch) gives the no-information map 0.5 everywhere,
    whichever way its mean rounds, so highest-peak selection never prefers it."""
    from rdt_jax.matchers import ncc as nccmod
    m = nccmod.NCCMatcher()
    rs = np.random.RandomState(1)
    search = jnp.asarray(rs.uniform(0, 255, (64, 64, 3)).astype(np.float32))
    se = m.embed_search({}, search)
    for level in (128.3, 200.1, 77.7, 13.37):
        te = m.embed_template({}, jnp.full((32, 32, 3), level, jnp.float32))
        np.testing.assert_allclose(np.asarray(m.head({}, te, se)), 0.5, atol=1e-6)
    te = m.embed_template({}, search[16:48, 16:48])                   # a textured one still peaks
    conf = np.asarray(m.head({}, te, se))
    assert conf.max() > 0.85 and np.unravel_index(conf.argmax(), conf.shape) == (15, 15)


def test_ycnn_pool_of_one_is_evaluated_as_two_copies(monkeypatch):
    """``YCNNMatcher.evaluate_pool`` runs the base method on two copies of a one-template
    pool (a compiler workaround on a CPU) and returns the first copy's outputs with N = 1;
    larger pools go through unchanged."""
    from rdt_jax.matchers.base import Matcher, PoolOut
    seen = []

    def fake(self, params, frame, box, pool, fill, cfg):
        seen.append(pool.shape)
        n = pool.shape[0]
        row = pool[:, :1] + jnp.arange(n, dtype=pool.dtype)[:, None]     # the copy differs
        return PoolOut(jnp.broadcast_to(row[:, :, None], (n, 31, 31)),
                       jnp.concatenate([row] * 4, 1), row[:, 0])

    monkeypatch.setattr(Matcher, "evaluate_pool", fake)
    m = YCNNMatcher()
    one = jnp.full((1, 2048), 3.0)
    out = m.evaluate_pool(None, None, None, one, None, None)
    assert seen == [(2, 2048)]
    assert out.maps.shape == (1, 31, 31) and out.boxes.shape == (1, 4) and out.peaks.shape == (1,)
    np.testing.assert_array_equal(np.asarray(out.peaks), [3.0])      # the first copy, not the second
    four = jnp.zeros((4, 2048))
    assert m.evaluate_pool(None, None, None, four, None, None).maps.shape == (4, 31, 31)
    assert seen[-1] == (4, 2048)
