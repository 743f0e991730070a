"""Command line: ``rdt track``, ``rdt eval``, ``rdt demo``.

Every error is one line on stderr and exit code 2 (no traceback); Ctrl-C exits 130
after keeping what was finished.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import sys
import time
import warnings
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Callable, List, Optional

from rdt_jax import interrupts
from rdt_jax.config import ADMIT_FROM, SCALE_FROM

# FFmpeg (inside OpenCV) writes its own diagnostics to fd 2, such as "moov atom not found"
# before the one error line for a broken video; the command's errors say what failed.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

DEMO_CLIP = Path(__file__).resolve().parent / "assets" / "demo" / "Crossing"


class CLIError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one ``rdt: error:`` line and exit code 2
    (argparse prints the whole usage block), as every other error of the command."""

    def error(self, message):
        sys.stderr.write(f"rdt: error: {message} (see {self.prog} --help)\n")
        raise SystemExit(2)


def _parse_init(text: str):
    """``--init [F[-L]:]x,y,w,h`` -> ``(start, end, box)``: the index of the first frame
    (F - 1: frame numbers count from 1, as the video's labels, the boxes file's lines and
    OTB's image names do), the index of the last frame tracked (L - 1, or None: to the end),
    and the box on frame F."""
    start, end = 1, None
    if ":" in text:
        head, text = text.split(":", 1)
        m = re.fullmatch(r"\s*([+-]?\d+)\s*(?:-\s*([+-]?\d+)\s*)?", head)
        if m is None:
            raise CLIError(f"--init F:x,y,w,h (or F-L:x,y,w,h) takes a frame number F (1 = the first "
                           f"frame), got {head!r}")
        start = int(m.group(1))
        end = None if m.group(2) is None else int(m.group(2))
        if start < 1:
            raise CLIError(f"--init F:x,y,w,h: frame numbers count from 1 (the first frame), got {start}")
        if end is not None and end < start:
            raise CLIError(f"--init F-L:x,y,w,h: the last frame L comes at or after F, got {head!r}")
    return start - 1, None if end is None else end - 1, _parse_box(text)


def _parse_box(text: str):
    try:
        vals = [float(v) for v in text.replace(" ", "").split(",")]
    except ValueError:
        raise CLIError(f"--init must be x,y,w,h numbers, got {text!r}") from None
    if len(vals) != 4:
        raise CLIError(f"--init must be 4 numbers x,y,w,h, got {len(vals)}")
    return vals


# TrackerConfig fields a command line may override (``add_config_args``)
CONFIG_ARGS = ("interval", "pool_size", "scale_lr", "scale_penalty", "scale_from", "admit_from",
               "template_mix")
POOL_ARGS = ("interval", "pool_size", "scale_from", "admit_from", "template_mix")   # no effect on single


def add_config_args(p: argparse.ArgumentParser) -> None:
    """``--interval``, ``--pool-size``, ... : one flag per ``CONFIG_ARGS`` field, default None
    (the config's own value); ``config_overrides`` collects them."""
    p.add_argument("--interval", type=int, default=None, help="template update interval K (frames)")
    p.add_argument("--pool-size", type=int, default=None, help="templates in the pool (N)")
    p.add_argument("--scale-lr", type=float, default=None, help="scale damping (1 = paper)")
    p.add_argument("--scale-penalty", type=float, default=None, help="peak penalty for non-unit scales (1 = paper)")
    p.add_argument("--scale-from", choices=SCALE_FROM, default=None,
                   help="box size from the chosen template (paper), the initial one, or their geometric mean (blend)")
    p.add_argument("--admit-from", choices=ADMIT_FROM, default=None,
                   help="cut new templates at the tracked box (paper) or at the initial template's box")
    p.add_argument("--template-mix", type=float, default=None,
                   help="mix each new template with the initial one: mix*initial + (1-mix)*new (paper: 0)")


def config_overrides(args) -> dict:
    """The ``CONFIG_ARGS`` fields set on ``args`` (an argparse namespace), for ``TrackerConfig``."""
    return {k: getattr(args, k) for k in CONFIG_ARGS if getattr(args, k, None) is not None}


def _add_tracker_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--matcher", default=None,
                   help="ncc | ycnn | xcorr | xcorr_nano | nanotrack, or an installed plug-in "
                        "(default: the best shipped one)")
    p.add_argument("--variant", default=None,
                   help="rdt | ml | rand | single | oracle (oracle uses ground truth: a diagnostic)")
    p.add_argument("--weights", default=None,
                   help="weights file (.npz) for the matcher and/or policy (default matcher: the one "
                        "the file was saved for; default variant: rdt for a file holding a policy, the --matcher default "
                        "for a shipped file, else the matcher's best one that needs no policy: single for "
                        "nanotrack and ncc, ml for the others)")
    p.add_argument("--policy-weights", default=None,
                   help="policy weights (.npz); default: the shipped policy of the matcher")
    add_config_args(p)
    p.add_argument("--seed", type=int, default=0,
                   help="PRNG seed: random init of unshipped networks, the template draws of rand (default 0)")


def _make_tracker(args, worker: bool = False):
    _check_backend()     # here, not at start: a bad input is reported without importing JAX
    from rdt_jax.api import Tracker
    over = config_overrides(args)
    pw = getattr(args, "policy_weights", None)
    if pw and args.variant not in (None, "rdt") and not worker:
        warnings.warn(f"--policy-weights {pw} is read by variant rdt only; "
                      f"--variant {args.variant} ignores it")
    if args.weights:     # the file's matcher; api.default_variant(..., shipped=False)
        trk = Tracker.from_weights(args.weights, matcher=args.matcher, variant=args.variant,
                                   seed=args.seed, policy_weights=pw, **over)
    else:
        trk = Tracker.from_pretrained(matcher=args.matcher, variant=args.variant, seed=args.seed,
                                      policy_weights=pw, **over)
    unused = [k for k in POOL_ARGS if k in over]
    if trk.config.variant == "single" and unused and not worker:
        flags = ", ".join("--" + k.replace("_", "-") for k in unused)
        warnings.warn(f"variant single tracks with the initial template alone (a pool of one): "
                      f"{flags} change nothing; give --variant ml or rdt to use a pool")
    return trk


def _warn_other_tracker(this: Path, trk, key: str, default_name: bool) -> None:
    """Warn before ``rdt eval`` replaces the results of another tracker (another matcher,
    variant, setting, seed, weights or revision: another fingerprint) kept under the same
    ``--output-dir/--name``, naming what differs. Every protocol's summary of the other
    tracker goes (``summary_tre.json`` beside a new ``summary.json`` would describe another
    tracker), and so do its boxes files. ``this``: the summary this run writes."""
    def read(f):
        try:
            old = json.loads(f.read_text())
        except (OSError, ValueError):
            return None
        return old if isinstance(old, dict) and old.get("fingerprint") not in (None, key) else None
    outdir = this.parent
    files = [this] + [f for f in sorted(outdir.glob("summary*.json")) if f != this]
    stale = {f: old for f in files if (old := read(f)) is not None}
    if not stale:
        return
    old = next(iter(stale.values()))          # this protocol's, where it is one of them
    now = {"matcher": trk.matcher.name, "variant": trk.config.variant, "seed": trk.seed,
           "weights": trk.weights_note}
    diff = [f"{k} {old[k]} -> {v}" for k, v in now.items() if k in old and old[k] != v]
    was, cfg = old.get("config") or {}, json.loads(json.dumps(trk.config.to_dict()))   # as stored
    diff += [f"{k} {was[k]} -> {cfg[k]}" for k in cfg
             if k in was and was[k] != cfg[k] and k not in now]
    what = "; ".join(diff) if diff else "the same settings, another revision of the code or weights"
    hint = ("--name N keeps both (the default name is the variant)" if default_name
            else "another --name keeps both")
    gone = [f.name for f in stale if f != this]
    also = f" ({', '.join(gone)} too)" if gone else ""
    warnings.warn(f"{outdir} holds the results of another tracker ({what}); "
                  f"they are replaced{also}: {hint}")
    for f, o in stale.items():
        if f != this:
            f.unlink(missing_ok=True)
        # its boxes files go too: a run over fewer sequences (--limit) would leave them
        # beside a summary of this tracker
        for name in (o.get("sequences") or {}) if o.get("protocol", "ope") == "ope" else {}:
            b = outdir / f"{name}.txt"
            if isinstance(name, str) and Path(name).name == name and b.is_file():
                b.unlink()


def _bars_off() -> bool:
    """No progress bars when stderr is not a terminal, unless ``RDT_PROGRESS=1``."""
    return not sys.stderr.isatty() and os.environ.get("RDT_PROGRESS") != "1"


def _progress(total, desc):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="frame", leave=False, disable=_bars_off())


def _all_frames(src: Path):
    """``load_sequence(src)``, keeping the frames past the end of a short ground truth
    (tracked, not scored: their boxes are invalid) where the loader's frames are the first
    of the folder's images; its warning becomes one saying so."""
    import dataclasses

    import numpy as np
    from rdt_jax import datasets
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", datasets.DatasetWarning)
        seq = datasets.load_sequence(src)
    try:
        full = datasets.load_frames_only(src)
    except datasets.DatasetError:
        full = None
    extra = 0 if full is None else len(full) - len(seq)
    if extra > 0 and list(getattr(full, "frames", []))[: len(seq)] == list(seq.frames):
        warnings.warn(f"{seq.name}: {len(full)} frames but {len(seq)} ground-truth lines; tracking all "
                      f"{len(full)}, scoring the first {len(seq)}", datasets.DatasetWarning)
        return dataclasses.replace(seq, frames=list(full.frames),
                                   gt=np.concatenate([seq.gt, np.full((extra, 4), np.nan)]),
                                   valid=np.concatenate([seq.valid, np.zeros(extra, bool)]))
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return seq


SAME_TARGET_IOU = 0.5       # a given first box this close to the ground truth's is its target


def _scored_against(seq, init):
    """``(gt, why)``: the sequence's ground truth to score against (None without one), and
    why it is not used when it is there (None otherwise). A box given with ``--init`` that
    does not overlap the first frame's ground-truth box by ``SAME_TARGET_IOU`` starts
    another object, which that ground truth does not describe."""
    import numpy as np
    from rdt_jax import metrics
    gt = getattr(seq, "gt", None)
    if gt is None or not np.any(seq.valid):
        return None, None
    if init is not None and seq.valid[0] and np.all(np.isfinite(gt[0])):
        o = float(metrics.iou(np.asarray(init, np.float64)[None], np.asarray(gt[0], np.float64)[None])[0])
        if o < SAME_TARGET_IOU:
            return None, f"--init is not the ground truth's target (IoU {o:.2f} with its first box)"
    return gt, None


def _count(n: int, noun: str) -> str:
    """``1 frame``, ``2 frames``."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _fps_text(fps: float) -> str:
    """``12.3 fps``; ``fps n/a`` when nothing was timed (a sequence of one or two frames:
    the first update, which compiles, is not counted)."""
    import math
    return f"{fps:.1f} fps" if math.isfinite(fps) else "fps n/a"


def _check_writable_folder(folder: Path, what: str) -> None:
    """Before any tracking: ``folder`` can be written, or created where its nearest
    existing ancestor can be written. Tested by writing (then removing) a file there, since
    a permission test alone passes for root where the file system refuses the file.
    Nothing is created: the writers make the folders they need."""
    import tempfile
    base = folder.absolute()
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        raise CLIError(f"cannot write {what}: {base} is a file, not a folder")
    try:
        with tempfile.NamedTemporaryFile(dir=base, prefix=".rdt-write-test-"):
            pass
    except OSError as e:
        raise CLIError(f"cannot write {what}: {e.strerror or e} in {base}") from None


# Files a sequence folder's loaders read beside its frames (datasets.load_*): annotations,
# per-frame labels, metadata. An output of ``rdt`` never takes one of these names there.
_INPUT_NAMES = re.compile(r"(groundtruth.*\.txt|.*\.label|.*\.ini|full_occlusion\.txt|"
                          r"out_of_view\.txt|nlp\.txt|sequence)$")


def _real(p) -> Path:
    """``p`` with links and ``..`` resolved (``os.path.realpath``: a link loop is no error)."""
    return Path(os.path.realpath(p))


def _reads(src: Path, seq, args) -> Callable[[Path], Optional[str]]:
    """A test of an output path: what of the run's inputs it would replace (``"the video"``,
    ``"a frame"``, ``"an annotation or label file"``, ``"the weights"``), or None. The
    sequence folder's annotation names count whether or not the file exists yet (a second
    ``groundtruth_rect.3.txt`` would become a target of the folder). Cheap for any length:
    the frames are compared by folder and name, one ``realpath`` per distinct folder."""
    from rdt_jax import datasets
    layout = datasets.detect_layout(src) if src.is_file() else None     # an annotation file
    files = {_real(src): "the annotation file" if layout else "the video"} if src.is_file() else {}
    for flag in ("weights", "policy_weights"):
        w = getattr(args, flag, None)
        if w and Path(w).exists():
            files[_real(w)] = "the weights"
    seq_dirs = {_real(d) for d in (src if src.is_dir() else None, getattr(seq, "root", None))
                if d is not None and Path(d).is_dir()}
    if layout == "otb":                  # Jogging/groundtruth_rect.2.txt: its sequence folder
        seq_dirs.add(_real(src.parent))
    frames: dict = {}
    for f in getattr(seq, "frames", None) or ():
        f = Path(f)
        frames.setdefault(f.parent, set()).add(f.name)
    frames = {_real(d): names for d, names in frames.items()}

    def what(out: Path) -> Optional[str]:
        r = _real(out)
        if r in files:
            return files[r]
        if r.name in frames.get(r.parent, ()):
            return "a frame"
        if r.parent in seq_dirs and _INPUT_NAMES.match(r.name):
            return "an annotation or label file"
        return None
    return what


def _check_oracle(args, seq, src: Path, given) -> None:
    """``--variant oracle`` steers by the sequence's ground truth: refused, before anything
    is built or printed, when there is none or ``given`` (an ``--init`` box) starts another
    object."""
    import numpy as np
    if args.variant != "oracle":
        return
    if getattr(seq, "gt", None) is None or not np.any(getattr(seq, "valid", False)):
        raise CLIError(f"variant oracle picks templates by ground truth, and {src} has none")
    other = _scored_against(seq, given)[1]     # (None for given None)
    if other:
        raise CLIError(f"variant oracle picks templates by {src}'s ground truth, and {other}")


def cmd_track(args) -> int:
    import numpy as np
    from rdt_jax import datasets, evaluation
    src = Path(args.source)
    if not src.exists():
        raise CLIError(f"no such file or folder: {src}")
    parsed = [_parse_init(b) for b in (args.init or [])]
    starts, ends, inits = [f for f, _, _ in parsed], [e for _, e, _ in parsed], [b for _, _, b in parsed]
    seq = None
    if datasets.detect_layout(src):
        seq = _all_frames(src)
    else:
        seq = datasets.load_frames_only(src)
        if not inits:
            raise CLIError(f"{src} has no ground truth: give the first box with --init x,y,w,h")
    given = list(inits)
    if not inits:
        inits, starts, ends = [evaluation.first_valid_box(seq)], [0], [None]
    from rdt_jax.boxes import check_box
    from rdt_jax.errors import InputError
    for k, (b, f) in enumerate(zip(inits, starts)):  # before any work: a bad box is the only line
        name = f"--init {k + 1}: " if len(inits) > 1 else ""
        if f >= len(seq):
            raise CLIError(f"{name}frame {f + 1} is past the last frame of {src} ({len(seq)}; frames count from 1)")
        if ends[k] is not None and ends[k] >= len(seq):
            raise CLIError(f"{name}last frame {ends[k] + 1} is past the last frame of {src} ({len(seq)}; "
                           "give F: alone to track to the end)")
        try:
            check_box(b, seq.size[::-1])
        except InputError as e:
            raise CLIError(f"{name}{e}") from None
    ends = [None if e is None or e == len(seq) - 1 else e for e in ends]   # L = the last frame: to the end
    late = any(starts) or any(e is not None for e in ends)   # a target that starts late or stops early
    out = Path(args.output)
    reads = _reads(src, seq, args)
    for flag, path in (("--output", out), ("--save-video", args.save_video)):
        if path is None:
            continue
        path = Path(path)
        if path.is_dir():
            raise CLIError(f"{flag} {path} is a folder; give a file name")
        if (what := reads(path)):
            raise CLIError(f"{flag} {path} would replace {what} this run reads; "
                           "give another file name")
        _check_writable_folder(path.parent, f"{flag} {path}")
    if args.save_video and _real(args.save_video) == _real(out):
        raise CLIError(f"--save-video and --output are the same file ({out})")
    if args.save_video and Path(args.save_video).suffix.lower() != ".mp4":
        raise CLIError(f"--save-video writes an .mp4 file; got {args.save_video}")
    many = len(inits) > 1 or late
    if many and args.variant == "oracle":
        raise CLIError("variant oracle reads one target's ground truth: give one --init, from frame 1 to the end")
    _check_oracle(args, seq, src, given[0] if given else None)
    trk = _make_tracker(args)
    print(f"rdt: {trk.description}", file=sys.stderr)
    use_gt = trk.config.variant == "oracle"
    if many:
        from rdt_jax.api import MultiTracker
        trk = MultiTracker(tracker=trk)
    init = np.asarray(inits if many else inits[0], np.float64)
    bar = _progress(len(seq) - 1, seq.name)
    try:
        if late:
            res = evaluation.run_targets(trk, seq, init, starts, on_frame=lambda i: bar.update(1), ends=ends)
        else:
            res = evaluation.run_sequence(trk, seq, init_box=init, use_gt=use_gt,
                                          on_frame=lambda i: bar.update(1))
    finally:
        bar.close()
    evaluation.write_boxes(out, res.boxes)
    s = "s" if len(inits) > 1 else ""
    if late:            # the frames each target was tracked on, as its boxes say (counted from 1)
        on = [np.flatnonzero((res.boxes[:, k, 2] > 0) & (res.boxes[:, k, 3] > 0)) for k in range(len(inits))]
        if any(e is not None for e in ends):
            spans = "frames " + ", ".join(f"{r[0] + 1}-{r[-1] + 1}" if r.size else "none" for r in on)
        else:
            spans = f"from frame{s} " + ", ".join(str(r[0] + 1) if r.size else "none" for r in on)
    targets = (f"{len(inits)} target{s}" + (f" ({spans})" if late else "") + ", ") if many else ""
    msg = f"{seq.name}: {_count(len(res.boxes), 'frame')}, {targets}{_fps_text(res.fps)} -> {out}"
    gt, why = _scored_against(seq, given[0] if given else None) if not many else (None, None)
    if gt is not None:
        from rdt_jax import metrics
        sc = metrics.evaluate_sequence(res.boxes, gt[: len(res.boxes)], seq.valid[: len(res.boxes)])
        msg += (f" (AUC {sc.auc:.3f}, P@20 {sc.precision20:.3f})" if sc.n_scored
                else " (no ground truth after the first frame to score)")
    elif why:
        msg += f" (not scored: {why})"
    print(msg)
    if args.save_video:
        from rdt_jax import visualize
        visualize.write_video(seq, res.boxes, Path(args.save_video), gt=gt, label=trk.description)
        print(f"video -> {args.save_video}")
    return 0


def machine_string() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, {platform.system()}"


_WORKER = {}


def _eval_worker_init(args) -> None:
    """A ``rdt eval --jobs`` worker process: its own tracker, built once; Ctrl-C is left to
    the parent, warnings read as the parent's, and the worker exits when the parent dies."""
    import multiprocessing
    import signal
    import threading
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    warnings.formatwarning = _warning_format
    _quiet_random_weights()
    parent = multiprocessing.parent_process()
    if parent is not None:
        def watch():
            parent.join()       # returns when the parent process is gone
            os._exit(1)
        threading.Thread(target=watch, daemon=True).start()
    _WORKER["tracker"] = _make_tracker(args, worker=True)


def _quiet_random_weights() -> None:
    from rdt_jax.errors import RandomWeightsWarning   # the "rdt: matcher=..." line says it
    warnings.filterwarnings("ignore", category=RandomWeightsWarning)


def _warning_format(message, category, *a, **k) -> str:
    return f"rdt: warning: {message}\n"


def _sequence_errors() -> tuple:
    """The errors ``rdt eval`` reports for one sequence and skips it."""
    from rdt_jax import benchmark, datasets
    from rdt_jax.errors import InputError
    return datasets.DatasetError, datasets.FrameError, InputError, benchmark.BenchmarkError


def _load_for_eval(path, show=False):
    """``load_sequence(path)``; with ``show``, the loader's warnings (frames and boxes of
    other counts, an init-only annotation) are printed, one line each, above the bar."""
    from rdt_jax import datasets
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always" if show else "ignore", datasets.DatasetWarning)
        seq = datasets.load_sequence(path)
    for w in caught:
        if issubclass(w.category, datasets.DatasetWarning):
            from tqdm import tqdm
            tqdm.write(f"rdt: warning: {w.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return seq


def _eval_worker(path, protocol, name, key, force, use_gt, output_dir):
    """One sequence in a worker: ``(SeqResult, cached, None)``, or ``(None, False, message)``
    for an error of this sequence (the parent reports it as ``rdt eval`` does)."""
    from rdt_jax import benchmark
    try:
        res, cached = benchmark.cached_run(benchmark.ResultCache(output_dir), lambda: _WORKER["tracker"],
                                           _load_for_eval(path), protocol, name, key, force, use_gt=use_gt)
        return res, cached, None
    except _sequence_errors() as e:
        return None, False, str(e)


def _result(fut):
    """``fut.result()``, waited for in short slices so that Ctrl-C interrupts the wait."""
    from concurrent.futures import wait
    interrupts.check()
    while not fut.done():
        wait([fut], timeout=0.2)
        interrupts.check()
    return fut.result()


def _done_ahead(paths, pending) -> list:
    """After an interrupt of ``rdt eval --jobs``: ``(seq, result, cached)`` of each of
    ``paths`` (in order) whose worker had already finished it without an error; ``pending``
    maps a path to ``(seq, future)`` (``seq`` None for a sequence that failed to load)."""
    out = []
    for p in paths:
        seq, fut = pending.get(p, (None, None))
        if seq is None or not fut.done() or fut.cancelled() or fut.exception() is not None:
            continue
        res, cached, err = fut.result()
        if err is None:
            out.append((seq, res, cached))
    return out


def _stop_workers(pool) -> None:
    """Terminate a process pool's workers (``terminate_workers`` from Python 3.14 on)."""
    if hasattr(pool, "terminate_workers"):
        pool.terminate_workers()
        return
    procs = list((getattr(pool, "_processes", None) or {}).values())   # shutdown forgets them
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        proc.terminate()


def cmd_eval(args) -> int:
    import math

    import numpy as np
    from rdt_jax import benchmark, datasets, evaluation, metrics
    protocol = benchmark.check_protocol(args.protocol)
    paths: List[Path] = []
    for r in args.roots:
        if not Path(r).exists():
            raise CLIError(f"no such folder: {r}")
        paths += datasets.find_sequences(r)
    if not paths:
        raise CLIError(f"no sequences found under {' '.join(args.roots)}")
    if args.limit is not None:
        if args.limit < 1:
            raise CLIError(f"--limit must be a positive number of sequences, got {args.limit}")
        paths = paths[: args.limit]
    jobs = int(getattr(args, "jobs", 1))
    if jobs < 1:
        raise CLIError(f"--jobs must be a positive number of processes, got {jobs}")
    if args.name is not None and (args.name in ("", ".", "..") or Path(args.name).name != args.name):
        raise CLIError(f"--name is a folder name inside --output-dir (no '/'), got {args.name!r}")
    _check_writable_folder(Path(args.output_dir), f"--output-dir {args.output_dir}")
    trk = _make_tracker(args)
    print(f"rdt: {trk.description}", file=sys.stderr)
    variant = trk.config.variant
    name = args.name or variant
    outdir = Path(args.output_dir) / name
    _check_writable_folder(outdir / protocol, f"--output-dir {args.output_dir} (its {name}/{protocol}/)")
    summary_file = outdir / ("summary.json" if protocol == "ope" else f"summary_{protocol}.json")
    if summary_file.is_dir():       # found now, not after tracking every sequence
        raise CLIError(f"cannot write the summary {summary_file}: it is a folder")
    cache = benchmark.ResultCache(args.output_dir)     # OUTPUT_DIR/NAME/PROTOCOL/SEQ.npz
    key = trk.fingerprint()
    _warn_other_tracker(summary_file, trk, key, args.name is None)
    seqs, results, n_cached = [], [], 0
    failed, where = {}, {}
    from rdt_jax.datasets import DatasetError
    from tqdm import tqdm
    errors = _sequence_errors()
    quiet = _bars_off()
    t_start = time.time()
    interrupted = False

    def load(p):
        seq = _load_for_eval(p, show=True)
        if seq.name in where:     # results, boxes and the summary are keyed by name
            raise DatasetError(f"{seq.name}: a second sequence of this name ({p}; the "
                               f"first: {where[seq.name]}); evaluate it apart")
        where[seq.name] = p
        return seq

    taken = set()       # the keys of ``failed``, known before they are reported (--jobs)

    def failure(p, e):  # this sequence only: its key in ``failed``, the error, the line
        label = datasets.sequence_name(p)     # Jogging.2, not groundtruth_rect.2.txt
        clash = where.get(label, p) != p or label in taken      # a second of the name
        k = str(p) if clash else label
        taken.add(k)
        msg = str(e) if str(e).startswith(f"{label}:") else f"{label}: {e}"
        return k, str(e), msg

    def report(k, err, msg):
        failed[k] = err
        print(f"rdt: error: {msg} (skipped)", file=sys.stderr, flush=True)

    def fail(p, e):
        report(*failure(p, e))

    def keep(seq, res):
        if protocol == "ope":
            evaluation.write_boxes(outdir / f"{seq.name}.txt", res.boxes[0])
        seqs.append(seq)
        results.append(res)

    pool, pending, bar, finished = None, {}, None, False
    collected = set()   # the paths whose result (or error) was taken, in order
    import signal
    sigint, sigterm = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    parallel = jobs > 1 and len(paths) > 1
    try:
        if parallel:
            # worker processes, each with its own tracker built from these arguments; results
            # are collected in the sequences' order, and each worker writes its own cache files
            import multiprocessing
            from concurrent.futures import Future, ProcessPoolExecutor
            os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")   # GPUs: N processes
            signal.signal(signal.SIGTERM, signal.default_int_handler)       # kill: clean up too
            todo = []
            for p in paths:
                try:
                    seq = load(p)
                except errors as e:
                    pending[p] = (None, failure(p, e))      # reported in its turn
                    continue
                hit = None if args.force else benchmark.cached_result(cache, seq, protocol, name, key)
                if hit is not None:         # cached: no worker needed (each starts JAX)
                    done = Future()
                    done.set_result((hit, True, None))
                    pending[p] = (seq, done)
                else:
                    todo.append((p, seq))
            if todo:
                pool = ProcessPoolExecutor(min(jobs, len(todo)), mp_context=multiprocessing.get_context("spawn"),
                                           initializer=_eval_worker_init, initargs=(args,))
                # the workers start blocked for Ctrl-C (they ignore it once they run)
                blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
                try:
                    for p, seq in todo:
                        pending[p] = (seq, pool.submit(_eval_worker, str(p), protocol, name, key, args.force,
                                                       variant == "oracle", str(args.output_dir)))
                finally:
                    signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        bar = tqdm(paths, desc=f"eval {variant} {protocol}", unit="seq", leave=False, disable=quiet)
        for p in bar:
            interrupts.check()      # also between cached sequences, which track no frame
            try:
                if not parallel:
                    seq = load(p)
                    bar.set_postfix_str(seq.name)
                    res, cached = benchmark.cached_run(cache, lambda: trk, seq, protocol, name, key,
                                                       args.force, use_gt=variant == "oracle")
                else:
                    seq, fut = pending[p]
                    if seq is None:
                        report(*fut)
                        collected.add(p)
                        continue
                    bar.set_postfix_str(seq.name)
                    res, cached, err = _result(fut)
                    if err is not None:
                        raise benchmark.BenchmarkError(err)
            except errors as e:
                fail(p, e)
                collected.add(p)
                continue
            n_cached += cached
            keep(seq, res)
            collected.add(p)
            if quiet:     # a log, not a terminal: one line per sequence instead of a bar
                print(f"rdt eval: {len(results) + len(failed)}/{len(paths)} {seq.name} "
                      f"{'(cached)' if cached else 'done'}, {time.time() - t_start:.0f} s",
                      file=sys.stderr, flush=True)
        finished = True
    except KeyboardInterrupt:
        interrupted = True
        if parallel:              # --jobs: the sequences the workers finished ahead count too
            for seq, res, cached in _done_ahead([p for p in paths if p not in collected], pending):
                n_cached += cached
                keep(seq, res)
        if not results:      # nothing finished: main reports the interrupt (exit 130)
            if failed:
                print(f"rdt: error: {len(failed)} of {len(paths)} sequences failed: "
                      f"{', '.join(failed)}", file=sys.stderr)
            raise
        print(f"rdt: interrupted after {len(results)} sequence{'' if len(results) == 1 else 's'}; "
              "writing what finished", file=sys.stderr)
    except BrokenProcessPool:
        raise CLIError("a --jobs worker process died (out of memory?); rerun with fewer jobs: "
                       "finished sequences are in the cache") from None
    finally:
        if parallel:
            signal.signal(signal.SIGINT, signal.SIG_IGN)     # a second Ctrl-C: clean up anyway
            try:
                if pool is not None and not finished:    # Ctrl-C (the workers ignore it) or an
                    _stop_workers(pool)                  # error: stop them; what they saved stays
                if pool is not None:
                    pool.shutdown(wait=True, cancel_futures=True)
            finally:
                signal.signal(signal.SIGINT, sigint)
                signal.signal(signal.SIGTERM, sigterm)
        if bar is not None:
            bar.close()
    if not results:
        raise CLIError(f"no sequence could be evaluated ({len(failed)} failed)")
    scores = [r.score(s) for r, s in zip(results, seqs)]
    with warnings.catch_warnings():     # the sequences left out are named below, once
        warnings.filterwarnings("ignore", "aggregate: ", RuntimeWarning)
        agg = metrics.aggregate(scores) if scores else {}
    # GOT-10k's metrics: one-pass runs only (TRE's and SRE's runs are not GOT-10k's)
    ope = protocol == "ope"
    tracked = [r.tracked_ious(s) if ope else None for r, s in zip(results, seqs)]
    ao = metrics.average_overlap([t for t in tracked if t is not None])
    def num(v):         # JSON has no NaN: a score with no frame to score is null
        v = float(v)
        return v if math.isfinite(v) else None

    curves = lambda key: [float(v) for v in agg.get(key, [])] \
        if np.all(np.isfinite(agg.get(key, []))) else []
    done = {s.name for s in seqs}
    summary = {
        "protocol": protocol,
        "auc": num(agg.get("auc", float("nan"))),
        "precision20": num(agg.get("precision20", float("nan"))),
        **({"ao": num(ao["ao"]), "sr50": num(ao["sr50"]), "sr75": num(ao["sr75"])} if ope else {}),
        "fps": num(benchmark.fps_of(results)),
        "success_curve": curves("success_curve"),
        "precision_curve": curves("precision_curve"),
        "sequences": {s.name: {"auc": num(sc.auc), "precision20": num(sc.precision20),
                               **({"ao": num(metrics.average_overlap([t])["ao"])} if ope else {}),
                               "fps": num(benchmark.fps_of([r])), "runs": len(r.runs),
                               "frames": int(sc.n_scored)}
                      for s, sc, r, t in zip(seqs, scores, results, tracked)},
        "machine": machine_string(), "matcher": trk.matcher.name, "variant": variant,
        "config": trk.config.to_dict(), "seed": trk.seed, "weights": trk.weights_note, "fingerprint": key,
        "failed": failed,
        # an interrupted run's summary covers what finished: the rest is named, to rerun
        "interrupted": interrupted,
        "not_run": [n for n in map(datasets.sequence_name, paths)
                    if n not in done and n not in failed] if interrupted else [],
    }
    evaluation.write_json(summary_file, summary)
    wide = max([16, *map(len, summary["sequences"])])
    cell = lambda v, w, f: f"{'n/a':>{w}}" if v is None else f"{v:{w}.{f}f}"
    print(f"{'sequence':<{wide}} {'runs':>4} {'AUC':>6} {'P@20':>6} {'fps':>7}")
    for sname, v in summary["sequences"].items():
        print(f"{sname:<{wide}} {v['runs']:>4} {cell(v['auc'], 6, 3)} {cell(v['precision20'], 6, 3)} "
              f"{cell(v['fps'], 7, 1)}")
    print(f"{'mean (' + protocol.upper() + ')':<{wide + 5}} {cell(summary['auc'], 6, 3)} "
          f"{cell(summary['precision20'], 6, 3)} {cell(summary['fps'], 7, 1)}")
    unscored = [n for n, v in summary["sequences"].items() if v["auc"] is None]
    got = [t for s, t in zip(seqs, tracked) if ope and getattr(s, "layout", "") == "got10k"]
    if got:            # GOT-10k's own metrics, over its sequences (summary.json: over all)
        g = {k: num(v) for k, v in metrics.average_overlap(got).items() if k in ("ao", "sr50", "sr75")}
        print(f"GOT-10k AO {cell(g['ao'], 0, 3)}  SR0.5 {cell(g['sr50'], 0, 3)}  SR0.75 {cell(g['sr75'], 0, 3)} "
              f"({len(got)} GOT-10k sequence{'' if len(got) == 1 else 's'}, every tracked frame pooled)")
    if n_cached:
        print(f"({n_cached} of {len(results)} sequences from the cache in {args.output_dir}; "
              "--force recomputes)")
    print(f"-> {summary_file}")
    if failed:
        print(f"rdt: error: {len(failed)} of {len(paths)} sequences failed and are not in the mean: "
              f"{', '.join(failed)}", file=sys.stderr)
    if interrupted:
        print(f"rdt: the summary covers {len(results)} of {len(paths)} sequences (interrupted; "
              f"not run: {', '.join(summary['not_run']) or 'none'}); the same command finishes "
              "them, taking the rest from the cache", file=sys.stderr)
        return 130
    if summary["auc"] is None:      # tracked, nothing to score (GOT-10k's test split): boxes only
        print(f"rdt: warning: no sequence has ground truth after its first frame, so nothing is "
              f"scored ({', '.join(unscored)}); the boxes are in {outdir}", file=sys.stderr)
    elif unscored:
        print(f"rdt: warning: not scored (no ground truth after the first frame), not in the mean: "
              f"{', '.join(unscored)}", file=sys.stderr)
    return 2 if failed else 0


def cmd_demo(args) -> int:
    from rdt_jax import datasets, evaluation, visualize
    import numpy as np
    src = Path(args.seq) if args.seq else DEMO_CLIP
    if not src.exists():
        raise CLIError(f"no such sequence: {src}")
    init = _parse_box(args.init) if args.init else None
    if datasets.detect_layout(src):
        seq = _all_frames(src)
    else:                                       # a video or a folder of images
        seq = datasets.load_frames_only(src)
        if init is None:
            raise CLIError(f"{src} has no ground truth: give the first box with --init x,y,w,h")
    given = init
    if init is None:
        init = evaluation.first_valid_box(seq)
    from rdt_jax.boxes import check_box
    check_box(init, seq.size[::-1])
    out = Path(args.output_dir)
    _check_writable_folder(out, f"--output-dir {out}")
    reads = _reads(src, seq, args)
    for f in (out / f"{seq.name}_boxes.txt", out / f"{seq.name}_strip.png", out / f"{seq.name}.mp4"):
        if (what := reads(f)):
            raise CLIError(f"--output-dir {out}: {f.name} would replace {what} this run reads; "
                           "give another --output-dir")
    _check_oracle(args, seq, src, given)
    trk = _make_tracker(args)
    print(f"rdt demo: tracking {seq.name} ({_count(len(seq), 'frame')}) with {trk.description}")
    res = evaluation.run_sequence(trk, seq, init_box=np.asarray(init), use_gt=trk.config.variant == "oracle")
    evaluation.write_boxes(out / f"{seq.name}_boxes.txt", res.boxes)
    gt, why = _scored_against(seq, given)
    strip = visualize.write_strip(seq, res.boxes, out / f"{seq.name}_strip.png", gt=gt,
                                  label=trk.description)
    video = visualize.write_video(seq, res.boxes, out / f"{seq.name}.mp4", gt=gt,
                                  label=trk.description)
    from rdt_jax import metrics
    sc = None
    if gt is not None:
        sc = metrics.evaluate_sequence(res.boxes, gt[: len(res.boxes)], seq.valid[: len(res.boxes)])
    if sc is not None and sc.n_scored:
        print(f"AUC {sc.auc:.3f}  P@20 {sc.precision20:.3f}  {_fps_text(res.fps)}")
    elif why:
        print(f"{_fps_text(res.fps)} (not scored: {why})")
    else:
        print(f"{_fps_text(res.fps)} (no ground truth after the first frame to score)")
    print(f"boxes -> {out / (seq.name + '_boxes.txt')}\nstrip -> {strip}\nvideo -> {video}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from rdt_jax import __version__

    ap = _Parser(prog="rdt", description="RDT visual tracker (JAX)")
    ap.add_argument("--version", action="version", version=f"rdt-jax {__version__}")
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="{track,eval,demo}",
                            parser_class=_Parser)
    t = sub.add_parser("track", help="track one sequence, video file or image folder")
    t.add_argument("source", help="sequence folder (OTB/VOT/GOT-10k/LaSOT), image folder or video file")
    t.add_argument("--output", required=True, help="boxes file: one x,y,w,h line per frame")
    t.add_argument("--init", action="append", default=None, metavar="[F[-L]:]x,y,w,h",
                   help="a target's box x,y,w,h on the first frame, or F:x,y,w,h to start it on "
                        "frame F, or F-L:x,y,w,h to track it on frames F to L (counted from 1; its "
                        "columns read 0,0,0,0 before F and after L); needed "
                        "without ground truth; repeat it for several targets (--output then has "
                        "4 numbers per target on each line, in --init's order)")
    t.add_argument("--save-video", default=None, help="write an annotated .mp4")
    _add_tracker_args(t)
    t.set_defaults(func=cmd_track)
    e = sub.add_parser("eval", help="evaluate over sequences: OTB one-pass (OPE), TRE or SRE")
    e.add_argument("roots", nargs="+", help="dataset roots or sequence folders")
    e.add_argument("--output-dir", required=True,
                   help="results go to OUTPUT_DIR/NAME/ (boxes, summary, per-sequence cache)")
    e.add_argument("--name", default=None, help="results subfolder of --output-dir, a plain name (default: the variant)")
    e.add_argument("--limit", type=int, default=None, help="only the first N sequences")
    e.add_argument("--protocol", default="ope", choices=("ope", "tre", "sre"),
                   help="OTB toolkit rules (default: ope)")
    e.add_argument("--force", action="store_true", help="recompute results found in the cache")
    e.add_argument("--jobs", type=int, default=1,
                   help="sequences tracked in parallel, one process each (default: 1)")
    _add_tracker_args(e)
    e.set_defaults(func=cmd_eval)
    d = sub.add_parser("demo", help="track the shipped clip (or --seq) and write a strip and video")
    d.add_argument("--seq", default=None, help="sequence folder or video (default: the shipped clip)")
    d.add_argument("--output-dir", default="outputs/demo",
                   help="where the strip, video and boxes go (default outputs/demo)")
    d.add_argument("--init", default=None, help="first box x,y,w,h (needed without ground truth)")
    _add_tracker_args(d)
    d.set_defaults(func=cmd_demo)
    return ap


def _exit_interrupted() -> None:
    """Exit 130 without the interpreter's teardown, which can crash while XLA's threads are
    still up after an interrupt; multiprocessing's own exit work (``rdt eval --jobs``: its
    semaphores) is done first."""
    sys.stdout.flush()
    sys.stderr.flush()
    if "multiprocessing" in sys.modules:
        try:
            from multiprocessing import util
            util._exit_function()
        except Exception:   # noqa: BLE001 - leaving anyway
            pass
    os._exit(130)


def _check_backend() -> None:
    """JAX's devices, or one line on why there are none (``JAX_PLATFORMS=cuda`` on a
    machine without CUDA fails deep inside JAX, with an empty AssertionError)."""
    import jax
    try:
        jax.devices()
    except Exception as e:          # noqa: BLE001 (JAX raises several kinds here)
        asked = os.environ.get("JAX_PLATFORMS")
        why = f"{type(e).__name__}: {e}".strip(": ") if str(e) else type(e).__name__
        where = f" for JAX_PLATFORMS={asked} (unset it to run on the CPU)" if asked else ""
        raise CLIError(f"JAX cannot start a device{where}; {why.splitlines()[0]}") from None


def main(argv: Optional[List[str]] = None) -> int:
    as_program = argv is None       # the `rdt` command, not a call from Python
    ap = build_parser()
    # "--init -5,-5,30,30": argparse takes a value starting with "-" for an option
    argv = list(sys.argv[1:] if argv is None else argv)
    argv = [f"--init={argv[k + 1]}" if a == "--init" and k + 1 < len(argv) else a
            for k, a in enumerate(argv) if not (k > 0 and argv[k - 1] == "--init")]
    # an option before the command ("rdt --bogus"): argparse would only ask for a command
    first = argv[0] if argv else ""                 # argparse also takes a prefix (--vers, --)
    long_prefix = first.startswith("--") and any(o.startswith(first) for o in ("--help", "--version"))
    if first.startswith("-") and first != "-h" and not long_prefix:
        ap.error(f"unrecognized arguments: {argv[0]} (before the command: track, eval or demo)")
    args = ap.parse_args(argv)
    saved_format = warnings.formatwarning
    warnings.formatwarning = _warning_format
    try:
        from rdt_jax.datasets import DatasetError, FrameError
        from rdt_jax.errors import InputError
        try:
            with interrupts.deferred(), warnings.catch_warnings():   # Ctrl-C acted on between frames
                _quiet_random_weights()
                code = args.func(args)
            if code == 130 and as_program:   # interrupted, what finished written
                _exit_interrupted()
            return code
        except (CLIError, InputError, DatasetError, FrameError, OSError) as e:
            print(f"rdt: error: {e}", file=sys.stderr)
            return 2
        except ValueError as e:   # includes benchmark.BenchmarkError
            print(f"rdt: error: {e}", file=sys.stderr)
            return 2
    except KeyboardInterrupt:
        print("rdt: interrupted", file=sys.stderr)
        if as_program:
            _exit_interrupted()
        return 130
    finally:
        warnings.formatwarning = saved_format


if __name__ == "__main__":
    sys.exit(main())
