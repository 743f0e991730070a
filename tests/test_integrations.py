"""Other people's interfaces: OpenCV-style ``TrackerRDT``, got10k's ``ExperimentOTB``, VOT/TraX."""
import importlib
import importlib.util
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import rdt_jax
from rdt_jax import InputError, metrics, synthetic
from rdt_jax.opencv import TrackerRDT

REPO = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- OpenCV style

@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """A small synthetic clip written as an MJPG .avi, and its sequence (ground truth)."""
    seq = synthetic.make_sequence(11, n_frames=40, size=(160, 120), target_size=(30, 30),
                                  speed=2.0)
    path = tmp_path_factory.mktemp("video") / "clip.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15, seq.size)
    for i in range(len(seq)):
        vw.write(seq.frame(i)[:, :, ::-1])  # RGB -> BGR, as OpenCV stores it
    vw.release()
    return path, seq


def read_all(path):
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    cap.release()
    return frames


def test_lazy_export():
    assert rdt_jax.TrackerRDT is TrackerRDT


def test_opencv_style_on_video_capture(video):
    path, seq = video
    frames = read_all(path)
    assert len(frames) == len(seq) and frames[0].dtype == np.uint8 and frames[0].shape == (120, 160, 3)
    trk = TrackerRDT.create(matcher="ncc", variant="ml")
    assert trk.peak_threshold == 0.75
    assert trk.init(frames[0], tuple(int(round(v)) for v in seq.gt[0])) is None
    boxes, oks = [seq.gt[0]], []
    for f in frames[1:]:
        ok, box = trk.update(f)
        assert isinstance(ok, bool) and len(box) == 4
        assert all(isinstance(v, int) for v in box) and box[2] >= 1 and box[3] >= 1
        oks.append(ok)
        boxes.append(box)
        assert np.isfinite(trk.last_peak)
    auc = metrics.evaluate_sequence(np.asarray(boxes, float), seq.gt, seq.valid).auc
    assert auc > 0.5, auc
    assert np.mean(oks) > 0.9, oks  # a visible target is reported found


def test_bgr_channel_order_is_the_default(video):
    path, seq = video
    frames = read_all(path)[:6]
    a = TrackerRDT.create(matcher="ncc", variant="ml")
    b = TrackerRDT.create(matcher="ncc", variant="ml", color="rgb")
    a.init(frames[0], seq.gt[0])
    b.init(frames[0][:, :, ::-1].copy(), seq.gt[0])
    for f in frames[1:]:
        assert a.update(f) == b.update(f[:, :, ::-1].copy())


def test_lost_target_gives_not_ok(video):
    path, seq = video
    frames = read_all(path)
    trk = TrackerRDT.create(matcher="ncc", variant="single")
    trk.init(frames[0], seq.gt[0])
    ok, _ = trk.update(frames[1])
    assert ok
    noise = np.random.RandomState(0).randint(0, 256, frames[0].shape).astype(np.uint8)
    ok, box = trk.update(noise)  # the target is gone: nothing matches
    assert not ok and trk.last_peak < trk.peak_threshold
    assert box[2] >= 1 and box[3] >= 1
    # thresholds are constructor arguments
    never_lost = TrackerRDT.create(matcher="ncc", variant="single", peak_threshold=0.0)
    never_lost.init(frames[0], seq.gt[0])
    assert never_lost.update(noise)[0]


def test_constant_colour_frame_is_lost():
    from rdt_jax import datasets
    from rdt_jax.cli import DEMO_CLIP
    seq = datasets.load_sequence(DEMO_CLIP)  # shipped clip: the round-off shows here
    first = seq.frame(0)[:, :, ::-1].copy()
    trk = TrackerRDT.create(matcher="ncc", variant="single")
    peaks = []
    for v in (0, 64, 128, 192, 255):
        trk.init(first, seq.gt[0])
        ok, _ = trk.update(np.full_like(first, v))
        peaks.append(trk.last_peak)
        assert not ok, (v, peaks)


def test_opencv_style_bad_input_is_input_error(video):
    path, seq = video
    trk = TrackerRDT.create(matcher="ncc", variant="ml")
    with pytest.raises(InputError, match="outside"):
        trk.init(read_all(path)[0], (500, 500, 10, 10))
    with pytest.raises(InputError):
        TrackerRDT.create(matcher="ncc", variant="oracle")
    with pytest.raises(RuntimeError, match="init"):
        trk.update(np.zeros((120, 160, 3), np.uint8))


WEIGHTS = REPO / "rdt_jax" / "weights"


def test_every_interface_reads_the_matcher_and_variant_from_a_weights_file(monkeypatch):
    """As ``rdt --weights``: the file's matcher, and ``rdt`` for a file holding a policy."""
    from rdt_jax.integrations import vot
    t = TrackerRDT.create(weights=str(WEIGHTS / "policy_ncc.npz")).tracker
    assert (t.matcher.name, t.config.variant, t.color) == ("ncc", "rdt", "bgr")
    t = TrackerRDT.create(weights=str(WEIGHTS / "xcorr.npz")).tracker
    assert (t.matcher.name, t.config.variant) == ("xcorr", "ml")
    monkeypatch.setenv("RDT_WEIGHTS", str(WEIGHTS / "xcorr.npz"))
    monkeypatch.delenv("RDT_MATCHER", raising=False)
    monkeypatch.delenv("RDT_VARIANT", raising=False)
    t = vot._make_tracker()
    assert (t.matcher.name, t.config.variant) == ("xcorr", "ml")
    monkeypatch.setenv("RDT_WEIGHTS", str(WEIGHTS / "policy_ncc.npz"))
    assert vot._make_tracker().config.variant == "rdt"
    if importlib.util.find_spec("got10k") is not None:
        from rdt_jax.integrations.got10k import RDTTracker
        t = RDTTracker(weights=str(WEIGHTS / "xcorr.npz")).tracker
        assert (t.matcher.name, t.config.variant) == ("xcorr", "ml")


def test_vot_server_bad_settings_are_a_one_line_error(monkeypatch, capsys):
    """A bad RDT_WEIGHTS surfaces when the first object is initialised, inside the TraX
    loop: main reports it on one line and exits 2 (serve stubbed: no trax needed)."""
    from rdt_jax.integrations import vot
    monkeypatch.setenv("RDT_WEIGHTS", "/nonexistent/w.npz")
    monkeypatch.setattr(vot, "serve", lambda log=False: vot._make_tracker() and 0)
    assert vot.main() == 2
    err = capsys.readouterr().err
    assert err.startswith("rdt: error: weights file not found") and err.count("\n") == 1


def test_int_box_rounding():
    assert TrackerRDT.int_box((10.4, 20.6, 30.2, 0.1)) == (10, 21, 31, 1)
    assert TrackerRDT.int_box((-3.5, 0.0, 2.0, 2.0)) == (-4, 0, 2, 2)


# --------------------------------------------------------------------------- got10k

OTB_NAMES = ("Crossing", "Boy")  # real OTB-2015 names, so got10k's OTB class lists them


@pytest.fixture(scope="module")
def otb_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("otb")
    for k, name in enumerate(OTB_NAMES):
        s = synthetic.make_sequence(20 + k, n_frames=15, size=(128, 96), target_size=(26, 26),
                                    name=name)
        synthetic.write_sequence(s, root / name)
    return root


def test_got10k_missing_gives_clear_import_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "got10k", None)
    monkeypatch.setitem(sys.modules, "got10k.trackers", None)
    monkeypatch.delitem(sys.modules, "rdt_jax.integrations.got10k", raising=False)
    with pytest.raises(ImportError, match="pip install got10k"):
        importlib.import_module("rdt_jax.integrations.got10k")
    monkeypatch.delitem(sys.modules, "rdt_jax.integrations.got10k", raising=False)


def test_got10k_experiment_otb(otb_root, tmp_path, monkeypatch):
    pytest.importorskip("got10k.experiments", reason="got10k not installed: pip install got10k six "
                        "(got10k needs six but does not declare it)")
    import matplotlib
    matplotlib.use("Agg")
    import got10k.experiments.otb as otb_mod
    from got10k.datasets import OTB
    from got10k.trackers import Tracker as G10Tracker
    from rdt_jax.integrations.got10k import RDTTracker

    # ExperimentOTB always asks OTB to download the sequences it lacks; there is no
    # network here and the folder holds only two of them, so load it without downloading.
    monkeypatch.setattr(otb_mod, "OTB", lambda root, version, download=True:
                        OTB(root, version, download=False))
    exp = otb_mod.ExperimentOTB(str(otb_root), version=2015, result_dir=str(tmp_path / "results"),
                                report_dir=str(tmp_path / "reports"))
    assert sorted(exp.dataset.seq_names) == sorted(OTB_NAMES)
    trk = RDTTracker(name="RDT_ncc", matcher="ncc", variant="ml")
    assert isinstance(trk, G10Tracker) and trk.is_deterministic
    exp.run(trk)
    for name in OTB_NAMES:
        boxes = np.loadtxt(tmp_path / "results" / "OTB2015" / "RDT_ncc" / f"{name}.txt", delimiter=",")
        assert boxes.shape == (15, 4) and np.all(np.isfinite(boxes)) and np.all(boxes[:, 2:] > 0)
    perf = exp.report(["RDT_ncc"])["RDT_ncc"]["overall"]
    assert perf["success_score"] > 0.5, perf


# --------------------------------------------------------------------------- VOT / TraX

def test_vot_server_without_trax_is_a_one_line_error():
    if importlib.util.find_spec("trax") is not None:
        pytest.skip("vot-trax is installed here; the missing-package path is not reachable")
    r = subprocess.run([sys.executable, "-m", "rdt_jax.integrations.vot"], capture_output=True,
                       text=True, timeout=120, cwd=REPO)
    assert r.returncode == 2 and "pip install vot-trax" in r.stderr and "Traceback" not in r.stderr


def test_vot_registry_lists_rdt():
    import configparser
    cfg = configparser.ConfigParser()
    cfg.read(REPO / "integrations" / "vot" / "trackers.ini")
    assert cfg["rdt"]["protocol"] == "traxpython"
    assert cfg["rdt"]["command"] == "rdt_jax.integrations.vot"
    assert (REPO / "integrations" / "vot" / cfg["rdt"]["paths"] / "rdt_jax").is_dir()


VOT = REPO / ".venv-vot" / "bin" / "vot"


@pytest.mark.skipif(not VOT.exists(), reason="vot toolkit env missing: `make vot-test` builds .venv-vot")
def test_vot_toolkit_test_passes():
    """``vot test`` on the toolkit's dummy sequence (3 objects), NCC matcher for speed.
    ``vot test`` exits 0 even when the tracker fails, so the log is what is checked."""
    r = subprocess.run([str(VOT), "--registry", "integrations/vot/trackers.ini", "test", "rdt_ncc"],
                       capture_output=True, text=True, timeout=600, cwd=REPO)
    log = r.stdout + r.stderr
    assert r.returncode == 0 and "Test concluded successfuly" in log, log[-3000:]
    assert "@@TRAX:state" in log
