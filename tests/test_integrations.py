"""Other people's interfaces: OpenCV-style ``TrackerRDT``, got10k's ``ExperimentOTB``, VOT/TraX."""
import contextlib
import importlib
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import rdt_jax
from rdt_jax import InputError, datasets, metrics, synthetic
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
    assert trk.peak_threshold == 0.72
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


@pytest.mark.exact          # the thresholds were measured on the optimised build users run
@pytest.mark.parametrize("matcher", ["nanotrack", "ncc", "xcorr", "xcorr_nano"])
def test_ok_reads_true_on_the_target_and_false_on_noise_for_every_shipped_matcher(matcher):
    """The calibrated thresholds (experiments/ok_threshold.py): on 20 frames of the demo
    clip, where every shipped matcher stays on the target, ``ok`` holds on most of them;
    on noise frames it does not. With the earlier fixed 0.5, xcorr read not ok throughout."""
    from rdt_jax import datasets
    from rdt_jax.cli import DEMO_CLIP
    from rdt_jax.opencv import DEFAULT_PEAK_THRESHOLDS
    assert matcher in DEFAULT_PEAK_THRESHOLDS
    seq = datasets.load_sequence(DEMO_CLIP)
    frames = [seq.frame(i)[:, :, ::-1].copy() for i in range(21)]
    trk = TrackerRDT.create(matcher=matcher)
    assert trk.peak_threshold == DEFAULT_PEAK_THRESHOLDS[matcher] and trk.uses_policy is False
    trk.init(frames[0], seq.gt[0])
    oks, ious = [], []
    for i, f in enumerate(frames[1:], 1):
        ok, box = trk.update(f)
        oks.append(ok)
        ious.append(metrics.iou(np.array([box], float), seq.gt[i:i + 1])[0])
    assert min(ious) > 0.3 and np.mean(oks) >= 0.8, (oks, ious)
    noise = np.random.RandomState(0).randint(0, 256, frames[0].shape).astype(np.uint8)
    assert not any(trk.update(noise)[0] for _ in range(2)), trk.last_peak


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
    with pytest.raises(InputError, match="init"):            # (a RuntimeError too)
        trk.update(np.zeros((120, 160, 3), np.uint8))
    trk.init(read_all(path)[0], tuple(seq.gt[0]))
    trk.update(read_all(path)[1])
    with pytest.raises(InputError, match="outside"):
        trk.init(read_all(path)[0], (500, 500, 10, 10))
    assert trk.box is None and np.isnan(trk.last_peak)     # the failed init left no target
    with pytest.raises(InputError, match="init"):
        trk.update(read_all(path)[1])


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
    """A bad RDT_WEIGHTS: main reports it on one line and exits 2 (serve stubbed: no trax
    needed; the real serve reads the settings before the handshake, tested below)."""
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
    hide = "import sys; sys.modules['trax'] = None; from rdt_jax.integrations import vot; sys.exit(vot.main())"
    r = subprocess.run([sys.executable, "-c", hide], capture_output=True,
                       text=True, timeout=120, cwd=REPO)
    assert r.returncode == 2 and "pip install vot-trax" in r.stderr and "Traceback" not in r.stderr


DEMO = REPO / "rdt_jax" / "assets" / "demo" / "Crossing"


def test_vot_server_started_by_hand_or_misconfigured_is_one_line():
    """No client on stdin (started by hand): one line, exit 2, no traceback. A bad setting
    is refused before the handshake: one line on stderr, and no session starts."""
    pytest.importorskip("trax", reason="vot-trax not installed (a test dependency: pip install vot-trax)")
    import os
    cmd = [sys.executable, "-m", "rdt_jax.integrations.vot"]
    env = dict(os.environ, RDT_MATCHER="ncc", RDT_VARIANT="ml")
    r = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=120,
                       cwd=REPO, env=env)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and "no TraX client" in r.stderr
    r = subprocess.run(cmd, input="", capture_output=True, text=True, timeout=120,
                       cwd=REPO, env=dict(env, RDT_MATCHER="foo"))
    assert r.returncode == 2 and r.stderr.startswith("rdt: error: unknown matcher 'foo'"), r.stderr
    assert "@@TRAX:hello" not in r.stdout and "Traceback" not in r.stderr


@contextlib.contextmanager
def _trax_session(tmp_path, **env_extra):
    """The VOT server in a process of its own, driven over pipes as the toolkit does:
    ``s.p`` the process, ``s.c`` the client. The client is freed before the pipes close:
    libtrax's cleanup writes to the client's file descriptors, and once closed they may
    belong to something else (pytest-xdist's channel)."""
    import gc
    import os
    import types
    from trax.client import Client
    env = dict(os.environ, RDT_MATCHER="ncc", RDT_VARIANT="ml", TRAX="1", **env_extra)
    with open(tmp_path / "server.err", "w") as err:
        p = subprocess.Popen([sys.executable, "-m", "rdt_jax.integrations.vot"], cwd=tmp_path,
                             env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err)
    s = types.SimpleNamespace(p=p, c=None)
    try:
        s.c = Client(stream=(p.stdin.fileno(), p.stdout.fileno()), timeout=120, log=lambda text: None)
        yield s
    finally:
        s.c = None
        gc.collect()
        for f in (p.stdin, p.stdout):
            f.close()
        if p.poll() is None:
            p.kill()
        p.wait(timeout=60)


def test_vot_server_over_trax_new_objects_and_refusals(tmp_path):
    pytest.importorskip("trax", reason="vot-trax not installed (a test dependency: pip install vot-trax)")
    from trax.image import FileImage
    from trax.region import Rectangle

    def img(i, folder=DEMO / "img"):
        return {"color": FileImage.create(str(folder / f"{i:04d}.jpg"))}
    gt = np.loadtxt(DEMO / "groundtruth_rect.txt")
    x, y, w, h = gt[0]
    with _trax_session(tmp_path) as s:
        _session_checks(s, tmp_path, img, gt)
    # and a client that quits ends it with 0; RDT_TRAX_LOG=1 logs the protocol to stderr, not
    # into it (trax's own log=True writes to stdout, the channel: the client could not connect)
    with _trax_session(tmp_path, RDT_TRAX_LOG="1") as s:
        s.c.initialize(img(1), [(Rectangle.create(x, y, w, h), {})], {})
        s.c.quit()
        assert s.p.wait(timeout=120) == 0
    assert "@@TRAX:hello" in (tmp_path / "server.err").read_text()


def _session_checks(s, tmp_path, img, gt):
    from trax import TraxException
    from trax.region import Polygon, Rectangle
    x, y, w, h = gt[0]
    c, p = s.c, s.p
    assert c.tracker_name == "rdt"
    bx, by = 20.0, 30.0                 # a second object elsewhere (a patch of background)
    poly = Polygon.create([(bx, by), (bx + w, by), (bx + w, by + h), (bx, by + h)])
    objs, _ = c.initialize(img(1), [(Rectangle.create(x, y, w, h), {}), (poly, {})], {})
    assert [r.bounds() for r, _ in objs] == [(x, y, w, h), (bx, by, w, h)]
    # the replies are the library's boxes and peaks for the same frames, object by object
    from rdt_jax.api import Tracker
    mine = [Tracker(matcher="ncc", variant="ml") for _ in range(2)]
    frames = [datasets.read_frame(DEMO / "img" / f"{i:04d}.jpg") for i in range(1, 11)]
    for t, b0 in zip(mine, [(x, y, w, h), (bx, by, w, h)]):
        t.init(frames[0], b0)
    for i in range(2, 11):
        objs, _ = c.frame(img(i), {}, [])
        assert len(objs) == 2
        for (r, props), t in zip(objs, mine):
            want = t.update(frames[i - 1])
            np.testing.assert_allclose(r.bounds(), want, atol=1e-3)
            assert float(props["confidence"]) == pytest.approx(float(t.info.peaks[int(t.info.chosen)]),
                                                               abs=1e-4)
    b = objs[0][0].bounds()             # it followed the target, which left the first box
    assert metrics.iou(np.array([b]), gt[9:10])[0] > 0.6 > metrics.iou(gt[:1], gt[9:10])[0]
    # TraX 4: a frame message that adds an object; the reply holds all three
    objs, _ = c.frame(img(3), {}, [(Rectangle.create(50, 50, 20, 20), {})])
    assert len(objs) == 3 and objs[2][0].bounds() == (50, 50, 20, 20)
    objs2, _ = c.frame(img(4, tmp_path / "missing"), {}, [])      # unreadable: the last boxes
    assert [r.bounds() for r, _ in objs2] == [r.bounds() for r, _ in objs]
    # a new start (two objects) whose second object cannot start ends the session, saying why
    with pytest.raises(TraxException, match="object 2 not started: box .* lies outside"):
        c.initialize(img(5), [(Rectangle.create(x, y, w, h), {}), (Rectangle.create(5000, 5000, 10, 10), {})], {})
    assert p.wait(timeout=120) == 1
    err = (tmp_path / "server.err").read_text().splitlines()
    assert [ln for ln in err if "keeping the last boxes" in ln], err
    assert [ln for ln in err if ln.startswith("rdt: error: object 2 not started")], err


_TRAX_DRIVER = """
import json, os, signal, subprocess, sys, time
from trax import TraxException
from trax.client import Client
from trax.image import FileImage
from trax.region import Rectangle
case, demo, tmp = sys.argv[1:4]
x, y, w, h = [float(v) for v in open(demo + "/groundtruth_rect.txt").readline().split()]
env = dict(os.environ, RDT_MATCHER="ncc", RDT_VARIANT="ml", TRAX="1")
signal.signal(signal.SIGINT, signal.default_int_handler)   # as from a terminal: the server then
# starts with SIGINT in place (an ignored one, as pytest-xdist's workers and `make test &` have,
# would be inherited, and the server keeps an ignored SIGINT ignored)
with open(tmp + "/server.err", "w") as err:
    p = subprocess.Popen([sys.executable, "-m", "rdt_jax.integrations.vot"], cwd=tmp, env=env,
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err)
c = Client(stream=(p.stdin.fileno(), p.stdout.fileno()), timeout=120, log=lambda text: None)
first = {"color": FileImage.create(demo + "/img/0001.jpg")}
told = None
try:
    c.initialize(first, [(Rectangle.create(x, y, w, h), {})], {})
    if case == "sigint":
        time.sleep(0.5)
        p.send_signal(signal.SIGINT)
    else:
        os.close(p.stdin.fileno())
        os.close(p.stdout.fileno())
except TraxException as e:
    told = str(e)
print(json.dumps({"rc": p.wait(timeout=60), "told": told}), flush=True)
os._exit(0)        # libtrax's cleanup of a client whose server is gone can crash: skipped
"""


def test_vot_refusal_names_a_nan_or_special_region():
    """libtrax makes a region with NaN values a ``special`` one."""
    from types import SimpleNamespace
    from rdt_jax.integrations import vot
    special = SimpleNamespace(type="special")
    assert vot.region_to_box(special) is None
    assert vot._refusal(special, None).startswith("a special region (libtrax's name for a region with NaN")
    assert vot._refusal(SimpleNamespace(type="rectangle"), (np.nan, 1.0, 2.0, 3.0)) == \
        "a rectangle region with NaN or infinite values"
    assert vot._refusal(SimpleNamespace(type="polygon"), None) == "an empty polygon region"
    assert vot._log_target("1") == "/dev/stderr" and vot._log_target("0") is False
    assert vot._log_target(None) is False and vot._log_target("t.log").endswith("/t.log")


def test_vot_refusal_of_an_unreadable_first_frame_names_the_file_and_cause():
    from types import SimpleNamespace
    from rdt_jax.integrations import vot
    rect = SimpleNamespace(type="rectangle", bounds=lambda: (1, 2, 3, 4))
    with pytest.raises(vot._Refused, match=r"^the frame that starts an object cannot be read "
                                           r"\(cannot read frame: /x/0001\.jpg\)$"):
        vot._start(None, rect, None, "cannot read frame: /x/0001.jpg")
    with pytest.raises(vot._Refused, match=r"^a special region \(libtrax's name"):
        vot._start(np.zeros((8, 8, 3), np.uint8), SimpleNamespace(type="special"), None)


@pytest.mark.parametrize("case", ["sigint", "disconnect"])
def test_vot_server_interrupt_and_a_lost_client_are_one_line(tmp_path, case):
    """Each in a client process of its own (libtrax's cleanup of a client whose server has
    gone can crash the process it runs in)."""
    pytest.importorskip("trax", reason="vot-trax not installed (a test dependency: pip install vot-trax)")
    import json
    r = subprocess.run([sys.executable, "-c", _TRAX_DRIVER, case, str(DEMO), str(tmp_path)],
                       capture_output=True, text=True, timeout=300, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    code, want = {"sigint": (130, "rdt: interrupted"),
                  "disconnect": (1, "rdt: error: the TraX connection broke after 1 messages, without "
                                    "the client's quit")}[case]
    assert out["rc"] == code, out
    err = (tmp_path / "server.err").read_text()
    assert err.strip().splitlines()[-1].startswith(want) and "Traceback" not in err, err


def test_vot_server_in_a_terminal_says_so_at_once():
    """By hand, stdin a terminal: libtrax would wait for a client forever."""
    pytest.importorskip("trax", reason="vot-trax not installed (a test dependency: pip install vot-trax)")
    import os
    master, slave = os.openpty()
    try:
        r = subprocess.run([sys.executable, "-m", "rdt_jax.integrations.vot"], stdin=slave,
                           capture_output=True, text=True, timeout=60, cwd=REPO)
    finally:
        os.close(master)
        os.close(slave)
    assert r.returncode == 2 and r.stdout == "" and "no TraX client" in r.stderr, r.stderr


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


def test_got10k_images_of_every_mode_paths_and_warm_up():
    pytest.importorskip("got10k.trackers", reason="got10k not installed: pip install got10k six")
    from PIL import Image
    from rdt_jax.integrations.got10k import RDTTracker, _to_array
    from rdt_jax.api import as_rgb_uint8
    path = DEMO / "img" / "0001.jpg"
    with pytest.raises(InputError, match="cannot read frame.*nope.jpg"):    # a bad path: bad input
        _to_array(DEMO / "img" / "nope.jpg")
    rgb = Image.open(path).convert("RGB")
    grey = np.asarray(rgb.convert("L"), np.float64)
    g16 = (grey * 257).astype(np.uint16)
    for img in (Image.fromarray(g16), Image.fromarray(g16.astype(np.int32)),      # I;16, I
                Image.fromarray((grey / 255).astype(np.float32))):                 # F in [0, 1]
        a = as_rgb_uint8(_to_array(img))
        assert a.shape == grey.shape + (3,) and abs(a[..., 0].mean() - grey.mean()) < 1.0, img.mode
    np.testing.assert_array_equal(_to_array(str(path)), np.asarray(rgb))   # read_image=False
    dark = Image.fromarray((g16 // 300).astype(np.int32))        # a 16-bit frame below 256
    assert as_rgb_uint8(_to_array(dark)).max() <= 1              # not 257 times brighter
    gt = np.loadtxt(DEMO / "groundtruth_rect.txt")
    frames = [Image.open(DEMO / "img" / f"{i:04d}.jpg") for i in range(1, 5)]
    warm = RDTTracker(matcher="ncc", variant="rand")
    assert warm.is_deterministic                 # rand restarts from its seed at every init
    a = warm.track([str(DEMO / "img" / f"{i:04d}.jpg") for i in range(1, 5)], gt[0])[0]
    from rdt_jax.api import Tracker
    cold = Tracker.from_pretrained(matcher="ncc", variant="rand")        # no warm-up
    b = cold.track([np.asarray(f.convert("RGB")) for f in frames], gt[0])
    np.testing.assert_array_equal(a, b)          # warming up changes no box
    with pytest.raises(RuntimeError, match="init"):
        Tracker.from_pretrained(matcher="ncc").warm_up(np.asarray(rgb))
