"""Run folders of the training loops: is there a checkpoint, and may a run be resumed with
these settings."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional

from rdt_jax.errors import InputError

__all__ = ["has_checkpoint", "check_resume", "truncate_log", "check_finite_settings", "all_finite", "restore_latest", "kept"]


def truncate_log(path: Path, step: int, key: str = "step") -> None:
    """Drop the records of a JSONL log whose ``key`` (the step, or the update) is past
    ``step``: written after the checkpoint a run resumes from, by a run killed before its
    next one. Lines that are not such records are kept."""
    path = Path(path)
    if not path.is_file():
        return
    keep = []
    for ln in path.read_text().splitlines():
        try:
            if int(json.loads(ln).get(key, 0)) > step:
                continue
        except (ValueError, AttributeError, TypeError):
            pass
        keep.append(ln)
    path.write_text("".join(k + "\n" for k in keep))


def check_finite_settings(cfg, prefix: str = "") -> None:
    """An ``InputError`` naming the first float setting of ``cfg`` (a ConfigDict or dict,
    nested ones included) that is NaN or infinite (``lr=1e999`` reads as inf)."""
    import math
    for k, v in cfg.items():
        if isinstance(v, float) and not math.isfinite(v):
            raise InputError(f"{prefix}{k} must be a finite number, got {v}")
        if hasattr(v, "items"):
            check_finite_settings(v, f"{prefix}{k}.")


def all_finite(tree) -> bool:
    """Every float in the pytree ``tree`` (parameters, metrics) is finite."""
    import jax
    import numpy as np
    leaves = (np.asarray(x) for x in jax.tree_util.tree_leaves(tree))
    return all(bool(np.isfinite(a).all()) for a in leaves if np.issubdtype(a.dtype, np.inexact))


def kept(latest: Optional[int], unit: str) -> str:
    """What a run that stops without saving leaves: its checkpoint of ``unit`` ``latest``."""
    if latest is None:
        return "no checkpoint was saved yet, and the weights files are as they were"
    return f"the checkpoint of {unit} {latest} and the weights files are as they were"


def has_checkpoint(folder: Path) -> bool:
    """``folder`` (an Orbax checkpoint manager's) holds a finished checkpoint."""
    folder = Path(folder)
    return folder.is_dir() and any(p.is_dir() and p.name.isdigit() for p in folder.iterdir())


def check_resume(work: Path, cfg, resumable: Iterable[str], checkpoints: str,
                 added: Optional[Mapping[str, Any]] = None) -> None:
    """An ``InputError`` when ``work`` holds a checkpoint (in ``work/checkpoints``) of a run
    started with other settings than ``cfg`` (a ConfigDict) in any key but ``resumable``,
    as its ``config.json`` records them: resuming would mix two runs' settings, or fail on
    another shape. A workdir without a checkpoint (a run that failed before its first save)
    starts afresh. ``added``: keys newer than some runs, with the value a run whose
    ``config.json`` lacks them was made with (such a run resumed with another is refused);
    a dotted key (``pairs.scale_power``) names a key of a nested dict."""
    work = Path(work)
    f = work / "config.json"
    if not f.is_file() or not has_checkpoint(work / checkpoints):
        return
    try:
        old = json.loads(f.read_text())
    except ValueError:
        old = None
    if not isinstance(old, dict):
        raise InputError(f"{f} is not the JSON object of the run's settings (a truncated write?), so "
                         "a resume cannot be checked against them; restore or delete it (a run "
                         "without it resumes with the settings given), or give another --workdir")
    new = json.loads(cfg.to_json())
    keep = set(resumable)
    for k, v in (added or {}).items():
        *outer, last = k.split(".")
        d = old
        for o in outer:
            d = d.get(o) if isinstance(d, dict) else None
        if isinstance(d, dict):
            d.setdefault(last, v)
    diff = [k for k in sorted(set(old) & set(new)) if k not in keep and old[k] != new[k]]
    if diff:
        said = ", ".join(f"{k}={old[k]!r} (now {new[k]!r})" for k in diff[:4])
        raise InputError(f"{work} holds a run started with {said}{' ...' if len(diff) > 4 else ''}; "
                         f"resume it with its own settings, or give another --workdir")


def restore(manager, step: int, args):
    """``manager.restore(step, args=args)`` (an orbax ``CheckpointManager``) as
    ``(restored, None)``, or ``(None, the error's first line)`` when the checkpoint does not
    fit ``args`` (another network, pool or memory size) or cannot be read. A failed orbax
    restore leaves its reads of the other arrays behind, and they print tracebacks after the
    caller's one-line error, so shapes are compared first from the checkpoint's metadata
    (``_mismatch``) and no read starts; a read that fails all the same (``_read``) drains
    them quietly."""
    why = _mismatch(manager, step, args)
    if why is not None:             # told by the stored shapes, before any read starts
        return None, why
    return _read(manager, step, args)


def _read(manager, step: int, args):
    """``restore`` without the shape check: ``(restored, None)`` or ``(None, why)`` for any
    failure (the root cause's first line: ``OUT_OF_RANGE: Error reading ...``), after which
    the abandoned reads are given half a second to end and collected, with their reports
    (excepthooks, asyncio's log, "never awaited" warnings) silenced."""
    try:
        return manager.restore(step, args=args), None
    except Exception as e:     # noqa: BLE001 - orbax and TensorStore raise several kinds
        while e.__cause__ is not None:
            e = e.__cause__
        why = str(e).splitlines()[0] if str(e) else type(e).__name__
    import gc
    import logging
    import sys
    import time
    import warnings
    hooks = sys.unraisablehook, sys.excepthook
    sys.unraisablehook = sys.excepthook = lambda *a: None
    quiet = logging.getLogger("asyncio")          # "Task exception was never retrieved"
    was = quiet.disabled
    quiet.disabled = True
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)      # "coroutine ... was never awaited"
            time.sleep(0.5)       # the abandoned reads of the other arrays end (and report) now
            gc.collect()
    finally:
        sys.unraisablehook, sys.excepthook = hooks
        quiet.disabled = was
    return None, why


def restore_latest(manager, args, what: str):
    """The newest checkpoint of ``manager`` that can be read, as ``(restored, step)``;
    ``(None, None)`` when there is none. A checkpoint whose stored shapes do not fit
    ``args`` (another network or memory size: ``what`` names it in the message) is an
    ``InputError`` at once; one that cannot be read (a truncated file: a run killed while
    it was written, a full disk) is passed over, with a warning, for the one before it,
    and when none can be read that is an ``InputError`` too."""
    import warnings
    steps = sorted(manager.all_steps(), reverse=True)
    folder = Path(manager.directory)
    skipped = []
    for step in steps:
        why = _mismatch(manager, step, args)
        if why is not None:
            raise InputError(f"the checkpoint in {folder} does not fit this config's {what} "
                             f"({why[:120]}); resume with the run's own settings")
        restored, why = _read(manager, step, args)      # the shapes fit (above)
        if why is None:
            if skipped:         # set aside, so that the resumed run can save those steps again
                for k in skipped:
                    aside, n = folder / f"{k}.unreadable", 1
                    while aside.exists():
                        aside, n = folder / f"{k}.unreadable{n}", n + 1
                    (folder / k).rename(aside)
                manager.reload()
                warnings.warn(f"checkpoint {', '.join(skipped)} in {folder} cannot be read "
                              f"({last[:100]}; kept as {skipped[0]}.unreadable): resuming from "
                              f"step {step}", stacklevel=2)
            return restored, step
        skipped.append(str(step))
        last = why
    if steps:
        raise InputError(f"no checkpoint in {folder} can be read (step {steps[0]}: {last[:100]}); "
                         "delete the folder to start the run afresh")
    return None, None


def _mismatch(manager, step: int, args) -> Optional[str]:
    """Why the checkpoint at ``step`` cannot hold ``args.item``, from its stored shapes
    (``None`` when they match, or when its metadata cannot be read: the restore decides)."""
    import jax
    import numpy as np
    import orbax.checkpoint as ocp
    try:
        stored = ocp.StandardCheckpointHandler().metadata(Path(manager.directory) / str(step) / "default")
        have = sorted(tuple(m.shape) for m in jax.tree_util.tree_leaves(stored))
    except Exception:   # noqa: BLE001 - another layout: leave it to the restore
        return None
    want = sorted(tuple(np.shape(x)) for x in jax.tree_util.tree_leaves(args.item))
    if have == want:
        return None
    if len(have) != len(want):
        return f"it stores {len(have)} arrays, this config has {len(want)}"
    diff = next((h, w) for h, w in zip(have, want) if h != w)
    return f"stored shape {diff[0]} where this config has {diff[1]}"
