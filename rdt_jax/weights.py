"""Weight files: one ``.npz`` with the network's constructor arguments beside its weights.

Layout: arrays under ``"<group>/<path/to/leaf>"`` (groups ``matcher`` and ``policy``) and
a JSON string under ``"__meta__"`` holding ``matcher`` (registry name), ``matcher_kwargs``
(constructor arguments), ``format`` and free-form provenance. Saves are atomic (write a
temporary file, then rename), so an interrupted save never leaves a half-written file.
"""
from __future__ import annotations

import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Dict, Optional

import jax
import numpy as np

from rdt_jax.errors import InputError

FORMAT = "rdt-jax-weights-1"


def _flatten(tree, prefix: str) -> Dict[str, np.ndarray]:
    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        key = "/".join(str(getattr(k, "key", getattr(k, "idx", k))) for k in path)
        out[f"{prefix}/{key}"] = np.asarray(leaf)
    return out


def _unflatten(flat: Dict[str, np.ndarray]) -> Dict[str, Any]:
    root: Dict[str, Any] = {}
    for key, val in flat.items():
        node = root
        parts = key.split("/")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = val
    return root


def save(path, matcher: str, matcher_kwargs: dict, matcher_params, policy_params=None,
         dtype: Optional[str] = None, **meta) -> Path:
    """Write a weights file atomically. ``dtype="float16"`` stores compactly."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = _flatten(matcher_params, "matcher") if matcher_params is not None else {}
    if policy_params is not None:
        arrays.update(_flatten(policy_params, "policy"))
    if dtype:
        arrays = {k: v.astype(dtype) if v.dtype.kind == "f" else v for k, v in arrays.items()}
    info = {"format": FORMAT, "matcher": matcher, "matcher_kwargs": matcher_kwargs, **meta}
    arrays["__meta__"] = np.asarray(json.dumps(info))
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.npz")
    os.close(fd)
    try:
        np.savez(tmp, **arrays)
        os.chmod(tmp, 0o666 & ~_umask())       # mkstemp's file is 0600; a weights file is not
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


SHIPPED_DIR = Path(__file__).resolve().parent / "weights"


def resolve(path) -> Path:
    """``path`` itself when it exists; else the shipped weights file it names, by its bare
    file name (``policy_ncc.npz``) or by its place in the source tree
    (``rdt_jax/weights/policy_ncc.npz``, as the README writes it), so that those names work
    from an installed package and from any folder."""
    if not isinstance(path, (str, Path)) or not str(path):
        raise InputError(f"weights must be a file path, got {path!r}")
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    shipped = SHIPPED_DIR / p.name
    if shipped.is_file() and (len(p.parts) == 1 or p.parts[:-1] == ("rdt_jax", "weights")):
        return shipped
    return p


def not_found(path) -> InputError:
    if Path(path).is_dir():
        return InputError(f"weights {path} is a folder, not a weights file (.npz)")
    names = ", ".join(sorted(f.name for f in SHIPPED_DIR.glob("*.npz")))
    return InputError(f"weights file not found: {path} (shipped weights go by file name: {names})")


def load(path):
    """``(meta, matcher_params or None, policy_params or None)`` as float32 numpy trees
    (``path``: a file, or a shipped one's name, ``resolve``)."""
    path = resolve(path)
    if not path.is_file():
        raise not_found(path)
    try:
        with _open_npz(path) as z:
            flat = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
        why = "not a NumPy archive" if "allow_pickle" in str(e) else e   # numpy: "pickled data"
        raise InputError(f"weights file {path} is corrupt or not an .npz file ({why})") from None
    if "__meta__" not in flat:
        raise InputError(f"weights file {path} has no __meta__ record (not an rdt-jax weights file)")
    try:
        meta = json.loads(str(flat.pop("__meta__")))
    except ValueError:
        meta = None
    if not isinstance(meta, dict):
        raise InputError(f"weights file {path} has an unreadable __meta__ record (not an object of JSON)")
    if meta.get("format") != FORMAT:
        raise InputError(f"weights file {path} has format {meta.get('format')!r}, expected {FORMAT!r}")
    for key, kind in (("matcher", str), ("matcher_kwargs", dict), ("policy_kwargs", dict)):
        if key in meta and meta[key] is not None and not isinstance(meta[key], kind):
            got = {list: "a list", str: "a string", bool: "a boolean", int: "a number",
                   float: "a number", dict: "an object"}.get(type(meta[key]), type(meta[key]).__name__)
            raise InputError(f"weights file {path}: __meta__ {key} is {got}, "
                             f"not {'a string' if kind is str else 'an object of JSON'}")
    flat = {k: (v.astype(np.float32) if v.dtype.kind == "f" else v) for k, v in flat.items()}
    tree = _unflatten(flat)
    return meta, tree.get("matcher"), tree.get("policy")


def is_foreign_npz(path) -> bool:
    """True for a readable ``.npz`` file without this package's ``__meta__`` record (such
    as a matcher's converted upstream weights, ``nanotrack_v2.npz``); False for anything
    else, including files ``load`` would reject for another reason."""
    try:
        with _open_npz(resolve(path)) as z:
            return "__meta__" not in z.files
    except (zipfile.BadZipFile, ValueError, OSError, EOFError):
        return False


def _open_npz(path: Path):
    """``np.load`` of an ``.npz`` archive; ``ValueError`` for a file ``np.load`` reads as
    something else (a ``.npy`` array)."""
    z = np.load(path, allow_pickle=False)
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ValueError("a single .npy array, not an .npz archive")
    return z


def check_like(path, reference, loaded, what: str) -> None:
    """Raise ``InputError`` naming the file and the first mismatched leaf."""
    ref = _flatten(reference, what)
    got = _flatten(loaded, what) if loaded is not None else {}
    missing = sorted(set(ref) - set(got))
    extra = sorted(set(got) - set(ref))
    if missing or extra:
        raise InputError(f"weights file {path}: {what} parameters do not match the network "
                         f"(missing {missing[:3]}, unexpected {extra[:3]})")
    for k in ref:
        if ref[k].shape != got[k].shape:
            raise InputError(f"weights file {path}: {k} has shape {got[k].shape}, "
                             f"the network expects {ref[k].shape}")
        if not np.all(np.isfinite(got[k])):
            raise InputError(f"weights file {path}: {k} contains NaN or inf")


def _load_alike(paths, what: str):
    """Load weights files that hold one network: ``(paths, loaded, flat trees)``, or an
    ``InputError`` naming the first file that differs."""
    paths = [Path(p) for p in paths]
    if not paths:
        raise InputError(f"{what} needs at least one weights file")
    loaded = [load(p) for p in paths]
    keys = ("matcher", "matcher_kwargs", "kind", "policy_kwargs")
    m0 = loaded[0][0]
    trees = []
    for p, (m, mp, pp) in zip(paths, loaded):
        diff = [k for k in keys if m.get(k) != m0.get(k)]
        if diff:
            raise InputError(f"weights file {p} differs from {paths[0]} in {', '.join(diff)}; "
                             "only files of one network can be combined")
        flat = {**(_flatten(mp, "matcher") if mp is not None else {}),
                **(_flatten(pp, "policy") if pp is not None else {})}
        if trees:
            ref = trees[0]
            if set(flat) != set(ref) or any(flat[k].shape != ref[k].shape for k in ref):
                raise InputError(f"weights file {p} has different parameters from {paths[0]}")
        trees.append(flat)
    return paths, loaded, trees


def _save_combined(out, paths, loaded, flat, source_key, **meta) -> Path:
    tree = _unflatten(flat)
    m0 = loaded[0][0]
    last = dict(loaded[-1][0])
    for k in ("format", "matcher", "matcher_kwargs"):
        last.pop(k, None)
    last.update({source_key: [p.name for p in paths]}, **meta)
    return save(out, m0["matcher"], m0.get("matcher_kwargs", {}), tree.get("matcher"),
                tree.get("policy"), **last)


def average(paths, out, **meta) -> Path:
    """Write the uniform average of several weights files' parameters to ``out``.

    For snapshots of one training run (weight averaging over the run's tail, as in
    stochastic weight averaging): every file must hold the same leaves with the same
    shapes, and the same ``matcher``, ``matcher_kwargs``, ``kind`` and ``policy_kwargs``.
    The output keeps the last file's record, adds ``averaged_from`` (the file names) and
    ``meta``, and is stored in float32.
    """
    paths, loaded, trees = _load_alike(paths, "average")

    def mean_of(k):     # floats are averaged; anything else (counters) is the last file's
        if trees[0][k].dtype.kind != "f":
            return trees[-1][k]
        return np.mean([t[k] for t in trees], axis=0).astype(np.float32)

    return _save_combined(out, paths, loaded, {k: mean_of(k) for k in trees[0]},
                          "averaged_from", **meta)


def stack(paths, out, **meta) -> Path:
    """Write an ensemble of several policy files to ``out``: their policy parameters
    stacked on a new leading axis, and ``policy_kwargs["members"]`` set to their number,
    so ``PolicyNet(**policy_kwargs)`` averages the members' logits (``policy.logits``).

    The files must hold one policy network each (the same ``policy_kwargs``, leaves and
    shapes, no ensemble already); matcher parameters, if any, are the first file's. The
    output records ``ensemble_of`` (the file names) and ``meta``.
    """
    paths, loaded, trees = _load_alike(paths, "stack")
    if loaded[0][2] is None:
        raise InputError(f"weights file {paths[0]} holds no policy parameters")
    if loaded[0][0].get("policy_kwargs", {}).get("members"):
        raise InputError(f"weights file {paths[0]} is already an ensemble")
    flat = {k: (np.stack([t[k] for t in trees]).astype(np.float32) if k.startswith("policy/")
                else trees[0][k]) for k in trees[0]}
    kwargs = dict(loaded[0][0].get("policy_kwargs", {}), members=len(paths))
    return _save_combined(out, paths, loaded, flat, "ensemble_of", **{**meta, "policy_kwargs": kwargs})
