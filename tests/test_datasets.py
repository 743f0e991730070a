"""Loaders on tiny hand-made folders of every layout, plus the real sequences when present."""
import os
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from rdt_jax import datasets as D

W, H = 16, 12


def shared_data() -> Path:
    """``../shared/data`` beside the repository (``RDT_SHARED_DATA`` overrides)."""
    env = os.environ.get("RDT_SHARED_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"


def write_frames(d: Path, n: int, ext: str = "jpg", names=None) -> list[Path]:
    d.mkdir(parents=True, exist_ok=True)
    out = []
    for i in range(n):
        img = np.full((H, W, 3), (10 * i) % 256, np.uint8)
        name = names[i] if names else f"{i + 1:04d}.{ext}"
        cv2.imwrite(str(d / name), img)
        out.append(d / name)
    return out


def boxes_text(n: int, sep: str = ",") -> str:
    return "".join(sep.join(str(v) for v in (i + 1, 2, 5, 6)) + "\n" for i in range(n))


def otb(tmp_path: Path, n=5, gt=None, sep=",", name="Seq", gt_name="groundtruth_rect.txt"):
    d = tmp_path / name
    write_frames(d / "img", n)
    (d / gt_name).write_text(boxes_text(n, sep) if gt is None else gt)
    return d


# ------------------------------------------------------------------ OTB and parsing

@pytest.mark.parametrize("sep", [",", "\t", " ", "  ", ", ", "\t "])
def test_otb_separators(tmp_path, sep):
    d = otb(tmp_path, sep=sep)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s = D.load_otb(d)
    assert s.name == "Seq" and len(s) == 5 and s.layout == "otb"
    assert s.gt.dtype == np.float64 and s.gt.shape == (5, 4)
    np.testing.assert_array_equal(s.gt[:, 0], [1, 2, 3, 4, 5])   # kept as written (1-based)
    np.testing.assert_array_equal(s.gt[0], [1, 2, 5, 6])
    assert s.valid.all()


def test_otb_crlf_no_final_newline_and_trailing_blank_lines(tmp_path):
    d2 = otb(tmp_path, n=3, name="B", gt="1,2,5,6\r\n2,2,5,6\r\n3,2,5,6")
    d3 = otb(tmp_path, n=3, name="C", gt="1,2,5,6\n2,2,5,6\n3,2,5,6\n\n  \n\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for dd in (d2, d3):
            s = D.load_otb(dd)
            assert len(s) == 3 and s.valid.all()


def test_otb_bad_lines_kept_invalid(tmp_path):
    gt = ("1,2,5,6\n"
          "NaN,NaN,NaN,NaN\n"
          "x,y,w,h\n"
          "\n"                 # blank line in the middle: kept (alignment), invalid
          "3,2,-5,6\n"
          "3,2,5,0\n"
          "1,2,3\n"            # wrong count
          "4,2,5,6\n")
    d = otb(tmp_path, n=8, gt=gt)
    with pytest.warns(D.DatasetWarning, match=r"2 line\(s\) that are no box, read as frames without a "
                                              r"target: line 3 \(not numbers: 'x,y,w,h'\) and 1 more$") as rec:
        s = D.load_otb(d)
    assert len(rec) == 1                                   # NaN, blank and bad-size lines: silent
    assert len(s) == 8
    np.testing.assert_array_equal(s.valid, [1, 0, 0, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(s.gt[7], [4, 2, 5, 6])   # alignment preserved
    np.testing.assert_array_equal(s.gt[4], [3, 2, -5, 6])  # values kept as written
    assert np.isnan(s.gt[2]).all()


def test_otb_png_frames_and_fallback_gt_file(tmp_path):
    d = tmp_path / "Jogging"
    write_frames(d / "img", 3, ext="png")
    (d / "groundtruth_rect.1.txt").write_text(boxes_text(3))
    s = D.load_otb(d)
    assert len(s) == 3 and s.frames[0].suffix == ".png"
    assert D.load_sequence(d).layout == "otb"


def test_count_mismatch_warns_once_and_uses_shorter(tmp_path):
    d = otb(tmp_path, n=6, gt=boxes_text(4))
    with pytest.warns(D.DatasetWarning, match="6 frames but 4") as rec:
        s = D.load_otb(d)
    assert len(rec) == 1
    assert len(s) == 4 and len(s.frames) == 4 and s.frames[-1].name == "0004.jpg"
    d2 = otb(tmp_path, n=3, gt=boxes_text(5), name="More")
    with pytest.warns(UserWarning, match="3 frames but 5") as rec:
        s2 = D.load_otb(d2)
    assert len(rec) == 1 and len(s2) == 3 and s2.gt.shape == (3, 4)


def test_frame_order_sorted_names(tmp_path):
    d = tmp_path / "S"
    # numbering starts at 7 and is not zero padded: digit runs compare as numbers
    names = [f"{i}.jpg" for i in (7, 10, 8, 9, 11)]
    write_frames(d / "img", 5, names=names)
    (d / "groundtruth_rect.txt").write_text(boxes_text(5))
    s = D.load_otb(d)
    assert [p.name for p in s.frames] == ["7.jpg", "8.jpg", "9.jpg", "10.jpg", "11.jpg"]
    # zero-padded names: plain sorted order
    d2 = otb(tmp_path, n=12, name="P")
    assert [p.name for p in D.load_otb(d2).frames] == sorted(p.name for p in (d2 / "img").iterdir())


def test_a_frame_missing_mid_sequence_keeps_every_other_frame_on_its_own_box(tmp_path):
    """Line k of the boxes is frame number first + k. Before, with 0004.jpg gone, frame
    0005 was scored against line 4 (frame 4's box), and so on to the end."""
    d = otb(tmp_path, n=8)
    (d / "img" / "0004.jpg").unlink()
    with pytest.warns(D.DatasetWarning, match=r"Seq: 1 frame\(s\) missing from the numbering \(between "
                                              r"0003\.jpg and 0005\.jpg\); each frame keeps"):
        s = D.load_otb(d)
    assert [p.name for p in s.frames] == [f"{i:04d}.jpg" for i in (1, 2, 3, 5, 6, 7, 8)]
    assert s.gt[:, 0].tolist() == [1, 2, 3, 5, 6, 7, 8]        # boxes_text: x = line number
    (d / "img" / "0008.jpg").unlink()                          # the last one too: its line unused
    with pytest.warns(D.DatasetWarning) as rec:
        s = D.load_otb(d)
    assert [str(w.message).split(";")[0] for w in rec] == [
        "Seq: 7 frames but 8 ground-truth lines", "Seq: 1 frame(s) missing from the numbering (between "
        "0003.jpg and 0005.jpg)"]
    assert s.gt[:, 0].tolist() == [1, 2, 3, 5, 6, 7]
    with warnings.catch_warnings():                            # numbers that start later: no gap
        warnings.simplefilter("error")
        d2 = tmp_path / "Late"
        write_frames(d2 / "img", 3, names=["img000041.jpg", "img000042.jpg", "img000043.jpg"])
        (d2 / "groundtruth_rect.txt").write_text(boxes_text(3))
        assert D.load_otb(d2).gt[:, 0].tolist() == [1, 2, 3]


def test_images_outside_the_numbering_are_no_frames(tmp_path):
    d = otb(tmp_path, n=6)
    write_frames(d / "img", 2, names=["thumb.jpg", "0002_copy.jpg"])
    with pytest.warns(D.DatasetWarning, match=r"img: 2 image\(s\) outside the frames' numbering left "
                                              r"out: 0002_copy\.jpg, thumb\.jpg$"):
        s = D.load_otb(d)
    assert [p.name for p in s.frames] == [f"{i:04d}.jpg" for i in range(1, 7)]
    with warnings.catch_warnings():            # names with no numbering most follow: all kept
        warnings.simplefilter("error")
        f = tmp_path / "F"
        write_frames(f, 3, names=["a.jpg", "b.jpg", "c1.jpg"])
        assert [p.name for p in D.load_frames_only(f).frames] == ["a.jpg", "b.jpg", "c1.jpg"]


def test_parse_boxes_mixed_and_polygons(tmp_path):
    f = tmp_path / "gt.txt"
    f.write_text("1, 2\t3 4\n"
                 "10,20,30,20,30,40,10,40\n"                      # axis-aligned polygon
                 "0,5,5,0,10,5,5,10\n"                            # rotated square (diamond)
                 "1;2;3;4\n")
    b = D.parse_boxes(f)
    np.testing.assert_array_equal(b, [[1, 2, 3, 4], [10, 20, 20, 20], [0, 0, 10, 10],
                                      [1, 2, 3, 4]])
    f.write_text("")
    assert D.parse_boxes(f).shape == (0, 4)


# ------------------------------------------------------------------ other layouts

def test_vot_polygons_and_rects(tmp_path):
    d = tmp_path / "ball"
    write_frames(d, 3, names=[f"{i:08d}.jpg" for i in (1, 2, 3)])
    (d / "groundtruth.txt").write_text(
        "492.000,463.000,492.000,417.000,539.000,417.000,539.000,463.000\n"
        "10.5,20,30.5,25,25.5,45,5.5,40\n"
        "3,4,5,6\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s = D.load_vot(d)
    np.testing.assert_allclose(s.gt, [[492, 417, 47, 46], [5.5, 20, 25, 25], [3, 4, 5, 6]])
    assert s.valid.all() and s.layout == "vot"
    assert D.load_sequence(d).layout == "vot"


def test_vot_color_subfolder(tmp_path):
    d = tmp_path / "bag"
    write_frames(d / "color", 4, names=[f"{i:08d}.jpg" for i in range(1, 5)])
    (d / "groundtruth.txt").write_text("1,1,5,1,5,5,1,5\n" * 4)
    s = D.load_sequence(d)
    assert s.layout == "vot" and len(s) == 4
    np.testing.assert_array_equal(s.gt[0], [1, 1, 4, 4])


def test_vot2020_mask_lines_are_the_boxes_of_their_pixels(tmp_path):
    """VOT2020+ ``m<x0>,<y0>,<w>,<h>,<RLE>`` lines (run lengths of 0s and 1s, 0s first, row
    by row in the w x h region): the pixels' bounding box; an empty mask is not a box."""
    assert list(D.mask_box("m5,6,4,3,0,12")) == [5, 6, 4, 3]          # the whole region
    # region 3 x 2 at (10, 10): 0 1 1 / 1 1 0 -> columns 0-2, rows 0-1
    assert list(D.mask_box("m10,10,3,2,1,4,1")) == [10, 10, 3, 2]
    assert list(D.mask_box("m3,4,2,2,3,1")) == [4, 5, 1, 1]              # the last pixel alone
    for bad in ("m0,0,0,0,0", "m3,4,2,2,4", "m3,4,2,2,0,5", "m1,2,3", "mx"):   # empty, overflow, short
        assert np.isnan(D.mask_box(bad)).all(), bad
    d = tmp_path / "vot20seq"
    write_frames(d / "color", 3, names=[f"{i:08d}.jpg" for i in (1, 2, 3)])
    (d / "groundtruth.txt").write_text("m5,6,4,3,0,12\nm10,10,3,2,1,4,1\nm0,0,0,0,0\n")
    s = D.load_sequence(d)
    assert s.layout == "vot"
    np.testing.assert_array_equal(s.gt[:2], [[5, 6, 4, 3], [10, 10, 3, 2]])
    assert list(s.valid) == [True, True, False]


def test_vot_frames_of_the_channel_its_sequence_file_names(tmp_path):
    """A VOT ``sequence`` metadata file: ``channels.color=rgb/%08d.jpg`` (not ``color/``)."""
    d = tmp_path / "seqRGB"
    write_frames(d / "rgb", 3, names=[f"{i:08d}.jpg" for i in (1, 2, 3)])
    (d / "groundtruth.txt").write_text("1,1,5,5\n" * 3)
    (d / "sequence").write_text("channels.color=rgb/%08d.jpg\nfps=30\n")
    s = D.load_sequence(d)
    assert s.layout == "vot" and len(s) == 3 and s.frames[0].parent.name == "rgb"
    (d / "sequence").write_text("channels.ir=rgb/%08d.jpg\n")            # an infrared-only set
    assert len(D.load_sequence(d)) == 3


def test_got10k_absence_and_init_only(tmp_path):
    d = tmp_path / "GOT-10k_Val_000001"
    write_frames(d, 4, names=[f"{i:08d}.jpg" for i in range(1, 5)])
    (d / "groundtruth.txt").write_text("1,2,5,6\n1,2,5,6\n0,0,0,0\n1,2,5,6\n")
    (d / "absence.label").write_text("0\n1\n0\n0\n")
    s = D.load_sequence(d)
    assert s.layout == "got10k"
    np.testing.assert_array_equal(s.valid, [1, 0, 0, 1])
    # without absence.label: a plain VOT-like folder, still loadable by load_got10k
    (d / "absence.label").unlink()
    np.testing.assert_array_equal(D.load_got10k(d).valid, [1, 1, 0, 1])
    # test split: only the first frame is annotated
    (d / "groundtruth.txt").write_text("1,2,5,6\n")
    with pytest.warns(D.DatasetWarning, match="init-only"):
        s = D.load_got10k(d)
    assert len(s) == 4 and s.valid.tolist() == [True, False, False, False]
    # a test-split folder without label files is detected as VOT: every frame is kept too
    assert D.detect_layout(d) == "vot"
    with pytest.warns(D.DatasetWarning, match="init-only"):
        s = D.load_sequence(d)
    assert len(s) == 4 and s.valid.tolist() == [True, False, False, False]


def test_lasot_flags(tmp_path):
    d = tmp_path / "airplane-1"
    write_frames(d / "img", 5, names=[f"{i:08d}.jpg" for i in range(1, 6)])
    (d / "groundtruth.txt").write_text(boxes_text(5))
    (d / "full_occlusion.txt").write_text("0,0,1,0,0")
    (d / "out_of_view.txt").write_text("0,0,0,0,1\n")
    s = D.load_sequence(d)
    assert s.layout == "lasot"
    np.testing.assert_array_equal(s.valid, [1, 1, 0, 1, 0])
    (d / "full_occlusion.txt").unlink()
    (d / "out_of_view.txt").unlink()
    assert D.load_lasot(d).valid.all()


def test_uav123_nan_rows_and_range(tmp_path):
    frames = tmp_path / "data_seq" / "UAV123" / "bird1"
    write_frames(frames, 8, names=[f"{i:06d}.jpg" for i in range(1, 9)])
    anno = tmp_path / "anno" / "UAV123" / "bird1_2.txt"
    anno.parent.mkdir(parents=True)
    anno.write_text("1,2,5,6\nNaN,NaN,NaN,NaN\n3,2,5,6\n")
    s = D.load_uav123(frames, anno, start=4, end=6)
    assert s.name == "bird1_2" and s.layout == "uav123" and len(s) == 3
    assert [p.name for p in s.frames] == ["000004.jpg", "000005.jpg", "000006.jpg"]
    np.testing.assert_array_equal(s.valid, [1, 0, 1])
    full = tmp_path / "anno" / "UAV123" / "bird1.txt"
    full.write_text(boxes_text(8))
    assert len(D.load_uav123(frames, full)) == 8
    with pytest.raises(D.DatasetError):
        D.load_uav123(frames, tmp_path / "missing.txt")


# ------------------------------------------------------------------ discovery and errors

def test_find_sequences(tmp_path):
    root = tmp_path / "root"
    otb(root / "otb", name="Zeta")
    otb(root / "otb", name="Alpha")
    d = root / "vot" / "nested" / "mid"
    write_frames(d, 2)
    (d / "groundtruth.txt").write_text("1,1,5,1,5,5,1,5\n" * 2)
    (root / "junk" / "img").mkdir(parents=True)  # no annotation: not a sequence
    (root / ".hidden").mkdir()
    otb(root / ".hidden", name="Beta")
    found = D.find_sequences(root)
    assert [p.name for p in found] == ["Alpha", "Zeta", "mid"]
    # a root that is itself a sequence
    assert D.find_sequences(root / "otb" / "Alpha") == [root / "otb" / "Alpha"]
    assert D.find_sequences(root / "junk") == []
    with pytest.raises(D.DatasetError):
        D.find_sequences(tmp_path / "nope")


def test_dataset_errors_name_the_path(tmp_path):
    missing = tmp_path / "missing"
    for fn in (D.load_otb, D.load_vot, D.load_got10k, D.load_lasot, D.load_sequence):
        with pytest.raises(D.DatasetError, match="missing"):
            fn(missing)
    assert issubclass(D.DatasetError, ValueError)
    d = tmp_path / "noframes"
    (d / "img").mkdir(parents=True)
    (d / "groundtruth_rect.txt").write_text(boxes_text(3))
    with pytest.raises(D.DatasetError, match="noframes") as e:
        D.load_otb(d)
    assert "\n" not in str(e.value)
    d2 = tmp_path / "nogt"
    write_frames(d2 / "img", 2)
    with pytest.raises(D.DatasetError, match="nogt"):
        D.load_otb(d2)
    with pytest.raises(D.DatasetError, match="nogt"):
        D.load_sequence(d2)
    d3 = otb(tmp_path, name="emptygt", gt="\n\n")
    with pytest.raises(D.DatasetError, match="emptygt"):
        D.load_otb(d3)


# ------------------------------------------------------------------ frame decoding

def _single_frame_seq(tmp_path, img, name="f.png"):
    d = tmp_path / Path(name).stem
    (d / "img").mkdir(parents=True)
    assert cv2.imwrite(str(d / "img" / name), img)
    (d / "groundtruth_rect.txt").write_text("1,1,2,2\n")
    return D.load_otb(d)


def test_grayscale_png_and_jpg_replicated(tmp_path):
    g = np.arange(W * H, dtype=np.uint8).reshape(H, W)
    f = _single_frame_seq(tmp_path, g).frame(0)
    assert f.shape == (H, W, 3) and f.dtype == np.uint8
    np.testing.assert_array_equal(f[:, :, 0], g)
    np.testing.assert_array_equal(f[:, :, 0], f[:, :, 2])
    gj = np.full((H, W), 77, np.uint8)
    fj = _single_frame_seq(tmp_path, gj, "g.jpg").frame(-1)
    assert fj.shape == (H, W, 3) and abs(int(fj[0, 0, 1]) - 77) <= 2


def test_rgba_png_drops_alpha_and_is_rgb(tmp_path):
    bgra = np.zeros((H, W, 4), np.uint8)
    bgra[..., 0] = 200   # blue in BGR order
    bgra[..., 2] = 10    # red
    bgra[..., 3] = 0     # fully transparent: must not matter
    f = _single_frame_seq(tmp_path, bgra).frame(0)
    assert f.shape == (H, W, 3)
    np.testing.assert_array_equal(f[0, 0], [10, 0, 200])


def test_color_jpg_is_rgb(tmp_path):
    bgr = np.zeros((H, W, 3), np.uint8)
    bgr[..., 2] = 250    # red in BGR
    f = _single_frame_seq(tmp_path, bgr, "c.png").frame(0)
    np.testing.assert_array_equal(f[0, 0], [250, 0, 0])


def test_16bit_png_scaled(tmp_path):
    g16 = np.zeros((H, W), np.uint16)
    g16[0, 0], g16[0, 1], g16[0, 2] = 65535, 257 * 100, 0
    f = _single_frame_seq(tmp_path, g16).frame(0)
    assert f.dtype == np.uint8
    np.testing.assert_array_equal(f[0, :3, 0], [255, 100, 0])
    c16 = np.zeros((H, W, 3), np.uint16)
    c16[..., 0] = 65535  # blue
    f = _single_frame_seq(tmp_path, c16, "c16.png").frame(0)
    np.testing.assert_array_equal(f[0, 0], [0, 0, 255])


def test_corrupt_and_truncated_jpeg_raise_frame_error(tmp_path):
    d = otb(tmp_path, n=3)
    frames = sorted((d / "img").iterdir())
    frames[1].write_bytes(b"this is not a jpeg at all")
    data = frames[2].read_bytes()
    frames[2].write_bytes(data[: len(data) // 2])
    s = D.load_otb(d)
    assert s.frame(0).shape == (H, W, 3)
    with pytest.raises(D.FrameError, match="0002.jpg") as e:
        s.frame(1)
    assert e.value.path == frames[1]
    with pytest.raises(D.FrameError, match="truncated"):
        s.frame(2)
    frames[0].write_bytes(b"")
    with pytest.raises(D.FrameError, match="empty"):
        s.frame(0)
    frames[0].unlink()
    with pytest.raises(D.FrameError):
        s.frame(0)


def test_an_image_header_past_opencvs_pixel_limit_is_a_frame_error(tmp_path):
    """A PNG whose header claims 60000x60000 pixels: OpenCV refuses it with ``cv2.error``,
    which must reach the caller as the ``FrameError`` of that file (a warning in ``rdt``)."""
    import struct
    import zlib
    ok, png = cv2.imencode(".png", np.zeros((8, 8, 3), np.uint8))
    png = bytearray(png.tobytes())
    ihdr = bytearray(png[12:29])                   # b"IHDR" + 13 bytes of data
    ihdr[4:12] = struct.pack(">II", 60000, 60000)
    png[12:29] = ihdr
    png[29:33] = struct.pack(">I", zlib.crc32(bytes(ihdr)))
    f = tmp_path / "huge.png"
    f.write_bytes(bytes(png))
    with pytest.raises(D.FrameError, match="huge.png") as e:
        D.read_frame(f)
    assert "cannot decode image" in str(e.value)


def test_sequence_interface(tmp_path):
    s = D.load_otb(otb(tmp_path, n=4))
    assert s.size == (W, H)
    frames = list(s)
    assert len(frames) == 4 and all(f.shape == (H, W, 3) for f in frames)
    assert frames[2][0, 0, 0] == pytest.approx(20, abs=2)
    np.testing.assert_array_equal(s.init_box, s.gt[0])
    with pytest.raises(IndexError):
        s.frame(4)
    with pytest.raises(ValueError):
        D.Sequence("bad", s.frames, s.gt[:2], s.valid)


# ------------------------------------------------------------------ frames only

def test_frames_only_folder(tmp_path):
    write_frames(tmp_path / "clip", 3)
    s = D.load_frames_only(tmp_path / "clip")
    assert len(s) == 3 and not s.valid.any() and np.isnan(s.gt).all()
    assert s.frame(1).shape == (H, W, 3)
    write_frames(tmp_path / "clip2" / "img", 2)
    assert len(D.load_frames_only(tmp_path / "clip2")) == 2
    with pytest.raises(D.DatasetError):
        D.load_frames_only(tmp_path / "nothing")
    (tmp_path / "emptydir").mkdir()
    with pytest.raises(D.DatasetError):
        D.load_frames_only(tmp_path / "emptydir")


def test_frames_only_video(tmp_path):
    path = tmp_path / "v.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
    if not vw.isOpened():
        pytest.skip("no MJPG writer in this OpenCV build")
    levels = [20, 60, 100, 140, 180, 220]
    for v in levels:
        vw.write(np.full((24, 32, 3), v, np.uint8))
    vw.release()
    s = D.load_frames_only(path)
    assert isinstance(s, D.VideoSequence) and s.name == "v"
    assert len(s) == 6 and s.size == (32, 24)
    got = [int(f.mean()) for f in s]
    assert len(got) == 6 and all(abs(a - b) <= 3 for a, b in zip(got, levels))
    # random access, forwards and backwards
    for i in (3, 4, 1, 5, 0, 5):
        assert abs(int(s.frame(i).mean()) - levels[i]) <= 3
    assert s.frame(2).shape == (24, 32, 3) and s.frame(2).dtype == np.uint8
    with pytest.raises(IndexError):
        s.frame(6)
    assert s.gt.shape == (6, 4) and not s.valid.any()
    s.close()
    with pytest.raises(D.DatasetError):
        D.load_sequence(path)


def test_video_without_frames_is_a_dataset_error(tmp_path):
    path = tmp_path / "empty.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
    if not vw.isOpened():
        pytest.skip("no MJPG writer in this OpenCV build")
    vw.release()
    if not cv2.VideoCapture(str(path)).isOpened():
        pytest.skip("this OpenCV build does not open a frameless container")
    with pytest.raises(D.DatasetError, match="no decodable frames"):
        D.load_frames_only(path)


# ------------------------------------------------------------------ the real sequences

# name: (layout, frames used, (W, H)), from shared/data/README.md
README_TABLE = {
    "Car1": ("otb", 1020, (320, 240)), "Couple": ("otb", 140, (320, 240)),
    "Crossing": ("otb", 120, (360, 240)), "Diving": ("otb", 215, (400, 224)),
    "Football1": ("otb", 74, (352, 288)), "Human3": ("otb", 199, (480, 640)),
    "Skiing": ("otb", 81, (640, 360)), "Surfer": ("otb", 376, (480, 360)),
    "Toy": ("otb", 271, (320, 240)), "ball1": ("vot", 105, (1280, 720)),
    "building5": ("otb", 161, (1280, 720)), "wakeboard7": ("otb", 67, (1280, 720)),
    "Bird1": ("otb", 408, (720, 400)), "Bird2": ("otb", 99, (720, 400)),
    "Dog": ("otb", 127, (352, 240)), "DragonBaby": ("otb", 113, (640, 360)),
    "Girl": ("otb", 500, (128, 96)), "Gym": ("otb", 767, (426, 234)),
    "MountainBike6": ("otb", 81, (1280, 720)), "Vase": ("otb", 271, (320, 240)),
    "Woman": ("otb", 597, (352, 288)), "snowboarding4": ("otb", 67, (1280, 720)),
    "wakeboard10": ("otb", 157, (1280, 720)), "vot14_car": ("vot", 252, (640, 272)),
    "Deer": ("otb", 71, (704, 400)), "Suv": ("otb", 300, (320, 240)),
    "Coke": ("otb", 150, (640, 480)), "Tiger1": ("otb", 150, (640, 480)),
    "Lemming": ("otb", 150, (640, 480)), "BlurCar2": ("otb", 150, (640, 480)),
    "boat1": ("otb", 150, (640, 360)), "S0310": ("otb", 118, (512, 270)),
}

real = pytest.mark.skipif(not (shared_data() / "sequences").is_dir(),
                          reason=f"shared data not found at {shared_data()} "
                                 "(set RDT_SHARED_DATA)")


@real
def test_real_sequences_match_readme():
    root = shared_data() / "sequences"
    paths = D.find_sequences(root)
    assert sorted(p.name for p in paths) == sorted(README_TABLE)
    assert [p.name for p in paths] == sorted(p.name for p in paths)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        seqs = {p.name: D.load_sequence(p) for p in paths}
    warned = sorted(str(w.message).split(":")[0] for w in rec)
    assert warned == ["Diving", "Football1"]
    for name, (layout, n, size) in README_TABLE.items():
        s = seqs[name]
        assert (s.layout, len(s), s.size) == (layout, n, size), name
        assert s.gt.shape == (n, 4) and s.valid.shape == (n,)
        assert s.valid[0], name
    f = seqs["Car1"].frame(0)  # 1-channel JPEGs -> 3 equal channels
    assert f.shape == (240, 320, 3)
    np.testing.assert_array_equal(f[..., 0], f[..., 1])
    np.testing.assert_array_equal(seqs["ball1"].gt[0], [492, 417, 47, 46])
    np.testing.assert_array_equal(seqs["Couple"].gt[0], [51, 47, 25, 62])   # tab separated
    np.testing.assert_array_equal(seqs["S0310"].gt[0], [405.5, 71, 26, 28])
    assert seqs["Human3"].frame(-1).shape == (640, 480, 3)  # GT without final newline


# ------------------------------------------------------------------ OTB specials

def test_two_target_folders_are_two_sequences_and_an_empty_file_is_none(tmp_path):
    root = tmp_path / "otb"
    j = root / "Jogging"
    write_frames(j / "img", 4)
    (j / "groundtruth_rect.1.txt").write_text(boxes_text(4))
    (j / "groundtruth_rect.2.txt").write_text("9,9,3,3\n" * 4)
    h = root / "Human4"                          # OTB-100: an empty file for target 1
    write_frames(h / "img", 3)
    (h / "groundtruth_rect.1.txt").write_text("")
    (h / "groundtruth_rect.2.txt").write_text(boxes_text(3))
    k = root / "Kite"                            # the other spelling of a target's file
    write_frames(k / "img", 2)
    (k / "groundtruth_rect1.txt").write_text(boxes_text(2))
    found = D.find_sequences(root)
    assert [p.relative_to(root).as_posix() for p in found] == [
        "Human4", "Jogging/groundtruth_rect.1.txt", "Jogging/groundtruth_rect.2.txt", "Kite"]
    seqs = [D.load_sequence(p) for p in found]
    assert [s.name for s in seqs] == ["Human4", "Jogging.1", "Jogging.2", "Kite"]
    np.testing.assert_array_equal(seqs[2].gt, np.tile([9, 9, 3, 3], (4, 1)))
    np.testing.assert_array_equal(seqs[0].gt, D.parse_boxes(h / "groundtruth_rect.2.txt"))
    assert D.load_sequence(j).name == "Jogging.1"          # the folder: its first target
    assert [D.sequence_name(p) for p in found] == [s.name for s in seqs]
    assert D.sequence_name(j) == "Jogging.1" and D.sequence_name(h) == "Human4"
    c = root / "Car"                             # groundtruth_rect.txt is target 1, then .1
    write_frames(c / "img", 2)
    (c / "groundtruth_rect.txt").write_text(boxes_text(2))
    (c / "groundtruth_rect.1.txt").write_text(boxes_text(2))
    cars = [p for p in D.find_sequences(root) if p.parent.name == "Car"]
    assert [p.name for p in cars] == ["groundtruth_rect.txt", "groundtruth_rect.1.txt"]
    assert [D.load_sequence(p).name for p in cars] == ["Car.1", "Car.2"]
    assert D.detect_layout(j / "groundtruth_rect.2.txt") == "otb"
    assert D.detect_layout(j / "img" / "0001.jpg") is None
    assert D.otb_targets(h) == [h / "groundtruth_rect.2.txt"]
    with pytest.raises(D.DatasetError, match="not an annotation file"):
        D.load_otb(j, annotation=h / "groundtruth_rect.2.txt")
    # a folder whose only annotation file is empty is still found, and says why it fails
    e = root / "Empty"
    write_frames(e / "img", 2)
    (e / "groundtruth_rect.txt").write_text("")
    assert e in D.find_sequences(root)
    with pytest.raises(D.DatasetError, match="empty annotation"):
        D.load_sequence(e)


def test_david_starts_at_frame_300(tmp_path):
    d = tmp_path / "David"
    (d / "img").mkdir(parents=True)
    for i in range(1, 306):                      # listed, not decoded, by the loader
        (d / "img" / f"{i:04d}.jpg").write_bytes(b"")
    (d / "groundtruth_rect.txt").write_text(boxes_text(6))
    with warnings.catch_warnings():
        warnings.simplefilter("error")           # the counts now agree: no warning
        s = D.load_otb(d)
    assert [p.name for p in s.frames] == [f"{i:04d}.jpg" for i in range(300, 306)]
    assert D.OTB_FIRST_FRAME["david"] == 300
    # another sequence with more images than boxes keeps its first images (Diving)
    (d / "groundtruth_rect.txt").write_text(boxes_text(6))
    o = tmp_path / "Diving"
    (d).rename(o)
    with pytest.warns(D.DatasetWarning, match="305 frames but 6"):
        s = D.load_otb(o)
    assert s.frames[0].name == "0001.jpg"


def test_got10k_cover_zero_is_invalid(tmp_path):
    d = tmp_path / "GOT-10k_Val_000002"
    write_frames(d, 4, names=[f"{i:08d}.jpg" for i in range(1, 5)])
    (d / "groundtruth.txt").write_text("1,2,5,6\n" * 4)
    (d / "cover.label").write_text("8\n0\n3\n")          # the fourth entry is missing
    s = D.load_sequence(d)
    assert s.layout == "got10k" and s.valid.tolist() == [True, False, True, True]


def test_uav123_root_layout(tmp_path):
    root = tmp_path / "Dataset_UAV123"
    write_frames(root / "data_seq" / "UAV123" / "bike1", 4, names=[f"{i:06d}.jpg" for i in range(1, 5)])
    write_frames(root / "data_seq" / "UAV123" / "bird1", 3, names=[f"{i:06d}.jpg" for i in range(1, 4)])
    (root / "anno" / "UAV123").mkdir(parents=True)
    (root / "anno" / "UAV123" / "bike1.txt").write_text("1,2,5,6\nNaN,NaN,NaN,NaN\n1,2,5,6\n1,2,5,6\n")
    (root / "anno" / "UAV123" / "bird1_2.txt").write_text("1,2,5,6\n")
    (root / "anno" / "UAV20L").mkdir()
    (root / "anno" / "UAV20L" / "bike1.txt").write_text("1,2,5,6\n" * 4)   # frames in data_seq/UAV123
    (root / "anno" / "UAV123" / "ghost.txt").write_text("1,2,5,6\n")       # no frames: not listed
    found = D.find_sequences(root)              # the root's UAV123 benchmark, not UAV20L
    assert [p.relative_to(root).as_posix() for p in found] == [
        "anno/UAV123/bike1.txt", "anno/UAV123/bird1_2.txt"]
    s = D.load_sequence(found[0])
    assert (s.name, s.layout, len(s), s.valid.tolist()) == ("bike1", "uav123", 4, [True, False, True, True])
    long = D.find_sequences(root / "anno" / "UAV20L")                   # that benchmark alone
    assert [p.relative_to(root).as_posix() for p in long] == ["anno/UAV20L/bike1.txt"]
    assert len(D.load_sequence(long[0])) == 4 and D.sequence_name(long[0]) == "bike1"
    assert D.detect_layout(found[1]) == "uav123"
    # bird1_2 is frames 775-1477 of bird1/ in the benchmark's table: this bird1 has 3
    with pytest.raises(D.DatasetError, match=r"bird1_2: its frames start at 775, but .*bird1 has 3"):
        D.load_sequence(found[1])
    assert D.detect_layout(root / "anno" / "UAV123" / "ghost.txt") is None
    # a sub-sequence outside the table is refused with the loader that takes a range
    (root / "anno" / "UAV123" / "bird1_9.txt").write_text("1,2,5,6\n")
    with pytest.raises(D.DatasetError, match=r"bird1_9: a UAV123 sub-sequence of .*bird1 outside the "
                                             r"benchmark's frame table.*datasets\.load_uav123"):
        D.load_sequence(root / "anno" / "UAV123" / "bird1_9.txt")


def test_uav123_sub_sequences_take_their_frames_from_the_benchmark_table(tmp_path, monkeypatch):
    t = D.uav123_frame_table()
    assert len(t["UAV123"]) == 123 and len(t["UAV20L"]) == 20
    assert t["UAV123"]["bird1_2"] == ("bird1", 775, 1477) and t["UAV123"]["car1_3"] == ("car1", 1627, 2629)
    assert t["UAV20L"]["bike1"] == ("bike1", 1, 3085)
    assert all(1 <= s <= e for v in t.values() for _, s, e in v.values())
    root = tmp_path / "Dataset_UAV123"
    write_frames(root / "data_seq" / "UAV123" / "bird1", 5, names=[f"{i:06d}.jpg" for i in range(1, 6)])
    (root / "anno" / "UAV123").mkdir(parents=True)
    (root / "anno" / "UAV123" / "bird1_2.txt").write_text("1,2,5,6\n3,4,5,6\n")
    (root / "anno" / "UAV123" / "bird1_1.txt").write_text("1,2,5,6\n" * 2)
    monkeypatch.setitem(t, "UAV123", {"bird1_1": ("bird1", 1, 2), "bird1_2": ("bird1", 3, 4)})
    s = D.load_sequence(root / "anno" / "UAV123" / "bird1_2.txt")
    assert (s.name, len(s)) == ("bird1_2", 2)
    assert [Path(f).name for f in s.frames] == ["000003.jpg", "000004.jpg"]
    np.testing.assert_array_equal(s.gt[1], [3, 4, 5, 6])
    s1 = D.load_sequence(root / "anno" / "UAV123" / "bird1_1.txt")
    assert [Path(f).name for f in s1.frames] == ["000001.jpg", "000002.jpg"]


def test_uav123_frame_table_is_the_got10k_toolkits():
    got10k = pytest.importorskip("got10k.datasets")
    import json
    theirs = json.loads((Path(got10k.__file__).parent / "uav123.json").read_text())
    ours = D.uav123_frame_table()
    assert set(ours) == set(theirs)
    for v, table in theirs.items():
        assert ours[v] == {k: (e["folder_name"], e["start_frame"], e["end_frame"])
                           for k, e in table.items()}


def test_a_folder_whose_annotation_is_not_numbers_fails_alone(tmp_path):
    """Listing a root does not fail on one bad annotation file: that sequence's loader
    says what is wrong, and the others load."""
    from rdt_jax import synthetic
    for n in ("Good", "Bad"):
        synthetic.write_sequence(synthetic.make_sequence(1, n_frames=3, size=(40, 30),
                                                         target_size=(8, 8), name=n), tmp_path / n)
    (tmp_path / "Bad" / "groundtruth_rect.txt").write_text("x,y,w,h\n" * 3)
    assert [p.name for p in D.find_sequences(tmp_path)] == ["Bad", "Good"]
    assert D.sequence_name(tmp_path / "Bad") == "Bad"
    with pytest.raises(D.DatasetError, match=r"groundtruth_rect\.txt has no line of numbers \(its "
                                             r"first line reads 'x,y,w,h'"):
        D.load_sequence(tmp_path / "Bad")
    assert len(D.load_sequence(tmp_path / "Good")) == 3
    (tmp_path / "Bad" / "groundtruth_rect.txt").write_text("x,y,w,h\n1,2,3,4\nNaN,NaN,NaN,NaN\n")
    with pytest.warns(D.DatasetWarning, match=r"groundtruth_rect\.txt line 1 is not numbers \('x,y,w,h'\): "
                                              r"frame 1 has no box .*a header line shifts every box"):
        s = D.load_sequence(tmp_path / "Bad")     # a header line is one invalid frame, said once
    assert s.valid.tolist() == [False, True, False]
    (tmp_path / "Bad" / "groundtruth_rect.txt").write_text("1,2,3\n4,5,6\n7,8,9\n")  # no line is a box
    with pytest.raises(D.DatasetError, match=r"groundtruth_rect\.txt: no line is a box \(line 1: 3 values; "
                                             r"expected x,y,w,h or polygon corners\)"):
        D.load_sequence(tmp_path / "Bad")
    (tmp_path / "Bad" / "groundtruth_rect.txt").write_text("1,2,3\n1,2,3,4\nnan,nan,nan,nan\n")
    with pytest.warns(D.DatasetWarning, match="line 1 is 3 values"):
        assert D.load_sequence(tmp_path / "Bad").valid.tolist() == [False, True, False]
    import warnings
    (tmp_path / "Bad" / "groundtruth_rect.txt").write_text("1,2,3,4\nnan,nan,nan,nan\n\n1,2,3,4\n")
    with warnings.catch_warnings():               # NaN and blank lines: an absent target, no warning
        warnings.simplefilter("error", D.DatasetWarning)
        assert D.parse_boxes(tmp_path / "Bad" / "groundtruth_rect.txt").shape == (4, 4)
    (tmp_path / "Bad" / "groundtruth_rect.txt").write_text("1,2,3,4\nnan,nan,nan,nan\n\n4,5,6\n")
    with pytest.warns(D.DatasetWarning, match=r"Bad/groundtruth_rect\.txt: 1 line\(s\) that are no box, "
                                              r"read as frames without a target: line 4 \(3 values: '4,5,6'\)$"):
        b = D.parse_boxes(tmp_path / "Bad" / "groundtruth_rect.txt")   # a broken line: invalid, said
    assert b.shape == (4, 4) and np.isnan(b[1:]).all()


def test_quiet_opencv_restores_the_level_after_nested_and_concurrent_blocks():
    """Threads decoding frames at once must not leave OpenCV silenced for good: the level
    before the first block comes back after the last."""
    import threading
    log = cv2.utils.logging
    before = log.getLogLevel()
    assert before != log.LOG_LEVEL_SILENT
    with D.quiet_opencv():
        with D.quiet_opencv():
            assert log.getLogLevel() == log.LOG_LEVEL_SILENT
        assert log.getLogLevel() == log.LOG_LEVEL_SILENT
    assert log.getLogLevel() == before
    gate = threading.Barrier(4)

    def work():
        for i in range(50):
            with D.quiet_opencv():
                if i == 0:
                    gate.wait()              # all four inside at once
    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert log.getLogLevel() == before


def test_quiet_fd2_nests_and_restores_the_descriptor(capfd):
    """What C code writes to fd 2 inside the block is dropped; nested blocks share one
    redirection and the descriptor is the same file again after the outermost."""
    import os
    before = os.fstat(2)
    with D._quiet_fd2():
        os.write(2, b"dropped 1\n")
        with D._quiet_fd2():
            os.write(2, b"dropped 2\n")
        os.write(2, b"dropped 3\n")
    os.write(2, b"kept\n")
    after = os.fstat(2)
    assert (before.st_dev, before.st_ino) == (after.st_dev, after.st_ino)
    err = capfd.readouterr().err
    assert "kept" in err and "dropped" not in err
