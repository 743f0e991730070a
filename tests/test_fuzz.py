"""The bad-input matrix: every input gets a one-line error and exit 2, or valid boxes.

"Valid" means finite, ``w, h > 0`` and overlapping the frame; never NaN, a hang or a
traceback. The command line is run in subprocesses (about 5 s each for the JAX import and
compilation), all launched at once by one fixture; everything else goes through the
Python API in this process, where frames of one size share one compiled step.
docs/robustness.md lists the inputs and what each gets.
"""
import os
import subprocess
import sys
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pytest

from rdt_jax import InputError, Tracker, datasets, evaluation, synthetic

RDT = [sys.executable, "-m", "rdt_jax.cli"]
W, H = 96, 72  # frame size of the on-disk cases


# --------------------------------------------------------------------------- helpers

def assert_valid_boxes(boxes, hw):
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    h, w = hw
    assert np.all(np.isfinite(b)), b
    assert np.all(b[:, 2] > 0) and np.all(b[:, 3] > 0), b
    assert np.all(b[:, 0] < w) and np.all(b[:, 1] < h), b
    assert np.all(b[:, 0] + b[:, 2] > 0) and np.all(b[:, 1] + b[:, 3] > 0), b


def assert_one_line_error(r, needle):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("rdt: error:")]
    assert len(lines) == 1, r.stderr
    assert needle in lines[0], lines[0]


def write_seq(root: Path, n=12, ext="jpg", seed=3) -> Path:
    s = synthetic.make_sequence(seed, n_frames=n, size=(W, H), target_size=(22, 22), speed=1.5,
                                name=root.name)
    return synthetic.write_sequence(s, root, ext=ext)


def frame_img(seed=0, hw=(H, W)):
    s = synthetic.make_sequence(seed, n_frames=1, size=(hw[1], hw[0]), target_size=(22, 22))
    return s.frame(0)


# --------------------------------------------------------------------------- on-disk cases

def case_bad_frames_and_gt(root: Path) -> Path:
    """OTB folder: every image format and breakage mid-sequence, annotation oddities."""
    d = write_seq(root / "mixed", n=14)
    img = d / "img"
    rgb = frame_img(5)
    bgr = rgb[:, :, ::-1]
    # odd but decodable formats (replacing the JPEGs of the same frames)
    odd = {
        2: ("png", np.dstack([bgr, np.full((H, W), 200, np.uint8)])),          # BGRA
        3: ("png", bgr.astype(np.uint16) * 257),                                 # 16-bit
        5: ("png", cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)),                       # grayscale
        7: ("tif", np.where(np.eye(H, W, dtype=bool)[..., None], np.nan,
                            bgr.astype(np.float32) / 255)),                     # float32 + NaN
        9: ("bmp", bgr),
        12: ("png", np.full((H, W, 3), 77, np.uint8)),                           # constant colour
    }
    for i, (ext, a) in odd.items():
        (img / f"{i:04d}.jpg").unlink()
        assert cv2.imwrite(str(img / f"{i:04d}.{ext}"), a)
    from PIL import Image  # OpenCV cannot write 2-channel images
    (img / "0011.jpg").unlink()
    Image.fromarray(np.dstack([rgb[..., 1], np.full((H, W), 128, np.uint8)]), "LA").save(img / "0011.png")
    # broken frames
    good = (img / "0001.jpg").read_bytes()
    (img / "0004.jpg").write_bytes(b"\x00garbage" * 50)                         # corrupt
    (img / "0006.jpg").write_bytes(good[: len(good) // 2])                       # truncated
    (img / "0008.jpg").write_bytes(b"")                                          # empty file
    (img / "0013.jpg").write_bytes(good[:2] + bytes(len(good) - 4) + good[-2:])  # zeroed body
    # annotation oddities (line i is frame i)
    lines = (d / "groundtruth_rect.txt").read_text().splitlines()
    lines[2] = ""
    lines[4] = "NaN,NaN,NaN,NaN"
    lines[6] = "-5,-5,-10,-10"
    lines[8] = "abc,def"
    lines[9] = "1;2;3"
    (d / "groundtruth_rect.txt").write_text("\n".join(lines) + "\n\n\n")
    return d


BAD_FRAMES = (3, 5, 7, 12)  # 0-based indices of the undecodable frames (files 0004 ... 0013)


def make_cli_cases(root: Path):
    """name -> (argv, expectation); expectation: ("ok", n_frames) or ("error", needle)."""
    out = root / "out"
    out.mkdir()
    c = {}
    d = case_bad_frames_and_gt(root)
    c["bad_frames_and_gt"] = ([d, "--output", out / "mixed.txt"], ("ok", 14))

    d = write_seq(root / "nan_first")
    (d / "groundtruth_rect.txt").write_text("NaN,NaN,NaN,NaN\n" * 12)
    c["nan_first_gt"] = ([d, "--output", out / "x.txt"], ("error", "no valid ground-truth box"))

    d = write_seq(root / "text_gt")
    (d / "groundtruth_rect.txt").write_text("x,y,w,h\n" * 12)
    c["non_numeric_gt"] = ([d, "--output", out / "x.txt"], ("error", "has no line of numbers (its first line reads 'x,y,w,h'"))

    d = write_seq(root / "blank_gt")
    (d / "groundtruth_rect.txt").write_text("\n\n")
    c["blank_gt_file"] = ([d, "--output", out / "x.txt"], ("error", "empty annotation"))

    d = write_seq(root / "corrupt_first")
    (d / "img" / "0001.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    c["corrupt_first_frame"] = ([d, "--output", out / "x.txt"], ("error", "0001.jpg"))

    bad = root / "garbage.mp4"
    bad.write_bytes(np.random.RandomState(0).bytes(4096))
    c["garbage_video"] = ([bad, "--output", out / "x.txt", "--init", "1,1,5,5"],
                          ("error", "cannot open video"))

    d = write_seq(root / "frames_only")
    (d / "groundtruth_rect.txt").unlink()
    c["init_text"] = ([d, "--output", out / "x.txt", "--init", "a,b,c,d"], ("error", "--init"))
    return c


def track_args(argv):
    return ["track"] + [str(a) for a in argv] + ["--matcher", "ncc", "--variant", "ml"]


@pytest.fixture(scope="module")
def cli(tmp_path_factory):
    """Run every subprocess CLI case concurrently, once: name -> (result, argv, expectation).
    Only ``bad_frames_and_gt`` tracks (JAX import and compilation); ``corrupt_first_frame``
    imports JAX; the others fail before that (under a second each)."""
    cases = make_cli_cases(tmp_path_factory.mktemp("fuzz"))

    def run(item):
        name, (argv, exp) = item
        r = subprocess.run(RDT + track_args(argv), capture_output=True, text=True, timeout=300)
        return name, (r, argv, exp)

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(pool.map(run, cases.items()))


def check_cli(res):
    r, argv, (kind, arg) = res
    if kind == "error":
        assert_one_line_error(r, arg)
        return r, None
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    boxes = np.loadtxt(argv[argv.index("--output") + 1], delimiter=",", ndmin=2)
    if arg is not None:
        assert boxes.shape == (arg, 4)
    assert_valid_boxes(boxes, (H, W))
    return r, boxes


def test_cli_bad_frames_and_annotation_lines(cli):
    r, boxes = check_cli(cli["bad_frames_and_gt"])
    warned = [ln for ln in r.stderr.splitlines() if ln.startswith("rdt: warning: ") and "keeping the last box" in ln]
    assert len(warned) == len(BAD_FRAMES), r.stderr
    for i in BAD_FRAMES:
        assert any(f"frame {i + 1}:" in ln for ln in warned), (i, warned)        # counted from 1
        np.testing.assert_array_equal(boxes[i], boxes[i - 1])  # the last box is kept
    assert "AUC" in r.stdout


@pytest.mark.parametrize("name", ["nan_first_gt", "non_numeric_gt", "blank_gt_file",
                                  "corrupt_first_frame", "garbage_video", "init_text"])
def test_cli_error_case(cli, name):
    check_cli(cli[name])


# The CLI in-process (rdt_jax.cli.main): same code path as the subprocess minus the JAX
# import and compilation, which this process has already paid for.

def main_in_process(capsys, argv):
    from rdt_jax import cli as cli_mod
    capsys.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = cli_mod.main(track_args(argv))
    cap = capsys.readouterr()
    return subprocess.CompletedProcess(argv, rc, cap.out, cap.err)


@pytest.fixture(scope="module")
def frames_only(tmp_path_factory):
    d = write_seq(tmp_path_factory.mktemp("fo") / "frames_only")
    (d / "groundtruth_rect.txt").unlink()
    return d


@pytest.mark.parametrize("init,needle", [("nan,1,5,5", "NaN"), ("500,500,10,10", "outside"),
                                         ("inf,0,1,1", "NaN or infinite")])
def test_cli_init_errors_in_process(capsys, frames_only, tmp_path, init, needle):
    r = main_in_process(capsys, [frames_only, "--output", tmp_path / "x.txt", "--init", init])
    assert_one_line_error(r, needle)


def test_cli_gt_box_outside_in_process(capsys, tmp_path):
    d = write_seq(tmp_path / "outside_gt")
    (d / "groundtruth_rect.txt").write_text("500,500,10,10\n" * 12)
    assert_one_line_error(main_in_process(capsys, [d, "--output", tmp_path / "x.txt"]), "outside")


@pytest.mark.parametrize("init", ["-50,-50,300,300", "40,30,1,1", "95,71,30,30"])
def test_cli_odd_init_boxes_in_process(capsys, frames_only, tmp_path, init):
    """Larger than the frame, 1x1, hanging off the bottom-right corner: valid boxes."""
    r = main_in_process(capsys, [frames_only, "--output", tmp_path / "b.txt", f"--init={init}"])
    assert r.returncode == 0, r.stderr
    boxes = np.loadtxt(tmp_path / "b.txt", delimiter=",")
    assert boxes.shape == (12, 4)
    assert_valid_boxes(boxes[1:], (H, W))


def test_cli_negative_init_as_separate_argument(capsys, frames_only, tmp_path):
    r = main_in_process(capsys, [frames_only, "--output", tmp_path / "b.txt", "--init", "-5,-5,30,30"])
    assert r.returncode == 0, r.stderr


def truncated_video(path: Path) -> Path:
    s = synthetic.make_sequence(3, n_frames=20, size=(W, H), target_size=(22, 22))
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (W, H))
    for i in range(20):
        vw.write(s.frame(i)[:, :, ::-1])
    vw.release()
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 6 // 10])  # the header still says 20 frames
    return path


def test_cli_truncated_video(capsys, tmp_path):
    vid = truncated_video(tmp_path / "trunc.avi")
    r = main_in_process(capsys, [vid, "--output", tmp_path / "t.txt", "--init", "30,20,22,22"])
    assert r.returncode == 0, r.stderr
    boxes = np.loadtxt(tmp_path / "t.txt", delimiter=",")
    assert 5 <= len(boxes) < 20
    assert_valid_boxes(boxes, (H, W))


@pytest.mark.parametrize("where", ["folder", "under_a_file"])
def test_cli_unwritable_output(capsys, frames_only, tmp_path, where):
    target = tmp_path / "a_folder"
    target.mkdir()
    if where == "under_a_file":
        (tmp_path / "a_file").write_text("x")
        target = tmp_path / "a_file" / "b.txt"
    r = main_in_process(capsys, [frames_only, "--output", target, "--init", "30,20,22,22"])
    assert_one_line_error(r, "a_folder" if where == "folder" else "a_file")


# --------------------------------------------------------------------------- sequences in-process

def run_folder(d):
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        seq = datasets.load_sequence(d)
        res = evaluation.run_sequence(Tracker(matcher="ncc", variant="ml"), seq,
                                      init_box=evaluation.first_valid_box(seq))
    return seq, res, [str(x.message) for x in w]


def test_missing_frames_in_numbering(tmp_path):
    d = write_seq(tmp_path / "gap", n=12)
    (d / "img" / "0003.jpg").unlink()
    (d / "img" / "0007.jpg").unlink()
    os.symlink(d / "img" / "gone.jpg", d / "img" / "0007.jpg")  # dangling link: not listed
    seq, res, warned = run_folder(d)
    assert len(seq) == 10 and res.boxes.shape == (10, 4)
    assert any("2 frame(s) missing from the numbering (between 0002.jpg and 0004.jpg, between "
               "0006.jpg and 0008.jpg)" in m for m in warned), warned
    gt = datasets.parse_boxes(d / "groundtruth_rect.txt")
    np.testing.assert_array_equal(seq.gt, gt[[0, 1, 3, 4, 5, 7, 8, 9, 10, 11]])   # by number
    assert_valid_boxes(res.boxes, (H, W))


def test_frames_deleted_after_listing(tmp_path):
    d = write_seq(tmp_path / "vanish", n=10)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seq = datasets.load_sequence(d)
    for i in (2, 5, 6):
        seq.frames[i].unlink()
    with pytest.warns(UserWarning, match="keeping the last box"):
        res = evaluation.run_sequence(Tracker(matcher="ncc", variant="ml"), seq)
    assert res.bad_frames == [2, 5, 6]
    assert_valid_boxes(res.boxes, (H, W))


@pytest.mark.parametrize("first_line", ["10,10,1,1", "-40,-40,400,300", "0.2,0.3,0.01,0.01",
                                        "90,66,20,20", "-10,-10,11,11"])
def test_odd_first_boxes_from_annotation(tmp_path, first_line):
    """1x1, larger than the frame, sub-pixel, hanging off a corner: valid boxes."""
    d = write_seq(tmp_path / "s", n=6)
    gt = d / "groundtruth_rect.txt"
    gt.write_text(first_line + "\n" + "\n".join(gt.read_text().splitlines()[1:]) + "\n")
    seq, res, _ = run_folder(d)
    assert_valid_boxes(res.boxes, (H, W))


def test_annotation_parsing_never_raises(tmp_path):
    p = tmp_path / "gt.txt"
    p.write_bytes(b"1,2,3,4\n\n nan , 1,2,3\n-1,-2,-3,-4\nfoo\n1e999,1,1,1\n\xff\xfe\x00\n"
                  b"1\t2\t3\t4\n1 2 3\n" + b"5,5,5,5\r\n" + b"\n\n")
    gt = datasets.parse_boxes(p)
    assert gt.shape == (10, 4)
    valid = datasets._valid_mask(gt)
    assert valid.tolist() == [True, False, False, False, False, False, False, True, False, True]


# --------------------------------------------------------------------------- images in-process

def _img(kind, hw=(H, W)):
    rgb = frame_img(1, hw)
    h, w = hw
    nan_mask = (np.arange(h * w).reshape(h, w) % 7 == 0)[..., None]
    return {
        "gray": cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY),
        "gray_hw1": cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)[..., None],
        "rgba": np.dstack([rgb, np.full((h, w), 255, np.uint8)]),
        "uint16": rgb.astype(np.uint16) * 257,
        "uint16_bigendian": (rgb.astype(np.uint16) * 257).astype(">u2"),
        "uint16_dark": rgb.astype(np.uint16),                       # -> black after /257
        "bool": rgb[..., 0] > 128,
        "int32_out_of_range": rgb.astype(np.int32) * 40 - 3000,
        "int64": rgb.astype(np.int64),
        "int8": (rgb.astype(np.int16) - 128).astype(np.int8),
        "float32_unit": rgb.astype(np.float32) / 255,
        "float64_255": rgb.astype(np.float64),
        "float16": (rgb / 255).astype(np.float16),
        "float_nan": np.where(nan_mask, np.nan, rgb / 255.0),
        "float_inf": np.where(nan_mask, np.inf, rgb / 255.0),
        "float_all_nan": np.full((h, w, 3), np.nan),
        "float_negative": rgb / 255.0 - 0.5,
        "black": np.zeros((h, w, 3), np.uint8),
        "white": np.full((h, w, 3), 255, np.uint8),
        "constant_grey": np.full((h, w, 3), 128, np.uint8),
        "flipped_view": rgb[::-1, ::-1],                            # negative strides
        "fortran": np.asfortranarray(rgb),
        "readonly": np.frombuffer(rgb.tobytes(), np.uint8).reshape(rgb.shape),
        "noise": np.random.RandomState(0).randint(0, 256, (h, w, 3)).astype(np.uint8),
    }[kind]


IMAGE_KINDS = ["gray", "gray_hw1", "rgba", "uint16", "uint16_bigendian", "uint16_dark", "bool",
               "int32_out_of_range", "int64", "int8", "float32_unit", "float64_255", "float16",
               "float_nan", "float_inf", "float_all_nan", "float_negative", "black", "white",
               "constant_grey", "flipped_view", "fortran", "readonly", "noise"]
BOX = (30.0, 20.0, 22.0, 22.0)


@pytest.mark.parametrize("kind", IMAGE_KINDS)
def test_odd_images_throughout(kind):
    """The odd image as every frame, and as frames mid-sequence between normal ones."""
    img = _img(kind)
    t = Tracker(matcher="ncc", variant="ml")
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        t.init(img, BOX)
    # one colour under the box (uint16_dark: every value rounds to 8-bit 0): one warning
    flat = kind in ("black", "white", "constant_grey", "uint16_dark", "float_all_nan")
    assert ["covers a flat" in str(w.message) for w in rec] == ([True] if flat else []), kind
    out = [t.update(img) for _ in range(3)]
    t.init(frame_img(1), BOX)
    for f in (img, frame_img(1), img, img, frame_img(1)):
        out.append(t.update(f))
    assert_valid_boxes(out, (H, W))
    assert np.all(np.isfinite(np.asarray(t.info.peaks)))


@pytest.mark.parametrize("hw,box", [((32, 32), (8, 8, 12, 12)), ((2160, 3840), (1800, 1000, 240, 160)),
                                    ((1, 1), (0, 0, 1, 1))])
def test_tiny_and_4k_frames(hw, box):
    if min(hw) < 8:
        img = np.full(hw + (3,), 90, np.uint8)
    else:  # upscaled, not rendered: a synthetic 4K frame costs seconds
        img = cv2.resize(frame_img(2), (hw[1], hw[0]), interpolation=cv2.INTER_LINEAR)
    t = Tracker(matcher="ncc", variant="ml")
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        t.init(img, box)
    # the 1x1 frame: one flat pixel, under min_size
    assert len(rec) == (2 if min(hw) < 8 else 0), [str(w.message) for w in rec]
    out = [t.update(img) for _ in range(2)]
    assert_valid_boxes(out, hw)


def test_frame_size_changes_mid_sequence():
    t = Tracker(matcher="ncc", variant="ml")
    t.init(frame_img(1), BOX)
    out = [t.update(frame_img(1))]
    with pytest.warns(UserWarning, match=f"frame size changed from {W}x{H} at init to 32x32"):
        out.append(t.update(frame_img(1, (32, 32))))
    assert_valid_boxes(out[-1:], (32, 32))
    with pytest.warns(UserWarning, match=rf"frame size changed from 32x32 \(the previous frames\) to {W}x{H}"):
        out.append(t.update(frame_img(1)))      # not "at init": init's frames were WxH
    assert_valid_boxes(out, (H, W))
    t.init(frame_img(1), BOX)                   # a new init: its size is init's again
    with pytest.warns(UserWarning, match=f"frame size changed from {W}x{H} at init to 32x32"):
        t.update(frame_img(1, (32, 32)))


@pytest.mark.parametrize("img,msg", [
    (np.zeros((H, W, 3), object), "dtype"),
    (np.full((H, W, 3), "a"), "dtype"),
    (np.zeros((H, W, 3), "datetime64[s]"), "dtype"),
    (np.zeros((H, W), [("a", "u1"), ("b", "u1")]), "dtype"),
    (np.zeros((H, W, 5), np.uint8), "shape"),
    (np.zeros((H * W * 3,), np.uint8), "shape"),
    (np.array(7, np.uint8), "shape"),
    (np.zeros((H, 0, 3), np.uint8), "empty"),
    (None, "numpy array"),
    ("frame.jpg", "numpy array"),
])
def test_wrong_images_on_update_are_input_errors(img, msg):
    t = Tracker(matcher="ncc", variant="ml")
    t.init(frame_img(1), BOX)
    before = np.asarray(t.state.box)
    with pytest.raises(InputError, match=msg):
        t.update(img)
    np.testing.assert_array_equal(np.asarray(t.state.box), before)  # state untouched
    assert_valid_boxes([t.update(frame_img(1))], (H, W))            # and still usable


@pytest.mark.parametrize("box,expect", [
    (np.array([30, 20, 22, 22], np.int64), None),
    (["30", "20", "22", "22"], None),
    ([[30, 20], [22, 22]], None),
    ((30, 20, 22, np.inf), "NaN or infinite"),
    ((30, 20, 22, 22, 5), "4 numbers"),
    (None, "4 numbers"),
    ({"x": 1}, "4 numbers"),
    ((W, 0, 10, 10), "outside"),
    ((-10, 0, 10, 10), "outside"),
    ([True, True, True, True], "booleans"),
    (np.ones(4, bool), "booleans"),
    (np.ma.masked_array([30, 20, 22, 22], [0, 1, 0, 0]), "masked"),
    ((30, 20, 1e-4, 22), "at least 0.001 px"),          # the boxes file would read 0.000
    ((30, 20, 22, 1e-46), "positive width and height|at least 0.001 px"),
])
def test_box_types(box, expect):
    t = Tracker(matcher="ncc", variant="ml")
    if expect is None:
        t.init(frame_img(1), box)
        assert_valid_boxes([t.update(frame_img(1))], (H, W))
    else:
        with pytest.raises(InputError, match=expect):
            t.init(frame_img(1), box)


@pytest.mark.parametrize("box", [(-1e39, -1e39, 2e39, 2e39)])
def test_box_overflowing_float32(box):
    t = Tracker(matcher="ncc", variant="ml")
    try:
        t.init(frame_img(1), box)
    except InputError:
        return
    assert_valid_boxes([t.update(frame_img(1))], (H, W))


@pytest.mark.parametrize("kind", ["jpeg_with_trailer", "png_named_jpg"])
def test_decodable_files_named_jpg(tmp_path, kind):
    rgb = frame_img(1)
    ext = ".jpg" if kind == "jpeg_with_trailer" else ".png"
    ok, enc = cv2.imencode(ext, rgb[:, :, ::-1])
    data = enc.tobytes() + (b"SEFT trailer " * 20 if kind == "jpeg_with_trailer" else b"")
    (tmp_path / "0001.jpg").write_bytes(data)
    assert datasets.read_frame(tmp_path / "0001.jpg").shape == (H, W, 3)


def test_api_arguments_that_are_not_what_they_should_be_are_input_errors(tmp_path):
    """Each a one-line ``InputError``, not an error from numpy, pathlib or PIL."""
    from PIL import Image
    from rdt_jax import MultiTracker, TrackerRDT
    img = frame_img(1)
    mt = MultiTracker(matcher="ncc", variant="single")
    with pytest.raises(InputError, match="target 1: box must be 4 numbers"):
        mt.init(img, [[30, 20, 22, 22], [1, 2, 3]])             # rows of unequal lengths
    oracle = Tracker(matcher="ncc", variant="oracle")
    oracle.init(img, (30, 20, 22, 22))
    for gt, msg in (("abc", "gt_box must be 4 numbers"), ([1, 2, 3], "got 3 values")):
        with pytest.raises(InputError, match=msg):
            oracle.update(img, gt_box=gt)
    with pytest.raises(InputError, match="config must be a TrackerConfig, got str"):
        Tracker(matcher="ncc", config="x")
    with pytest.raises(InputError, match="weights must be a file path, got None"):
        Tracker.from_weights(None)
    with pytest.raises(InputError, match="is a folder, not a weights file"):
        Tracker.from_weights(str(tmp_path))
    with pytest.raises(InputError, match="peak_threshold must be a number, got 'x'"):
        TrackerRDT.create(matcher="ncc", peak_threshold="x")
    pytest.importorskip("got10k.trackers", reason="got10k not installed: pip install got10k six")
    from rdt_jax.integrations.got10k import RDTTracker
    g = RDTTracker(matcher="ncc", variant="single")
    pil = Image.fromarray(img)
    for box in ({"x": 1}, "abc"):
        with pytest.raises(InputError, match="box must be 4 numbers"):
            g.init(pil, box)
    with pytest.raises(InputError, match="cannot convert a PIL image of mode La to RGB"):
        g.init(pil.convert("La"), (30, 20, 22, 22))
    for bad in (None, b"\xff\xd8"):
        with pytest.raises(InputError, match="image must be a PIL image, a numpy array or an image"):
            g.init(bad, (30, 20, 22, 22))
