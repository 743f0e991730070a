"""Run folders of the training loops: is there a checkpoint, and may a run be resumed with
these settings."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional

from rdt_jax.errors import InputError

__all__ = ["has_checkpoint", "check_resume", "truncate_log"]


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
    ``config.json`` lacks them was made with (such a run resumed with another is refused)."""
    work = Path(work)
    f = work / "config.json"
    if not f.is_file() or not has_checkpoint(work / checkpoints):
        return
    try:
        old = json.loads(f.read_text())
    except ValueError:
        return
    new = json.loads(cfg.to_json())
    keep = set(resumable)
    for k, v in (added or {}).items():
        old.setdefault(k, v)
    diff = [k for k in sorted(set(old) & set(new)) if k not in keep and old[k] != new[k]]
    if diff:
        said = ", ".join(f"{k}={old[k]!r} (now {new[k]!r})" for k in diff[:4])
        raise InputError(f"{work} holds a run started with {said}{' ...' if len(diff) > 4 else ''}; "
                         f"resume it with its own settings, or give another --workdir")
