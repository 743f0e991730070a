"""Tracking sequences on disk: OTB, VOT, GOT-10k, LaSOT and UAV123 layouts, plus frames-only input.

Pure numpy / OpenCV (no JAX), so data loading never touches the accelerator.

Conventions
-----------
- ``Sequence.gt`` is ``(N, 4)`` float64 ``x, y, w, h`` (top-left corner, pixels), kept
  exactly as the annotation file writes it (OTB files are 1-based; nothing is subtracted,
  as the OTB toolkit subtracts nothing).
- ``Sequence.valid`` is ``(N,)`` bool: finite box with ``w > 0`` and ``h > 0`` (and not
  flagged absent by the dataset's own labels). Invalid frames are kept, never dropped,
  so that frame ``i`` always pairs with annotation line ``i``; ``metrics`` excludes them
  from scoring.
- Frames are decoded lazily by ``Sequence.frame(i)`` to uint8 RGB ``(H, W, 3)``.
- Frame order is the sorted order of file names (natural order: digit runs compare as
  numbers, which equals plain sorted order for zero-padded names such as ``0001.jpg``).
- When frame count and annotation count differ, the shorter length is used and one
  ``DatasetWarning`` says so.
"""
from __future__ import annotations

import contextlib
import functools
import os
import re
import threading
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional, Protocol, Union

import cv2
import numpy as np

__all__ = [
    "DatasetError", "FrameError", "DatasetWarning", "SequenceLike", "Sequence",
    "VideoSequence", "read_frame", "parse_boxes", "load_otb", "load_vot", "load_got10k",
    "load_lasot", "load_uav123", "load_sequence", "find_sequences", "load_frames_only",
    "detect_layout", "IMAGE_EXTS", "VIDEO_EXTS", "otb_targets", "load_uav123_annotation",
    "uav123_frame_table",
    "sequence_name", "OTB_FIRST_FRAME",
]

IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_EXTS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv")
PathLike = Union[str, os.PathLike]


class DatasetError(ValueError):
    """A sequence cannot be loaded (missing folder, no frames, no annotation file)."""


class FrameError(RuntimeError):
    """One frame cannot be decoded. ``path`` names the file; the caller decides what to do
    (the tracker warns and keeps the last box)."""

    def __init__(self, path: PathLike, reason: str = "cannot decode image"):
        self.path = Path(path) if not isinstance(path, Path) else path
        self.reason = reason
        super().__init__(f"{reason}: {self.path}")


class DatasetWarning(UserWarning):
    """Recoverable oddities in a sequence (e.g. frame / annotation count mismatch)."""


class SequenceLike(Protocol):
    """What evaluators and trackers may rely on (``Sequence``, ``VideoSequence`` and
    ``synthetic.SyntheticSequence`` all provide it)."""

    name: str
    gt: np.ndarray       # (N, 4) float64 x, y, w, h
    valid: np.ndarray    # (N,) bool

    def frame(self, i: int) -> np.ndarray: ...
    def __len__(self) -> int: ...
    def __iter__(self) -> Iterator[np.ndarray]: ...
    @property
    def size(self) -> tuple[int, int]: ...


# --------------------------------------------------------------------------- decoding

def to_uint8(img: np.ndarray) -> np.ndarray:
    """Pixel values as uint8, one rule for decoded files and arrays passed to the API:
    uint16 -> ``round(v / 257)`` (65535 -> 255), bool -> 0 / 255, other integers clipped
    to [0, 255], float rounded after scaling by 255 when every finite value is in [0, 1]
    (NaN -> 0, +inf -> 255, -inf -> 0). Raises ``TypeError`` for other dtypes."""
    if img.dtype == np.uint8:
        return img
    if img.dtype.kind == "u" and img.dtype.itemsize == 2:       # either byte order
        return np.round(img.astype(np.float32) / 257.0).astype(np.uint8)
    if img.dtype == np.bool_:
        return img.astype(np.uint8) * 255
    if img.dtype.kind == "f":
        f = img.astype(np.float32)
        finite = f[np.isfinite(f)]
        if finite.size == 0 or float(finite.max()) <= 1.0:
            f = f * 255.0
        f = np.nan_to_num(f, nan=0.0, posinf=255.0, neginf=0.0)
        return np.clip(f, 0, 255).round().astype(np.uint8)
    if img.dtype.kind in "iu":
        return np.clip(img, 0, 255).astype(np.uint8)
    raise TypeError(f"unsupported image dtype {img.dtype}")


ALIGN = 64   # bytes: XLA's CPU backend takes a host array this aligned without a copy


def aligned_empty(shape, dtype=np.uint8) -> np.ndarray:
    """An uninitialised C-contiguous array whose data starts on an ``ALIGN``-byte boundary.

    ``jax.device_put`` of such an array on the CPU backend uses its memory as it is; an
    unaligned one is copied (about 0.5 ms for a 1280×720 frame on 2 CPU cores).
    """
    dtype = np.dtype(dtype)
    n = int(np.prod(shape)) * dtype.itemsize
    raw = np.empty(n + ALIGN, np.uint8)
    off = (-raw.ctypes.data) % ALIGN
    return raw[off:off + n].view(dtype).reshape(shape)


def is_aligned(a: np.ndarray) -> bool:
    """C-contiguous with its data on an ``ALIGN``-byte boundary (see ``aligned_empty``)."""
    return a.flags.c_contiguous and a.ctypes.data % ALIGN == 0


def swap_red_blue(img: np.ndarray) -> np.ndarray:
    """A contiguous, ``ALIGN``-byte aligned copy of an ``(H, W, 3)`` uint8 image with its
    first and last channels swapped (BGR <-> RGB). ``cv2.cvtColor`` does it in about 0.2 ms
    for a 1280×720 frame, where ``np.ascontiguousarray(img[:, :, ::-1])`` takes 3 to 7 ms
    on 2 CPU cores."""
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"swap_red_blue needs an (H, W, 3) image, got shape {img.shape}")
    out = aligned_empty(img.shape, img.dtype)
    cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_BGR2RGB, dst=out)
    return out


def _to_rgb8(img: np.ndarray) -> np.ndarray:
    """OpenCV's unchanged decode (gray / BGR / BGRA, 8 or 16 bit or float) -> uint8 RGB."""
    img = to_uint8(img)
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    c = img.shape[2]
    if c == 1:
        return np.repeat(img, 3, axis=2)
    if c == 2:  # gray + alpha
        return np.repeat(img[:, :, :1], 3, axis=2)
    if c == 4:  # BGRA: drop alpha
        return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_BGRA2RGB)
    return swap_red_blue(img)


class _Shared:
    """A process-wide setting that nested and concurrent blocks share: ``on()`` at the
    first block's entry (it returns what ``off`` needs to undo it), ``off(saved)`` at the
    last one's exit."""

    def __init__(self, on, off):
        self.on, self.off = on, off
        self.lock, self.depth, self.saved = threading.Lock(), 0, None

    @contextlib.contextmanager
    def __call__(self):
        with self.lock:
            if self.depth == 0:
                self.saved = self.on()
            self.depth += 1
        try:
            yield
        finally:
            with self.lock:
                self.depth -= 1
                if self.depth == 0:
                    self.off(self.saved)
                    self.saved = None


def _opencv_silent():
    log = cv2.utils.logging
    level = log.getLogLevel()
    log.setLogLevel(log.LOG_LEVEL_SILENT)
    return level


_OPENCV_QUIET = _Shared(_opencv_silent, lambda level: cv2.utils.logging.setLogLevel(level))


def quiet_opencv():
    """OpenCV's own log lines off (its ``[ERROR:...]`` lines for a file it cannot decode):
    the caller reports the failure itself, in one line. The level is process-wide: nested
    and concurrent blocks (frames decoded in threads) share one silence, and the level
    before the first is restored after the last."""
    return _OPENCV_QUIET()


def _fd2_to_null():
    import sys
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):   # no fd 2 (an embedding host): as it is
        return None
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 2)
    finally:
        os.close(null)
    return saved


def _fd2_back(saved):
    if saved is not None:
        os.dup2(saved, 2)
        os.close(saved)


# File descriptor 2 sent to the null device for the block: what C code prints there
# (FFmpeg's and OpenCV's AVI reader's complaints about a file that is not a video, which no
# log level silences), since the caller reports the failure itself, in one line. Nested and
# concurrent blocks share one redirection.
_quiet_fd2 = _Shared(_fd2_to_null, _fd2_back)


def read_frame(path: PathLike) -> np.ndarray:
    """Decode one image file to uint8 RGB ``(H, W, 3)``.

    Grayscale is replicated to 3 channels, alpha dropped, 16-bit scaled to 8-bit
    (``round(v / 257)``). Raises ``FrameError(path)`` for a missing, empty, undecodable or
    truncated (JPEG without end-of-image marker) file.
    """
    path = Path(path)
    try:
        data = np.fromfile(str(path), dtype=np.uint8)  # also handles non-ASCII paths
    except OSError as e:
        raise FrameError(path, f"cannot read frame ({e.strerror or e})") from None
    if data.size == 0:
        raise FrameError(path, "empty frame file")
    buf = data.tobytes()
    if buf[:2] == b"\xff\xd8":  # a JPEG, whatever its extension
        # libjpeg fills a truncated file with grey and only prints a warning: catch it here.
        # The end-of-image marker must follow the last start-of-scan (an EXIF thumbnail
        # has its own, earlier; trailers after the image are allowed).
        sos = buf.rfind(b"\xff\xda")
        if sos < 0 or buf.find(b"\xff\xd9", sos) < 0:
            raise FrameError(path, "truncated or corrupt JPEG (no end-of-image marker after the last scan)")
    elif path.suffix.lower() in (".jpg", ".jpeg") and data.size < 4:
        raise FrameError(path, "corrupt JPEG (too short)")
    try:
        with quiet_opencv():
            img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    except cv2.error as e:          # e.g. a header claiming more pixels than OpenCV allows
        raise FrameError(path, f"cannot decode image (OpenCV: {getattr(e, 'err', '') or e})") from None
    if img is None or img.size == 0:
        raise FrameError(path, "cannot decode image")
    return _to_rgb8(img)


_NUM_RE = re.compile(r"(\d+)")


def _natural_key(p: Path):
    return [int(t) if t.isdigit() else t.lower() for t in _NUM_RE.split(p.name)]


_FRAME_NO_RE = re.compile(r"^(.*?)(\d+)$")


def _list_images(d: Path, warn: bool = True) -> list[Path]:
    """The images of folder ``d`` in natural order. Where most are named PREFIX + number
    (``0001.jpg``, ``img000001.jpg``), an image outside that numbering (a thumbnail, a
    ``0002_copy.jpg``) is no frame: it is left out, with one warning naming it."""
    if not d.is_dir():
        return []
    files = sorted((p for p in d.iterdir()
                    if p.suffix.lower() in IMAGE_EXTS and not p.name.startswith(".") and p.is_file()),
                   key=_natural_key)
    found = [_FRAME_NO_RE.match(p.stem) for p in files]
    prefixes = [m.group(1) for m in found if m]
    if not prefixes:
        return files
    prefix = max(set(prefixes), key=prefixes.count)
    frames = [p for p, m in zip(files, found) if m and m.group(1) == prefix]
    if len(frames) == len(files) or 2 * len(frames) <= len(files):   # no numbering most follow
        return files
    if warn:
        kept = set(frames)
        strays = [p.name for p in files if p not in kept]
        more = f" and {len(strays) - 3} more" if len(strays) > 3 else ""
        warnings.warn(f"{d}: {len(strays)} image(s) outside the frames' numbering left out: "
                      f"{', '.join(strays[:3])}{more}", DatasetWarning, stacklevel=3)
    return frames


def _frame_numbers(frames) -> Optional[np.ndarray]:
    """Each frame's number counted from the first (0, 1, 2 ...), from names PREFIX + number;
    None where they are not all so named, or not strictly increasing."""
    found = [_FRAME_NO_RE.match(Path(p).stem) for p in frames]
    if not frames or not all(found) or len({m.group(1) for m in found}) != 1:
        return None
    nums = np.array([int(m.group(2)) for m in found], dtype=np.int64)
    if np.any(np.diff(nums) <= 0):
        return None
    return nums - nums[0]


def _frame_span(frames) -> int:
    """How many frames the numbering spans, missing ones included (``len`` without one)."""
    rows = _frame_numbers(frames)
    return int(rows[-1]) + 1 if rows is not None else len(frames)


# --------------------------------------------------------------------------- annotations

_SPLIT_RE = re.compile(r"[,;\s]+")


def mask_box(line: str) -> np.ndarray:
    """A VOT2020+ mask line, ``m<x0>,<y0>,<w>,<h>,<RLE>`` (the toolkit's
    ``vot/region/io.py``: a ``w`` x ``h`` region at ``x0, y0``, run lengths alternating 0s
    and 1s, 0s first, row by row) -> ``(4,)`` the bounding box of its pixels, ``x, y, w, h``
    with ``w, h`` the pixel extent (a one-pixel object is 1 x 1); NaN for an empty mask or
    a line that is not one."""
    try:
        vals = [int(float(t)) for t in _SPLIT_RE.split(line.strip()[1:]) if t]
    except ValueError:
        return np.full(4, np.nan)
    if len(vals) < 4 or vals[2] <= 0 or vals[3] <= 0 or min(vals[4:], default=0) < 0:
        return np.full(4, np.nan)
    x0, y0, w, h = vals[:4]
    runs = np.asarray(vals[4:], np.int64)
    if runs.size == 0 or runs.sum() > w * h:
        return np.full(4, np.nan)
    flat = np.repeat(np.arange(runs.size) % 2 == 1, runs)      # the odd runs are 1s
    flat = np.pad(flat, (0, w * h - flat.size))
    rows, cols = np.nonzero(flat.reshape(h, w))
    if rows.size == 0:
        return np.full(4, np.nan)
    return np.array([x0 + cols.min(), y0 + rows.min(), cols.max() - cols.min() + 1,
                     rows.max() - rows.min() + 1], np.float64)


def _parse_line(line: str) -> np.ndarray:
    """One annotation line -> ``(4,)`` x, y, w, h (NaN row when unusable)."""
    if line.lstrip().startswith("m"):                 # a VOT2020+ mask
        return mask_box(line.lstrip())
    toks = [t for t in _SPLIT_RE.split(line.strip()) if t]
    try:
        vals = np.array([float(t) for t in toks], dtype=np.float64)
    except ValueError:
        return np.full(4, np.nan)
    if vals.size == 4:
        return vals
    if vals.size >= 6 and vals.size % 2 == 0:
        # Polygon (VOT corners): axis-aligned bounding box, as SPEC/README ask.
        xs, ys = vals[0::2], vals[1::2]
        x0, y0 = xs.min(), ys.min()
        return np.array([x0, y0, xs.max() - x0, ys.max() - y0])
    return np.full(4, np.nan)


def parse_boxes(path: PathLike) -> np.ndarray:
    """Read an annotation file -> ``(M, 4)`` float64 ``x, y, w, h`` (pixels, as written).

    Separators may be commas, tabs, semicolons or whitespace (mixed too). 8-value (or any
    even count >= 6) polygon lines become their axis-aligned bounding box, and VOT2020+
    mask lines (``m...``) the bounding box of their pixels (``mask_box``). Blank lines at
    the end are ignored; any other unusable line (blank, NaN, non-numeric, wrong count)
    becomes a NaN row so that line ``i`` stays frame ``i``. A file with no line of numbers
    at all (not an annotation file) is a ``DatasetError``.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise DatasetError(f"cannot read annotation file {path}: {e.strerror or e}") from None
    lines = text.lstrip("\ufeff").splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        return np.zeros((0, 4), dtype=np.float64)
    boxes = np.stack([_parse_line(ln) for ln in lines]).astype(np.float64)
    if np.isnan(boxes).all() and not any(_numeric(ln) for ln in lines):
        first = next((ln for ln in lines if ln.strip()), "")
        raise DatasetError(f"annotation file {path} has no line of numbers (its first line reads "
                           f"{first.strip()[:40]!r}; expected x,y,w,h or polygon corners)")
    first = _line_problem(lines[0]) if np.isnan(boxes[0]).any() else None
    if first and np.isnan(boxes).all() and all(_line_problem(ln) for ln in lines):
        raise DatasetError(f"annotation file {path}: no line is a box (line 1: {first}; "
                           "expected x,y,w,h or polygon corners)")   # numbers, in no box's shape
    if first:                         # a header, or a broken first line: frame 1 gets no box
        warnings.warn(f"{path.parent.name}/{path.name} line 1 is {first} ({lines[0].strip()[:40]!r}): "
                      "frame 1 has no box (line i is frame i; a header line shifts every box)",
                      DatasetWarning, stacklevel=2)
    odd = [(k + 1, why, ln) for k, ln in enumerate(lines[1:], 1)
           if np.isnan(boxes[k]).any() and (why := _line_problem(ln)) not in (None, "blank")]
    if odd:                           # blank and NaN lines are how datasets mark an absent target
        k, why, ln = odd[0]
        more = f" and {len(odd) - 1} more" if len(odd) > 1 else ""
        warnings.warn(f"{path.parent.name}/{path.name}: {len(odd)} line(s) that are no box, read as "
                      f"frames without a target: line {k} ({why}: {ln.strip()[:40]!r}){more}",
                      DatasetWarning, stacklevel=2)
    return boxes


def _line_problem(line: str) -> Optional[str]:
    """Why an annotation line is not a box (``"blank"``, ``"not numbers"``, ``"3 values"``),
    or None for a box line: 4 numbers, polygon corners or a VOT mask (NaN values included:
    an absent target's line)."""
    if line.lstrip().startswith("m"):
        return None
    toks = [t for t in _SPLIT_RE.split(line.strip()) if t]
    if not toks:
        return "blank"
    try:
        [float(t) for t in toks]
    except ValueError:
        return "not numbers"
    n = len(toks)
    return None if n == 4 or (n >= 6 and n % 2 == 0) else f"{n} value{'s' if n != 1 else ''}"


def _numeric(line: str) -> bool:
    """Whether a line is numbers only (``NaN`` included; a VOT mask's ``m`` prefix allowed)
    and not blank."""
    line = line.strip()
    toks = [t for t in _SPLIT_RE.split(line[1:] if line.startswith("m") else line) if t]
    try:
        [float(t) for t in toks]
    except ValueError:
        return False
    return bool(toks)


def _valid_mask(gt: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.all(np.isfinite(gt), axis=1) & (gt[:, 2] > 0) & (gt[:, 3] > 0)


def _read_numbers(path: Path, n: int) -> np.ndarray:
    """Per-frame numbers of a label file (one per line, or one comma-separated line) ->
    ``(n,)`` float64; missing, unreadable or non-numeric entries are NaN."""
    vals = np.full(n, np.nan)
    if not path.is_file():
        return vals
    toks = [t for t in _SPLIT_RE.split(path.read_text(errors="replace")) if t]
    for i, t in enumerate(toks[:n]):
        try:
            vals[i] = float(t)
        except ValueError:
            pass
    return vals


def _read_flags(path: Path, n: int) -> np.ndarray:
    """Per-frame 0/1 flags (GOT-10k ``absence.label``: one per line; LaSOT
    ``full_occlusion.txt`` / ``out_of_view.txt``: one comma-separated line) -> ``(n,)`` bool.
    Missing entries count as 0 (present)."""
    vals = _read_numbers(path, n)
    return np.isfinite(vals) & (vals != 0)


# --------------------------------------------------------------------------- sequences

class _FirstFrameSize:
    """The ``size`` property of a sequence with ``frame(i)`` and a ``_size`` slot."""

    @property
    def size(self) -> tuple[int, int]:
        """``(W, H)`` of the first frame, pixels (decoded once, then cached)."""
        if self._size is None:
            h, w = self.frame(0).shape[:2]
            self._size = (int(w), int(h))
        return self._size


@dataclass
class Sequence(_FirstFrameSize):
    """One annotated image sequence; frames are decoded lazily.

    Attributes:
      name: sequence name (folder name, or annotation file stem for UAV123).
      frames: ``N`` image paths in frame order.
      gt: ``(N, 4)`` float64 ``x, y, w, h`` top-left boxes in pixels, as the file says.
      valid: ``(N,)`` bool, False where the target is absent / the box is unusable.
      layout: ``"otb"``, ``"vot"``, ``"got10k"``, ``"lasot"``, ``"uav123"`` or ``"frames"``.
      root: the folder it was loaded from.
    """

    name: str
    frames: list[Path]
    gt: np.ndarray
    valid: np.ndarray
    layout: str = ""
    root: Optional[Path] = None
    _size: Optional[tuple[int, int]] = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        self.gt = np.asarray(self.gt, dtype=np.float64).reshape(-1, 4)
        self.valid = np.asarray(self.valid, dtype=bool).reshape(-1)
        if not (len(self.frames) == len(self.gt) == len(self.valid)):
            raise ValueError(f"{self.name}: {len(self.frames)} frames, {len(self.gt)} boxes, "
                             f"{len(self.valid)} valid flags")

    def __len__(self) -> int:
        return len(self.frames)

    def frame(self, i: int) -> np.ndarray:
        """Frame ``i`` (0-based; negative counts from the end) as uint8 RGB ``(H, W, 3)``.
        Raises ``FrameError`` when the file cannot be decoded, ``IndexError`` out of range."""
        n = len(self.frames)
        if not -n <= i < n:
            raise IndexError(f"{self.name}: frame {i} out of range 0..{n - 1}")
        return read_frame(self.frames[i])

    def __iter__(self) -> Iterator[np.ndarray]:
        """Frames in order, decoded one at a time (uint8 RGB ``(H, W, 3)``)."""
        for i in range(len(self.frames)):
            yield self.frame(i)

    @property
    def init_box(self) -> np.ndarray:
        """``(4,)`` ground truth of the first frame (the tracker's initialisation)."""
        return self.gt[0].copy()


def _assemble(name: str, frames: list[Path], gt: np.ndarray, layout: str, root: Path,
              absent: Optional[np.ndarray] = None) -> Sequence:
    """Align frames and boxes (shorter length wins, one warning) and build the Sequence."""
    if not frames:
        raise DatasetError(f"no frames found for sequence {name!r} in {root}")
    if len(gt) == 0:
        raise DatasetError(f"empty annotation file for sequence {name!r} in {root}")
    # line k of the boxes is frame number first + k: a frame missing from the numbering
    # leaves its line out instead of pairing every later frame with the line before its own
    rows = _frame_numbers(frames)
    if rows is None:
        rows = np.arange(len(frames))
    span = int(rows[-1]) + 1
    n = min(span, len(gt))
    if span != len(gt):
        warnings.warn(f"{name}: {span} frames but {len(gt)} ground-truth lines; "
                      f"using the first {n}", DatasetWarning, stacklevel=3)
    if span != len(frames):
        gaps = [(Path(frames[i]).name, Path(frames[i + 1]).name)
                for i in np.flatnonzero(np.diff(rows) > 1)]
        where = ", ".join(f"between {a} and {b}" for a, b in gaps[:3]) + (" ..." if len(gaps) > 3 else "")
        warnings.warn(f"{name}: {span - len(frames)} frame(s) missing from the numbering ({where}); "
                      "each frame keeps the ground-truth line of its number, and the missing "
                      "frames' lines are left out", DatasetWarning, stacklevel=3)
    keep = rows < n
    frames, rows = [f for f, k in zip(frames, keep) if k], rows[keep]
    gt = gt[rows]
    valid = _valid_mask(gt)
    if absent is not None:
        valid &= ~absent[rows]
    return Sequence(name=name, frames=frames, gt=gt, valid=valid,
                    layout=layout, root=root)


def _require_dir(d: PathLike) -> Path:
    d = Path(d)
    if not d.exists():
        raise DatasetError(f"sequence folder does not exist: {d}")
    if not d.is_dir():
        raise DatasetError(f"not a folder: {d}")
    return d


_OTB_GT_RE = re.compile(r"groundtruth_rect(\.?\d+)?\.txt$")

# OTB sequences whose annotation starts at a later image (1-based), as the got10k toolkit's
# ``datasets/otb.py`` and the OTB benchmark's sequence table give them.
OTB_FIRST_FRAME = {"david": 300}


def _otb_annotation_files(d: Path) -> list[Path]:
    """``groundtruth_rect*.txt`` of an OTB folder, ``groundtruth_rect.txt`` first, then
    ``.1``, ``.2`` ... (two-target sequences such as Jogging and Skating2)."""
    files = [p for p in d.iterdir() if _OTB_GT_RE.match(p.name) and p.is_file()] \
        if d.is_dir() else []
    return sorted(files, key=lambda p: (p.name != "groundtruth_rect.txt", _natural_key(p)))


def otb_targets(seq_dir: PathLike) -> list[Path]:
    """The annotation files of an OTB folder that hold boxes, one per target: one for most
    sequences, two for Jogging and Skating2; Human4's empty ``groundtruth_rect.1.txt`` is
    left out, as the got10k toolkit does."""
    files = _otb_annotation_files(Path(seq_dir))
    return [p for p in files if _holds_lines(p)]


def _holds_lines(p: Path) -> bool:
    """Whether an annotation file has a non-blank line (what ``parse_boxes`` turns into rows;
    read, not parsed: the loader parses the one it loads, and reports a bad one for that
    sequence alone). An unreadable file is kept, for its loader to report."""
    try:
        return bool(p.read_text(encoding="utf-8", errors="replace").lstrip("\ufeff").strip())
    except OSError:
        return True


def _otb_target_name(d: Path, targets: list[Path], gt_file: Path) -> str:
    """``FOLDER.K`` for target K of a folder with several targets, else the folder's name."""
    names = [p.name for p in targets]
    return f"{d.name}.{names.index(gt_file.name) + 1}" if len(names) > 1 and gt_file.name in names \
        else d.name


def load_otb(seq_dir: PathLike, annotation: Optional[PathLike] = None) -> Sequence:
    """OTB layout: ``seq_dir/img/*.jpg`` (or ``*.png``) and ``seq_dir/groundtruth_rect.txt``,
    or one file per target (``groundtruth_rect.1.txt``, ``.2`` ...).

    Args:
      seq_dir: the sequence folder.
      annotation: which target's file; default the first that holds boxes. Where a folder
        has several targets, each is named ``FOLDER.K`` (``Jogging.1``, ``Jogging.2``: the
        got10k toolkit's names), else the folder's name.

    Images before the first annotated one are skipped for the sequences of
    ``OTB_FIRST_FRAME`` (David's 471 boxes are images 300-770).

    Returns a ``Sequence`` with ``gt`` ``(N, 4)`` x, y, w, h pixels as written (1-based).
    Raises ``DatasetError`` for a missing folder, no frames or no annotation file.
    """
    d = _require_dir(seq_dir)
    files = _otb_annotation_files(d)
    if not files:
        raise DatasetError(f"no groundtruth_rect.txt (or groundtruth_rect.1.txt) in {d}")
    targets = otb_targets(d)
    if annotation is not None:
        gt_file = Path(annotation)
        if gt_file.parent.resolve() != d.resolve() or gt_file.name not in {p.name for p in files}:
            raise DatasetError(f"{gt_file} is not an annotation file of {d}")
    else:
        gt_file = targets[0] if targets else files[0]
    name = _otb_target_name(d, targets, gt_file)
    frames = _list_images(d / "img")
    if not frames:
        raise DatasetError(f"no frames (img/*.jpg or img/*.png) in {d}")
    gt = parse_boxes(gt_file)
    first = OTB_FIRST_FRAME.get(d.name.lower(), 1) - 1
    if first and len(frames) >= first + len(gt) > len(gt):
        frames = frames[first:]
    return _assemble(name, frames, gt, "otb", d)


def _init_only(name: str, gt: np.ndarray, n_frames: int) -> np.ndarray:
    """A one-line annotation over more frames (an init-only test split, such as GOT-10k's
    without its label files) keeps every frame: the rest are NaN (invalid), warned."""
    if len(gt) == 1 and n_frames > 1:
        warnings.warn(f"{name}: init-only annotation (1 line, {n_frames} frames); "
                      "frames after the first are unannotated (invalid)", DatasetWarning,
                      stacklevel=3)
        gt = np.concatenate([gt, np.full((n_frames - 1, 4), np.nan)])
    return gt


def load_vot(seq_dir: PathLike) -> Sequence:
    """VOT layout: ``seq_dir/*.jpg`` (or ``seq_dir/color/*.jpg``) and ``groundtruth.txt``
    with 8-value polygons (-> axis-aligned bounding box of the 4 corners, pixels) or
    4-value ``x, y, w, h`` rectangles. A one-line ``groundtruth.txt`` with more frames is
    an init-only annotation (as ``load_got10k``): every frame is kept.
    """
    d = _require_dir(seq_dir)
    gt_file = d / "groundtruth.txt"
    if not gt_file.is_file():
        raise DatasetError(f"no groundtruth.txt in {d}")
    frames = _list_images(d) or _list_images(d / "color") or _vot_channel_frames(d)
    if not frames:
        raise DatasetError(f"no frames (*.jpg, color/*.jpg or a channel of its sequence file) in {d}")
    gt = _init_only(d.name, parse_boxes(gt_file), _frame_span(frames))
    return _assemble(d.name, frames, gt, "vot", d)


def _vot_channel_frames(d: Path) -> list[Path]:
    """The frames of the channel a VOT ``sequence`` metadata file names
    (``channels.color=rgb/%08d.jpg``; the colour channel first, then infrared, then any),
    as the VOT toolkit reads them; ``[]`` without one."""
    meta = d / "sequence"
    if not meta.is_file():
        return []
    try:
        lines = meta.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return []
    channels = {}
    for ln in lines:
        key, _, value = ln.partition("=")
        if key.strip().startswith("channels.") and value.strip():
            channels[key.strip()[len("channels."):]] = value.strip()
    for name in ["color", "ir"] + sorted(set(channels) - {"color", "ir", "depth"}):
        if name in channels:
            frames = _list_images(d / Path(channels[name]).parent)
            if frames:
                return frames
    return []


def load_got10k(seq_dir: PathLike) -> Sequence:
    """GOT-10k layout: ``seq_dir/*.jpg`` and comma-separated ``groundtruth.txt`` (x, y, w, h);
    optional ``absence.label`` (one 0/1 per frame, 1 = absent -> invalid).

    A one-line ``groundtruth.txt`` with more frames (the test split's init-only
    annotation) keeps every frame; frames after the first are invalid (warned).
    """
    d = _require_dir(seq_dir)
    gt_file = d / "groundtruth.txt"
    if not gt_file.is_file():
        raise DatasetError(f"no groundtruth.txt in {d}")
    frames = _list_images(d)
    if not frames:
        raise DatasetError(f"no frames (*.jpg) in {d}")
    gt = _init_only(d.name, parse_boxes(gt_file), _frame_span(frames))
    absent = _read_flags(d / "absence.label", len(gt))
    cover = _read_numbers(d / "cover.label", len(gt))
    absent |= cover == 0        # cover 0: not visible (got10k scores cover > 0 only)
    return _assemble(d.name, frames, gt, "got10k", d, absent=absent)


def load_lasot(seq_dir: PathLike) -> Sequence:
    """LaSOT layout: ``seq_dir/img/*.jpg`` and comma-separated ``groundtruth.txt``; optional
    ``full_occlusion.txt`` / ``out_of_view.txt`` (comma-separated 0/1 per frame, 1 ->
    invalid)."""
    d = _require_dir(seq_dir)
    gt_file = d / "groundtruth.txt"
    if not gt_file.is_file():
        raise DatasetError(f"no groundtruth.txt in {d}")
    frames = _list_images(d / "img")
    if not frames:
        raise DatasetError(f"no frames (img/*.jpg) in {d}")
    gt = parse_boxes(gt_file)
    absent = (_read_flags(d / "full_occlusion.txt", len(gt))
              | _read_flags(d / "out_of_view.txt", len(gt)))
    return _assemble(d.name, frames, gt, "lasot", d, absent=absent)


def load_uav123(frames_dir: PathLike, anno_file: PathLike, start: int = 1,
                end: Optional[int] = None, name: Optional[str] = None) -> Sequence:
    """UAV123 layout: frames in ``frames_dir`` (``000001.jpg`` ...) and an annotation file
    kept elsewhere (``anno/UAV123/NAME.txt``); ``NaN,NaN,NaN,NaN`` rows mark an absent
    target -> invalid.

    Args:
      frames_dir: folder with the frames.
      anno_file: the annotation file, one ``x,y,w,h`` line per frame of the range.
      start, end: 1-based inclusive frame range inside ``frames_dir`` (UAV123 sub-sequences
        such as ``bird1_2`` share one frame folder); ``end=None`` means the last frame.
      name: sequence name; defaults to the annotation file's stem.
    """
    d = _require_dir(frames_dir)
    anno = Path(anno_file)
    if not anno.is_file():
        raise DatasetError(f"no annotation file {anno}")
    frames = _list_images(d)
    if not frames:
        raise DatasetError(f"no frames (*.jpg) in {d}")
    if start > len(frames):
        raise DatasetError(f"{name or anno.stem}: its frames start at {start}, but {d} has "
                           f"{len(frames)}")
    frames = frames[max(start, 1) - 1:end]
    return _assemble(name or anno.stem, frames, parse_boxes(anno), "uav123", d)


_UAV_SUB_RE = re.compile(r"^(.+)_(\d+)$")


def _uav123_frames_dir(anno: Path) -> Optional[Path]:
    """The frame folder of a UAV123 annotation file ``ROOT/anno/VERSION/NAME.txt``:
    ``ROOT/data_seq/VERSION/NAME`` (or ``ROOT/data_seq/UAV123/NAME``, where UAV20L's
    frames live), else the folder a sub-sequence ``NAME_K`` shares (``bird1`` for
    ``bird1_2``), else None."""
    if anno.suffix.lower() != ".txt" or anno.parent.parent.name.lower() != "anno":
        return None
    root, version = anno.parent.parent.parent, anno.parent.name
    sub_name = _UAV_SUB_RE.match(anno.stem)
    for name in (anno.stem, sub_name.group(1) if sub_name else None):
        for v in dict.fromkeys((version, "UAV123")):
            d = root / "data_seq" / v / name if name else None
            if d is not None and d.is_dir():
                return d
    return None


UAV123_TABLE = Path(__file__).resolve().parent / "assets" / "uav123_frames.json"


@functools.lru_cache(maxsize=None)
def uav123_frame_table() -> dict:
    """The UAV123 benchmark's frame table: ``{"UAV123": {name: (folder, start, end)},
    "UAV20L": ...}``, 1-based inclusive frame ranges inside ``data_seq/UAV123/folder``
    (the got10k toolkit's ``uav123.json``, MIT; ``rdt_jax/LICENSES/NOTICE``)."""
    import json
    raw = json.loads(UAV123_TABLE.read_text())
    return {v: {k: (e[0], int(e[1]), int(e[2])) for k, e in t.items()} for v, t in raw.items()}


def load_uav123_annotation(anno_file: PathLike) -> Sequence:
    """One sequence of a UAV123 root (``anno/UAV123/NAME.txt`` beside
    ``data_seq/UAV123/NAME/``), as ``find_sequences`` lists them. A sequence of the
    benchmark's table (``uav123_frame_table``: UAV123 and UAV20L) reads its frame range
    from it, so a sub-sequence that shares its frame folder with others (``bird1_2``, frames
    775-1477 of ``bird1/``) starts where it should; one outside the table takes its whole
    folder, and a sub-sequence outside it is refused with a message naming
    ``load_uav123(frames_dir, anno_file, start, end)``, which takes the range."""
    anno = Path(anno_file)
    d = _uav123_frames_dir(anno)
    if d is None:
        raise DatasetError(f"no frame folder data_seq/{anno.parent.name}/{anno.stem} for {anno}")
    entry = uav123_frame_table().get(anno.parent.name.upper(), {}).get(anno.stem)
    if entry is not None and entry[0] == d.name:
        return load_uav123(d, anno, entry[1], entry[2])
    if d.name != anno.stem:
        raise DatasetError(f"{anno.stem}: a UAV123 sub-sequence of {d} outside the benchmark's "
                           "frame table, whose frame range the folders do not give; load it "
                           "with datasets.load_uav123(frames_dir, anno_file, start, end)")
    return load_uav123(d, anno)


# --------------------------------------------------------------------------- detection

def detect_layout(d: PathLike) -> Optional[str]:
    """Layout name of folder ``d`` (``otb``, ``lasot``, ``got10k``, ``vot``) or None; an OTB
    folder's annotation file (``Jogging/groundtruth_rect.2.txt``: one target) is ``otb``, a
    UAV123 root's (``anno/UAV123/bike1.txt``) ``uav123``."""
    d = Path(d)
    if d.is_file():     # one target's annotation file of an OTB folder, or a UAV123 one
        if _OTB_GT_RE.match(d.name) and detect_layout(d.parent) == "otb":
            return "otb"
        return "uav123" if _uav123_frames_dir(d) is not None else None
    if not d.is_dir():
        return None
    has_img = (d / "img").is_dir()
    if has_img and _otb_annotation_files(d):
        return "otb"
    if not (d / "groundtruth.txt").is_file():
        return None
    if has_img:
        return "lasot"
    if any((d / f).exists() for f in ("absence.label", "cover.label", "meta_info.ini")):
        return "got10k"
    if (d / "color").is_dir() or _list_images(d, warn=False) or _vot_channel_frames(d):
        return "vot"
    return None


_LOADERS = {"otb": load_otb, "vot": load_vot, "got10k": load_got10k, "lasot": load_lasot}


def load_sequence(path: PathLike) -> Sequence:
    """Load one annotated sequence folder, detecting its layout (OTB: ``img/`` +
    ``groundtruth_rect.txt``; LaSOT: ``img/`` + ``groundtruth.txt``; GOT-10k: frames +
    ``groundtruth.txt`` + ``absence.label``/``meta_info.ini``; VOT: frames or ``color/`` +
    ``groundtruth.txt``). ``path`` may also be one target's annotation file of an OTB
    folder (``Jogging/groundtruth_rect.2.txt``), as ``find_sequences`` lists two-target
    folders, or an annotation file of a UAV123 root (``anno/UAV123/bike1.txt``,
    ``load_uav123_annotation``); ``load_uav123`` takes any frame range.
    Raises ``DatasetError`` when the folder is missing or matches no layout."""
    d = Path(path)
    if not d.exists():
        raise DatasetError(f"sequence path does not exist: {d}")
    if d.is_file() and detect_layout(d) == "otb":
        return load_otb(d.parent, annotation=d)
    if d.is_file() and detect_layout(d) == "uav123":
        return load_uav123_annotation(d)
    if d.is_file():
        raise DatasetError(f"{d} is a file, not a sequence folder "
                           "(use load_frames_only for a video without ground truth)")
    layout = detect_layout(d)
    if layout is None:
        raise DatasetError(f"no known sequence layout in {d} (expected img/ + "
                           "groundtruth_rect.txt, or frames + groundtruth.txt)")
    return _LOADERS[layout](d)


def find_sequences(root: PathLike) -> list[Path]:
    """Every sequence folder under ``root`` (``root`` itself if it is one), sorted by folder
    name (ties by full path). Hidden folders are skipped; sequence folders are not searched
    further. An OTB folder with two targets (Jogging, Skating2) is listed as its two
    annotation files, each a sequence for ``load_sequence``; so is every annotation file of
    a UAV123 root's ``anno/UAV123`` (beside ``data_seq/``; ``ROOT/anno/UAV20L`` lists
    that benchmark). Raises ``DatasetError`` if ``root`` does not exist."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"dataset root does not exist or is not a folder: {root}")

    def targets(p: Path, layout: str) -> list[tuple[str, Path]]:
        """``(sequence_name, path)`` of each sequence of folder ``p``."""
        files = otb_targets(p) if layout == "otb" else []
        if len(files) > 1:
            return [(f"{p.name}.{k}", f) for k, f in enumerate(files, 1)]
        return [(p.name, p)]

    layout = detect_layout(root)
    if layout:
        return [p for _, p in targets(root, layout)]
    found: list[tuple[str, Path]] = []
    seen: set[str] = set()
    uav = []
    if (root / "anno").is_dir() and (root / "data_seq").is_dir():       # a UAV123 root
        # its UAV123 benchmark (anno/UAV123); UAV20L and others by their own folder
        uav = [root / "anno" / "UAV123"] if (root / "anno" / "UAV123").is_dir() else \
            sorted(v for v in (root / "anno").iterdir() if v.is_dir())
        for name in ("anno", "data_seq"):
            seen.add(os.path.realpath(root / name))
    elif root.parent.name.lower() == "anno" and (root.parent.parent / "data_seq").is_dir():
        uav = [root]                                       # ROOT/anno/UAV20L
    found += [(p.stem, p) for v in uav for p in sorted(v.glob("*.txt"), key=_natural_key)
              if _uav123_frames_dir(p)]
    for cur, dirs, _files in os.walk(root, followlinks=True):
        real = os.path.realpath(cur)
        if real in seen:  # symlink loop
            dirs[:] = []
            continue
        seen.add(real)
        keep = []
        for name in sorted(dirs):
            if name.startswith("."):
                continue
            p = Path(cur) / name
            layout = detect_layout(p)
            if layout:
                found.extend(targets(p, layout))
            else:
                keep.append(name)
        dirs[:] = keep
    return [p for _, p in sorted(found, key=lambda np_: (np_[0], str(np_[1])))]


def sequence_name(path: PathLike) -> str:
    """The name ``load_sequence(path)`` gives its sequence, without reading its frames: the
    folder's, ``FOLDER.K`` for target K of a two-target OTB folder, a UAV123 annotation
    file's stem."""
    p = Path(path)
    if p.is_file() and detect_layout(p) == "otb":
        return _otb_target_name(p.parent, otb_targets(p.parent), p)
    if p.is_file():
        return p.stem
    targets = otb_targets(p) if detect_layout(p) == "otb" else []
    return _otb_target_name(p, targets, targets[0]) if targets else p.name


# --------------------------------------------------------------------------- frames only

@dataclass
class VideoSequence(_FirstFrameSize):
    """Frames of a video file, decoded lazily and in order with ``cv2.VideoCapture``; no
    ground truth (``gt`` all NaN, ``valid`` all False).

    ``len`` comes from the container's frame count (counted by decoding when the container
    has none); iteration reads until the stream really ends. Random access is exact: a
    backward jump reopens the file and skips forward.
    """

    path: Path
    name: str = ""

    def __post_init__(self):
        self.path = Path(self.path)
        self.name = self.name or self.path.stem
        self._cap = None
        self._next = 0            # index of the frame the next read() returns
        self._last: Optional[tuple[int, np.ndarray]] = None
        self._len: Optional[int] = None
        self._size: Optional[tuple[int, int]] = None
        with quiet_opencv(), _quiet_fd2():    # the decoders' own lines for a file they refuse
            cap = cv2.VideoCapture(str(self.path))
            ok = cap.isOpened()
            first = cap.read()[0] if ok else False
            cap.release()
        if not ok:
            raise DatasetError(f"cannot open video {self.path}")
        if not first:
            raise DatasetError(f"no decodable frames in video {self.path}")

    def _open(self):
        if self._cap is not None:
            self._cap.release()
        self._cap = cv2.VideoCapture(str(self.path))
        self._next = 0

    def __len__(self) -> int:
        if self._len is None:
            cap = cv2.VideoCapture(str(self.path))
            n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
            if n <= 0:
                n = 0
                while cap.grab():
                    n += 1
            cap.release()
            self._len = n
        return self._len

    @property
    def gt(self) -> np.ndarray:
        """``(N, 4)`` all NaN: a video has no ground truth."""
        return np.full((len(self), 4), np.nan)

    @property
    def valid(self) -> np.ndarray:
        """``(N,)`` all False."""
        return np.zeros(len(self), dtype=bool)

    def frame(self, i: int) -> np.ndarray:
        """Frame ``i`` (0-based) as uint8 RGB ``(H, W, 3)``; ``IndexError`` past the end."""
        if i < 0:
            i += len(self)
        if i < 0:
            raise IndexError(f"{self.name}: frame index out of range")
        if self._last is not None and self._last[0] == i:
            return self._last[1].copy()
        if self._cap is None or i < self._next:
            self._open()
        while self._next < i:
            if not self._cap.grab():
                raise IndexError(f"{self.name}: frame {i} past the end of {self.path}")
            self._next += 1
        ok, img = self._cap.read()
        if not ok or img is None:
            raise IndexError(f"{self.name}: frame {i} past the end of {self.path}")
        self._next += 1
        rgb = _to_rgb8(img)
        self._last = (i, rgb)
        return rgb.copy()

    def __iter__(self) -> Iterator[np.ndarray]:
        """Every decodable frame in order (uint8 RGB ``(H, W, 3)``)."""
        cap = cv2.VideoCapture(str(self.path))
        try:
            while True:
                ok, img = cap.read()
                if not ok or img is None:
                    break
                yield _to_rgb8(img)
        finally:
            cap.release()

    def close(self) -> None:
        """Release the decoder (reopened on the next ``frame`` call)."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self._last = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown
            pass


def load_frames_only(source: PathLike) -> Union[Sequence, VideoSequence]:
    """Frames without ground truth: an image folder (or one with ``img/`` / ``color/``
    inside) -> ``Sequence`` with ``gt`` all NaN and ``valid`` all False; a video file ->
    ``VideoSequence`` (lazy, in order). The caller supplies the initial box.
    Raises ``DatasetError`` for a missing path or a folder without images."""
    p = Path(source)
    if not p.exists():
        raise DatasetError(f"path does not exist: {p}")
    if p.is_file():
        if p.suffix.lower() in IMAGE_EXTS:
            raise DatasetError(f"{p} is a single image; pass its folder")
        return VideoSequence(p)
    frames = _list_images(p) or _list_images(p / "img") or _list_images(p / "color")
    if not frames:
        raise DatasetError(f"no image frames in {p}")
    n = len(frames)
    return Sequence(name=p.name, frames=frames, gt=np.full((n, 4), np.nan),
                    valid=np.zeros(n, dtype=bool), layout="frames", root=p)
