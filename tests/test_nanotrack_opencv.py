"""The JAX NanoTrack against ``cv2.TrackerNano`` on 30 frames of OTB Crossing.

Two checks, one template (the first frame's), no pool:
1. ``NanoTrackMatcher.opencv().localise`` fed OpenCV's own integer crops (replicated
   with cv2 below) reproduces OpenCV's integer boxes: this pins the network and the
   localisation rule. (It also shows that the OpenCV 5.1 build here scales the size
   penalty by the target's size, like NanoTrack's Python, and uses a 255/127 search
   ratio, unlike the OpenCV 4.x source.)
2. The package's own path (``evaluate_pool`` with the bilinear crops of
   ``rdt_jax.crops``) stays close to OpenCV. Not identical: OpenCV crops from
   ``int(cx) - (sz + 1) / 2``, so its crop centre sits 0.5-1.5 px up-left of the target
   centre and its boxes come out that much down-right; the continuous crop has no
   such offset.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2", reason="opencv is not installed")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from rdt_jax import crops  # noqa: E402
from rdt_jax.matchers import nanotrack as nt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED = [ROOT / ".." / "shared", Path("/work/shared")]
N_FRAMES = 30


def _find(rel):
    return next((s / rel for s in SHARED if (s / rel).exists()), None)


@pytest.fixture(scope="module")
def sequence():
    seq = _find("data/sequences/Crossing")
    onnx_dir = _find("peers/nanotrackv2")
    if seq is None or onnx_dir is None:
        pytest.skip("Crossing sequence or NanoTrack ONNX files absent (../shared)")
    if not hasattr(cv2, "TrackerNano_create"):
        pytest.skip("this OpenCV build has no TrackerNano")
    files = sorted((seq / "img").glob("*.jpg"))[: N_FRAMES + 1]
    ims = [cv2.imread(str(f)) for f in files]
    first = open(seq / "groundtruth_rect.txt").readline().replace(",", "\t").split()
    init = tuple(int(float(v)) for v in first[:4])
    p = cv2.TrackerNano_Params()
    p.backbone = str(onnx_dir / "backbone.onnx")
    p.neckhead = str(onnx_dir / "head.onnx")
    tracker = cv2.TrackerNano_create(p)
    tracker.init(ims[0], init)
    boxes = [tuple(tracker.update(im)[1]) for im in ims[1:]]
    return ims, init, np.asarray(boxes, np.float64)


def _cv_subwindow(img, pos, size, out):
    """tracker_nano.cpp getSubwindow: integer window, mean-colour border, cv2.resize."""
    c = (size + 1) // 2
    x0, y0 = int(pos[0]) - c, int(pos[1]) - c
    x1, y1 = x0 + size - 1, y0 + size - 1
    h, w = img.shape[:2]
    pads = (max(0, -y0), max(0, y1 - h + 1), max(0, -x0), max(0, x1 - w + 1))
    mean = cv2.mean(img)
    padded = cv2.copyMakeBorder(img, *pads, cv2.BORDER_CONSTANT, value=mean)
    crop = padded[y0 + pads[0]: y1 + pads[0] + 1, x0 + pads[2]: x1 + pads[2] + 1]
    crop = cv2.resize(crop, (out, out))
    return jnp.asarray(crop[..., ::-1].astype(np.float32))      # RGB, as the package


def _clip(b, w, h):
    """tracker_nano.cpp's final clip (the package's tracker does its own)."""
    return np.array([np.clip(b[0], 0, w), np.clip(b[1], 0, h),
                     np.clip(b[2], 10, w), np.clip(b[3], 10, h)])


def _rect(b):
    return np.array([b[0] - b[2] / 2, b[1] - b[3] / 2, b[2], b[3]])


def _iou(a, b):
    iw = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    return iw * ih / (a[2] * a[3] + b[2] * b[3] - iw * ih)


@pytest.fixture(scope="module")
def jax_nano():
    """The OpenCV-equivalent matcher, its weights and its jitted pieces (compiled once)."""
    m = nt.NanoTrackMatcher.opencv()
    fns = {"template": jax.jit(m.embed_template), "search": jax.jit(m.embed_search),
           "heads": jax.jit(m.head_outputs), "localise": jax.jit(m.localise),
           "crop_z": jax.jit(lambda f, b, fi: m.crop_template(f, b, fi)),
           "crop_x": jax.jit(lambda f, b, fi: m.crop_search(f, m.search_window(b), fi))}
    return m, m.pretrained_params(), fns


def _locate(fns, params, t, x_crop, box):
    cls, ltrb = fns["heads"](params, t, fns["search"](params, x_crop))
    score = jax.nn.sigmoid(cls[..., 1] - cls[..., 0])
    return np.asarray(fns["localise"](score, ltrb, jnp.asarray(box, jnp.float32))[0])


def test_localise_matches_opencv_on_its_crops(sequence, jax_nano):
    ims, init, cv_boxes = sequence
    _, params, fns = jax_nano
    h, w = ims[0].shape[:2]
    box = np.array([init[0] + init[2] / 2, init[1] + init[3] / 2, init[2], init[3]])
    s = init[2] + init[3]
    sz = int(np.sqrt((init[2] + 0.5 * s) * (init[3] + 0.5 * s)))
    t = fns["template"](params, _cv_subwindow(ims[0], box, sz, 127))
    diffs = []
    for im, ref in zip(ims[1:], cv_boxes):
        s = box[2] + box[3]
        sz = np.sqrt((box[2] + 0.5 * s) * (box[3] + 0.5 * s))
        x_crop = _cv_subwindow(im, box, int(sz * 255 / 127), 255)
        box = _clip(_locate(fns, params, t, x_crop, box), w, h)
        # OpenCV returns int(x0), int(y0), int(w), int(h) of its float state
        ours = np.trunc(_rect(box))
        diffs.append(np.max(np.abs(ours - ref)))
    # float noise (onnx in OpenCV vs XLA) may flip one integer rounding now and then
    assert max(diffs) <= 1.0 and np.mean(np.asarray(diffs) == 0) >= 0.8, diffs


def test_package_path_close_to_opencv(sequence, jax_nano):
    """The package's crops + the matcher's localisation (what ``evaluate_pool`` does for
    each template; their equality is tested in test_nanotrack.py)."""
    ims, init, cv_boxes = sequence
    _, params, fns = jax_nano
    h, w = ims[0].shape[:2]
    frames = [jnp.asarray(im[..., ::-1].astype(np.float32)) for im in ims]
    box = np.array([init[0] + init[2] / 2, init[1] + init[3] / 2, init[2], init[3]])
    t = fns["template"](params, fns["crop_z"](frames[0], jnp.asarray(box, jnp.float32),
                                              crops.mean_colour(frames[0])))
    ious, errs = [], []
    for f, ref in zip(frames[1:], cv_boxes):
        # OpenCV pads with the mean colour of each frame
        x_crop = fns["crop_x"](f, jnp.asarray(box, jnp.float32), crops.mean_colour(f))
        box = _clip(_locate(fns, params, t, x_crop, box), w, h)
        r = _rect(box)
        ious.append(_iou(r, ref))
        errs.append(np.hypot(*(r[:2] + r[2:] / 2 - ref[:2] - ref[2:] / 2)))
    # the target is ~20×45 px: 1 px of OpenCV's integer rounding costs ~0.05 IoU
    assert np.mean(ious) > 0.85 and np.min(ious) > 0.7, ious
    assert np.mean(errs) < 2.0 and np.max(errs) < 4.0, errs
