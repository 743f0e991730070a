"""NanoTrack v2 port: parity with onnxruntime, the embed/head split, shapes, localisation."""
from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rdt_jax.config import TrackerConfig
from rdt_jax.matchers import nanotrack as nt

ROOT = Path(__file__).resolve().parents[1]
PEERS = [ROOT / ".." / "shared" / "peers" / "nanotrackv2", Path("/work/shared/peers/nanotrackv2")]
TOL = 1e-4


@pytest.fixture(scope="module")
def matcher():
    # the exact port; the default computes the towers' 1×1 convs in bfloat16
    return nt.NanoTrackMatcher(head_dtype="float32")


@pytest.fixture(scope="module")
def params(matcher):
    return matcher.pretrained_params()


@pytest.fixture(scope="module")
def fns(matcher):
    """Jitted pieces, compiled once for the module."""
    return {
        "backbone": jax.jit(matcher.backbone),
        "template": jax.jit(matcher.embed_template),
        "search": jax.jit(matcher.embed_search),
        "head_outputs": jax.jit(matcher.head_outputs),
        "head": jax.jit(matcher.head),
        "localise": jax.jit(matcher.localise),
    }


@pytest.fixture(scope="module")
def ort_sessions():
    ort = pytest.importorskip("onnxruntime", reason="onnxruntime is not installed")
    onnx = pytest.importorskip("onnx", reason="onnx is not installed")
    d = next((p for p in PEERS if (p / "backbone.onnx").exists() and (p / "head.onnx").exists()),
             None)
    if d is None:
        pytest.skip("NanoTrack ONNX files absent (../shared/peers/nanotrackv2)")
    bb = onnx.load(str(d / "backbone.onnx"))
    # the export fixes the input at 255×255; free H, W so the 127 template runs too
    dims = bb.graph.input[0].type.tensor_type.shape.dim
    dims[2].dim_param, dims[3].dim_param = "h", "w"
    for o in bb.graph.output:
        for dim in o.type.tensor_type.shape.dim[2:]:
            dim.dim_param = "s"
    del bb.graph.value_info[:]
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    prov = ["CPUExecutionProvider"]
    return (ort.InferenceSession(bb.SerializeToString(), so, providers=prov),
            ort.InferenceSession(str(d / "head.onnx"), so, providers=prov))


def _ort_backbone(sess, img_net_order):
    """``(S, S, 3)`` in the network's channel order -> ``(s, s, 48)``."""
    x = np.ascontiguousarray(img_net_order.transpose(2, 0, 1)[None], np.float32)
    return sess.run(None, {"input": x})[0][0].transpose(1, 2, 0)


def _ort_head(sess, zf, xf):
    c, r = sess.run(None, {"input1": zf.transpose(2, 0, 1)[None],
                           "input2": xf.transpose(2, 0, 1)[None]})
    return c[0].transpose(1, 2, 0), r[0].transpose(1, 2, 0)


def _images(seed=0):
    rng = np.random.default_rng(seed)
    z = rng.uniform(0, 255, (127, 127, 3)).astype(np.float32)
    x = rng.uniform(0, 255, (255, 255, 3)).astype(np.float32)
    return z, x


def _maxerr(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))))


# --------------------------------------------------------------------------------
# parity with onnxruntime
# --------------------------------------------------------------------------------
def test_backbone_parity(ort_sessions, params, fns):
    bb, _ = ort_sessions
    _, x = _images(1)
    # network_bgr flips RGB -> BGR before the network: feed onnx the flipped image
    # (the 127 px template side is covered end to end below)
    ref = _ort_backbone(bb, x[..., ::-1])
    got = np.asarray(fns["backbone"](params, jnp.asarray(x)))
    assert got.shape == ref.shape == (16, 16, 48)
    assert _maxerr(got, ref) < TOL, _maxerr(got, ref)


def test_head_parity(ort_sessions, params):
    bb, hd = ort_sessions
    z, x = _images(2)
    zf, xf = _ort_backbone(bb, z), _ort_backbone(bb, x)
    c_ref, r_ref = _ort_head(hd, zf, xf)
    c, r = jax.jit(nt.HEAD_NET.apply)({"params": params["head"]}, jnp.asarray(zf),
                                       jnp.asarray(xf))
    assert c.shape == (16, 16, 2) and r.shape == (16, 16, 4)
    assert _maxerr(c, c_ref) < TOL, _maxerr(c, c_ref)
    # ltrb are exp() outputs in crop pixels (up to ~100): compare relative to their size
    rel = np.max(np.abs(np.asarray(r) - r_ref) / np.maximum(1.0, np.abs(r_ref)))
    assert rel < TOL, rel


def test_split_equals_onnx_end_to_end(ort_sessions, matcher, params, fns):
    """embed_template / embed_search / head == backbone.onnx twice, then head.onnx."""
    bb, hd = ort_sessions
    z, x = _images(3)
    c_ref, r_ref = _ort_head(hd, _ort_backbone(bb, z[..., ::-1]), _ort_backbone(bb, x[..., ::-1]))
    t = fns["template"](params, jnp.asarray(z))
    s = fns["search"](params, jnp.asarray(x))
    c, r = fns["head_outputs"](params, t, s)
    assert _maxerr(c, c_ref) < TOL
    assert np.max(np.abs(np.asarray(r) - r_ref) / np.maximum(1.0, np.abs(r_ref))) < TOL
    # head() is the softmax foreground probability
    e = np.exp(c_ref - c_ref.max(-1, keepdims=True))
    fg = e[..., 1] / e.sum(-1)
    assert _maxerr(fns["head"](params, t, s), fg) < TOL


def test_bfloat16_head_close_to_float32(params, fns):
    """The default (bfloat16 tower matmuls) stays close to the exact float32 head."""
    fast = nt.NanoTrackMatcher()
    assert fast.head_dtype == "bfloat16"
    z, x = _images(4)
    t = fns["template"](params, jnp.asarray(z))
    s = fns["search"](params, jnp.asarray(x))
    c32, r32 = fns["head_outputs"](params, t, s)
    c16, r16 = jax.jit(fast.head_outputs)(params, t, s)
    p32, p16 = jax.nn.sigmoid(c32[..., 1] - c32[..., 0]), jax.nn.sigmoid(c16[..., 1] - c16[..., 0])
    assert _maxerr(p32, p16) < 2e-2
    assert float(jnp.max(jnp.abs(r16 - r32) / jnp.maximum(1.0, r32))) < 2e-2


# --------------------------------------------------------------------------------
# shapes, geometry, localisation (no onnx needed)
# --------------------------------------------------------------------------------
def test_shapes(matcher, params, fns):
    t = fns["template"](params, jnp.zeros((127, 127, 3)))
    s = fns["search"](params, jnp.zeros((255, 255, 3)))
    assert t.kernels.shape == (2, 64, 48)
    assert s.features.shape == (2, 16, 16, 48)
    m = fns["head"](params, t, s)
    assert m.shape == (16, 16) and matcher.map_size == 16
    assert bool(jnp.all((m >= 0) & (m <= 1)))
    assert matcher.policy_map(m).shape == (31, 31)
    lg = jax.eval_shape(matcher.logits, params, t, s)
    assert lg.shape == (16, 16)


def test_random_init_matches_file_tree(matcher, params):
    rnd = jax.eval_shape(matcher.init_params, jax.random.PRNGKey(0))
    a = jax.tree_util.tree_map(lambda v: v.shape, rnd)
    b = jax.tree_util.tree_map(lambda v: v.shape, params)
    assert a == b
    n = sum(v.size for v in jax.tree_util.tree_leaves(params))
    assert n == 330230


def test_geometry(matcher):
    box = jnp.array([100.0, 80.0, 40.0, 20.0])
    # s_z = sqrt((w + (w+h)/2) (h + (w+h)/2)) = sqrt(70 * 50)
    sz = np.sqrt(70.0 * 50.0)
    np.testing.assert_allclose(matcher.template_window(box), [100, 80, sz, sz], rtol=1e-6)
    sx = sz * 255 / 127
    np.testing.assert_allclose(matcher.search_window(box), [100, 80, sx, sx], rtol=1e-6)
    # OpenCV 4.x's integer 255 / 127
    np.testing.assert_allclose(nt.NanoTrackMatcher.opencv(legacy_4x=True).search_window(box)[2],
                               2 * sz, rtol=1e-6)


def test_localise_hand_computed(fns):
    """Peak two cells right of centre, predicted size == target size (no penalty)."""
    box = jnp.array([100.0, 100.0, 40.0, 40.0])
    scale = 127.0 / 80.0                                # s_z = 80
    score = jnp.zeros((16, 16)).at[8, 10].set(1.0)
    ltrb = jnp.full((16, 16, 4), 0.5 * 40.0 * scale)    # 63.5 crop px box everywhere
    out, pk = fns["localise"](score, ltrb, box)
    h = np.hanning(16)
    # cell 10 is (10 - 8) * 16 = 32 crop px right of the centre
    np.testing.assert_allclose(out, [100 + 32 / scale, 100, 40, 40], rtol=1e-5)
    np.testing.assert_allclose(pk, (1 - 0.455) + 0.455 * h[8] * h[10], rtol=1e-5)


def test_localise_size_update(fns):
    """Size moves by lr = penalty * score * 0.37 towards the prediction."""
    box = jnp.array([50.0, 60.0, 30.0, 30.0])
    scale = 127.0 / 60.0
    score = jnp.zeros((16, 16)).at[8, 8].set(0.8)
    ltrb = jnp.full((16, 16, 4), 0.5 * 36.0 * scale)    # predicts 36×36 px
    out, _ = fns["localise"](score, ltrb, box)
    sz = lambda w, h: np.sqrt((w + (w + h) / 2) * (h + (w + h) / 2))
    s_c = max(sz(36, 36) / sz(30, 30), sz(30, 30) / sz(36, 36))
    lr = np.exp(-(s_c - 1) * 0.055) * 0.8 * 0.37
    np.testing.assert_allclose(out, [50, 60, 30 * (1 - lr) + 36 * lr, 30 * (1 - lr) + 36 * lr],
                               rtol=1e-5)


def test_evaluate_pool_jit(matcher, params, fns):
    rng = np.random.default_rng(0)
    frame = jnp.asarray(rng.uniform(0, 255, (120, 160, 3)).astype(np.float32))
    box = jnp.array([80.0, 60.0, 24.0, 30.0])
    fill = frame.reshape(-1, 3).mean(0)
    ts = [fns["template"](params, jnp.asarray(rng.uniform(0, 255, (127, 127, 3)), jnp.float32))
          for _ in range(3)]
    pool = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *ts)
    cfg = TrackerConfig()
    run = jax.jit(lambda p, f, b, pl, fi: matcher.evaluate_pool(p, f, b, pl, fi, cfg))
    out = run(params, frame, box, pool, fill)
    assert out.maps.shape == (3, 31, 31)
    assert out.boxes.shape == (3, 4)
    assert out.peaks.shape == (3,)
    assert bool(jnp.all(jnp.isfinite(out.boxes))) and bool(jnp.all(out.boxes[:, 2:] > 0))
    # each template's row equals the single-template computation
    crop = jax.jit(lambda f, b, fi: matcher.crop_search(f, matcher.search_window(b), fi))
    s = fns["search"](params, crop(frame, box, fill))
    m1 = fns["head"](params, ts[1], s)
    np.testing.assert_allclose(out.maps[1], jax.jit(matcher.policy_map)(m1), atol=1e-5)
    c, r = fns["head_outputs"](params, ts[1], s)
    b1, p1 = fns["localise"](m1, r, box)
    np.testing.assert_allclose(out.boxes[1], b1, rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(out.peaks[1], p1, rtol=1e-5)


# --------------------------------------------------------------------------------
# weights file
# --------------------------------------------------------------------------------
def test_corrupt_file_names_it(tmp_path):
    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(nt.WeightsFileError, match="broken.npz"):
        nt.load_nanotrack_params(bad)
    with pytest.raises(nt.WeightsFileError, match="missing.npz"):
        nt.load_nanotrack_params(tmp_path / "missing.npz")


def test_mismatched_file_names_it(tmp_path):
    with np.load(nt.default_weights_path()) as z:
        arrays = {k: z[k] for k in z.files}
    cfg = json.loads(str(arrays["__config__"]))
    cfg["head"] = [48, 8, 128, 6]
    other = tmp_path / "other_arch.npz"
    np.savez(other, **{**arrays, "__config__": np.array(json.dumps(cfg))})
    with pytest.raises(nt.WeightsFileError, match="other_arch.npz"):
        nt.load_nanotrack_params(other)
    short = tmp_path / "short.npz"
    arrays.pop("head/cls_pred/bias")
    np.savez(short, **arrays)
    with pytest.raises(nt.WeightsFileError, match="short.npz"):
        nt.load_nanotrack_params(short)


def test_convert_script_names_missing_onnx_files(tmp_path, capsys):
    from conftest import load_module
    conv = load_module(Path(__file__).resolve().parents[1] / "experiments" / "convert_nanotrack.py")
    (tmp_path / "head.onnx").write_bytes(b"")
    assert conv.main([str(tmp_path), "--out", str(tmp_path / "w.npz")]) == 2
    assert capsys.readouterr().err == f"error: {tmp_path} lacks backbone.onnx (NanoTrack v2's ONNX files)\n"
    assert not (tmp_path / "w.npz").exists()
