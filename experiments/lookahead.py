"""What does one choice of template cost over the next frames? Non-myopic labels.

    python experiments/lookahead.py collect --workdir runs/lookahead-M [--matcher xcorr_nano]
        [--sequences TRAIN] [--horizon 20] [--stride 4] [--max-frames 300] [--min-spread 0.05]
        [--phase P]
    python experiments/lookahead.py bank --workdir runs/lookahead-M [--also DIR ...] [--horizon H]
    python experiments/lookahead.py analyse --workdir runs/lookahead-M [--also DIR ...] [--horizon H] [--out F.json]

The per-frame IoU reward (``reward="iou"``) scores a choice by its own frame only, but
a choice also moves the next search window, and every later frame with it. ``collect``
measures that cost directly. It tracks each sequence with ``ml`` (the paper's pool), and
every ``stride`` frames where the pool's templates give boxes whose IoUs with the ground
truth spread by more than ``min_spread``, it branches: for each template i, the frame is
tracked with i chosen and the next ``horizon - 1`` frames with ``ml`` again, and the IoU of
each of those boxes is kept. The branch of ``ml``'s own choice is ``ml``'s trajectory. So
each stored state carries ``Q(s, i)``, the mean IoU over the next H frames of choosing i
now and ``ml`` after, beside ``IoU(s, i)``, the frame's own IoU. ``argmax_i Q`` is one step
of policy improvement over ``ml``. One file per sequence in ``WORK/raw`` (resumable: a
rerun skips the sequences done). ``--phase P`` branches at the frames ``k % stride == P``
instead of 0, so that a second folder adds other states of the same trajectories
(``--also`` joins them).

``bank`` writes two state banks of the same states in ``rdt_jax.policy_bank``'s format,
``WORK/bank_q`` (reward: the H-frame mean, ``--horizon`` at most the collected one) and
``WORK/bank_frame`` (the frame's own IoU), for ``experiments/policy_bank.py fit``.
``analyse`` scores the choice rules (``single``, ``ml``, the per-frame best, the H-frame
best) on both labels, and counts how often each label's best template is the initial one.
"""
import argparse
import json
import sys
import warnings
from pathlib import Path

from common import DEFAULT_DATA, ROOT, load_quietly, one_line_errors, sequence_paths, write_json

import numpy as np

RULES = ("single", "ml", "best_frame", "best_q")


def future_ious(t, frames, gt, start_state, k: int, box_i, horizon: int, ml_cfg, oracle_cfg):
    """``((horizon,), picked)``: the IoU with ``gt`` of the boxes of frames ``k .. k +
    horizon - 1`` when frame ``k`` takes the template whose box is ``box_i`` (x, y, w, h;
    the ``oracle`` rule given that box as its ground truth picks it) and the later frames
    ``ml`` (NaN where the ground truth is missing), and the template index frame ``k``
    actually took. ``frames``: uint8 images, ``gt`` ``(F, 4)`` x, y, w, h."""
    import jax
    import jax.numpy as jnp

    from rdt_jax import metrics, tracker
    st = start_state
    out = np.full(horizon, np.nan)
    picked = -1
    for h in range(horizon):
        cfg, g = (oracle_cfg, jnp.asarray(box_i, jnp.float32)) if h == 0 else (ml_cfg, None)
        st, box, info = tracker.step(t.params, st, jax.device_put(frames[k + h]), t.matcher, cfg, g,
                                     t.policy_net)
        if h == 0:
            picked = int(info.chosen)
        out[h] = metrics.iou(np.asarray(box, np.float64)[None], gt[k + h][None])[0]
    return out, picked


def collect_sequence(t, seq, horizon: int, stride: int, max_frames: int, min_spread: float,
                     phase: int = 0) -> dict:
    """Track ``seq`` (its first ``max_frames`` frames; 0: all) with ``t`` (an ``ml``
    tracker) and branch at every frame k with ``k % stride == phase`` whose templates'
    IoUs spread by more than ``min_spread`` (and that has ``horizon`` frames left). Returns per stored state:
    ``t`` (frame index), ``maps`` ``(K, N, 31, 31)``, ``valid``, ``extra`` ``(K, N, 3)``,
    ``boxes`` ``(K, N, 4)`` (cx, cy, w, h), ``chosen`` (``ml``'s pick) and ``future``
    ``(K, N, horizon)`` (NaN for an empty slot), and ``track_iou`` ``(F,)`` of the
    ``ml`` trajectory."""
    from rdt_jax import metrics, tracker
    n = min(len(seq), max_frames) if max_frames else len(seq)
    images = [seq.frame(i) for i in range(n)]
    gt = np.where(seq.valid[:n, None], np.asarray(seq.gt[:n], np.float64), np.nan)
    ml_cfg, oracle_cfg = t.config, t.config.replace(variant="oracle")
    t.init(images[0], seq.gt[0])
    track = np.full(n, np.nan)
    track[0] = 1.0
    rows = {k: [] for k in ("t", "maps", "valid", "extra", "boxes", "chosen", "branches")}
    for k in range(1, n):
        before = t.state
        box = np.asarray(t.update(images[k]), np.float64)
        track[k] = metrics.iou(box[None], gt[k][None])[0]
        info = t.info
        valid = np.asarray(info.valid)
        if k % stride != phase or valid.sum() < 2 or not np.isfinite(gt[k]).all() or k + horizon > n:
            continue
        bx = np.asarray(tracker.cxcywh_to_xywh(info.boxes), np.float64)
        if not np.isfinite(bx[valid]).all():
            continue
        iou = metrics.iou(bx, np.repeat(gt[k][None], len(bx), 0))
        if not np.ptp(iou[valid]) > min_spread:
            continue
        branches = {i: future_ious(t, images, gt, before, k, bx[i], horizon, ml_cfg, oracle_cfg)
                    for i in np.flatnonzero(valid) if i != int(info.chosen)}
        if any(np.abs(bx[picked] - bx[i]).max() > 1e-3 for i, (_, picked) in branches.items()):
            continue        # the branch took another template (another box): no label for i
        # (a template whose box equals another's may be taken for it: the state after the
        # step depends on the box only, so the branch is the same)
        rows["branches"].append({i: f for i, (f, _) in branches.items()})
        for key, v in (("t", k), ("maps", np.asarray(info.maps, np.float16)), ("valid", valid),
                       ("extra", np.asarray(info.extra, np.float32)),
                       ("boxes", np.asarray(info.boxes, np.float32)), ("chosen", int(info.chosen))):
            rows[key].append(v)
    N = len(np.asarray(t.state.valid))
    future = np.full((len(rows["t"]), N, horizon), np.nan)
    for j, (k, c, br) in enumerate(zip(rows["t"], rows["chosen"], rows["branches"])):
        future[j, c] = track[k:k + horizon]          # ml's own branch: its trajectory
        for i, f in br.items():
            future[j, i] = f
    out = {k: np.asarray(v) for k, v in rows.items() if k != "branches"}
    if not len(rows["t"]):
        out.update(maps=np.zeros((0, N, 31, 31), np.float16), valid=np.zeros((0, N), bool),
                   extra=np.zeros((0, N, 3), np.float32), boxes=np.zeros((0, N, 4), np.float32),
                   t=np.zeros(0, int), chosen=np.zeros(0, int))
    out.update(future=future, track_iou=track)
    return out


def labels(raw: dict, horizon: int):
    """``(frame, q)``: each stored state's per-template IoU of the frame itself, and the
    mean IoU over its first ``horizon`` frames (ground truth missing: left out of the
    mean); NaN for empty slots."""
    f = raw["future"]
    if horizon > f.shape[-1]:
        raise ValueError(f"--horizon {horizon} exceeds the collected horizon {f.shape[-1]}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)      # an all-NaN slot: NaN
        q = np.nanmean(f[..., :horizon], -1)
    q = np.where(raw["valid"], q, np.nan)
    return np.where(raw["valid"], f[..., 0], np.nan), q


def rule_choices(raw: dict, frame: np.ndarray, q: np.ndarray) -> dict:
    """Template index per state of each rule: ``single`` (slot 0), ``ml`` (its pick on the
    trajectory), ``best_frame`` (best frame IoU) and ``best_q`` (best H-frame mean)."""
    best = lambda x: np.where(np.isfinite(x), x, -np.inf).argmax(-1)
    return {"single": np.zeros(len(frame), int), "ml": np.asarray(raw["chosen"], int),
            "best_frame": best(frame), "best_q": best(q)}


def _scores(frame: np.ndarray, q: np.ndarray, picks: dict) -> dict:
    """Per rule: the mean frame label and H-frame label of the templates it picks, and the
    share of states where it picks the initial one."""
    take = lambda x, c: float(np.nanmean(np.take_along_axis(x, c[:, None], 1)[:, 0]))
    return {r: {"frame": take(frame, c), "q": take(q, c), "initial": float(np.mean(c == 0))}
            for r, c in picks.items()}


def analyse(raws: dict, horizon: int) -> dict:
    """Per rule, the mean frame label and H-frame label its picks take over every stored
    state (and per sequence), and the share of states where each label's best template is
    the initial one."""
    per, out = {}, {"states": 0, "horizon": horizon}
    allf, allq, picks = [], [], {r: [] for r in RULES}
    for name, raw in raws.items():
        frame, q = labels(raw, horizon)
        if not len(frame):
            continue
        ch = rule_choices(raw, frame, q)
        per[name] = {r: {k: v[k] for k in ("frame", "q")} for r, v in _scores(frame, q, ch).items()}
        per[name]["states"] = len(frame)
        allf.append(frame)
        allq.append(q)
        for r in RULES:
            picks[r].append(ch[r])
    if not allf:
        return {**out, "rules": {}, "per_sequence": per}
    frame, q = np.concatenate(allf), np.concatenate(allq)
    picks = {r: np.concatenate(v) for r, v in picks.items()}
    out["states"] = int(len(frame))
    out["rules"] = _scores(frame, q, picks)
    out["agree_best_frame_best_q"] = float(np.mean(picks["best_frame"] == picks["best_q"]))
    # of the states where the frame's best template is not the initial one, how often is
    # it the initial one over H frames?
    off = picks["best_frame"] != 0
    out["best_q_initial_where_best_frame_is_not"] = float(np.mean(picks["best_q"][off] == 0)) if off.any() else None
    out["per_sequence"] = per
    return out


def write_banks(work: Path, raws: dict, horizon: int, matcher: str) -> dict:
    """``work/bank_q`` and ``work/bank_frame``: one chunk per sequence, states whose labels
    spread by more than 1e-3 (``policy_bank.informative``, the rule of its banks)."""
    from rdt_jax import policy_bank
    labelled = {name: labels(raw, horizon) for name, raw in raws.items()}   # raises before deleting
    counts = {}
    for kind in ("q", "frame"):
        d = work / f"bank_{kind}"
        d.mkdir(parents=True, exist_ok=True)
        for old in d.glob("bank_*.npz"):
            old.unlink()
        n = 0
        for i, (name, raw) in enumerate(sorted(raws.items())):
            frame, q = labelled[name]
            lab = q if kind == "q" else frame
            keep = policy_bank.informative(lab, raw["valid"])
            b = policy_bank.Bank(raw["maps"][keep], raw["valid"][keep], raw["extra"][keep],
                                 lab[keep].astype(np.float32), np.array([name] * int(keep.sum())),
                                 raw["boxes"][keep])
            policy_bank.save_chunk(d / f"bank_{i:05d}.npz", b)
            n += len(b)
        (d / "bank.json").write_text(json.dumps({"config": {"matcher": matcher}, "behaviour": "ml",
                                                 "labels": kind, "horizon": horizon}, indent=2))
        counts[kind] = n
    return counts


STATE_KEYS = ("t", "maps", "valid", "extra", "boxes", "chosen", "future")
JOINABLE = ("phase", "max_frames")      # settings in which joined folders may differ


def load_raws(works) -> dict:
    """Every collected sequence of the folders ``works``; a sequence collected in several
    (other phases of the same ``ml`` trajectory) has their states joined, a state
    collected twice kept once. Folders collected with other settings (matcher, tracker,
    horizon, stride, spread) are refused."""
    import zipfile

    from rdt_jax.errors import InputError
    out, ref = {}, None
    for work in dict.fromkeys(Path(w) for w in works):        # a folder named twice: once
        meta = work / "lookahead.json"
        if not meta.is_file():
            raise InputError(f"{work} holds no lookahead.json: not a collect folder")
        m = {k: v for k, v in json.loads(meta.read_text()).items() if k not in JOINABLE}
        if ref is None:
            ref = (work, m)
        elif m != ref[1]:
            raise InputError(f"{work} was collected with other settings than {ref[0]} "
                             f"(see their lookahead.json)")
        files = sorted((work / "raw").glob("*.npz"))
        if not files:
            raise InputError(f"no collected sequences in {work / 'raw'}: run collect first")
        for f in files:
            try:
                with np.load(f, allow_pickle=False) as z:
                    r = {k: z[k] for k in (*STATE_KEYS, "track_iou")}
            except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as e:
                raise InputError(f"{f} is not a collected sequence ({e})") from None
            if f.stem in out:
                old = out[f.stem]
                new = ~np.isin(r["t"], old["t"])
                r = {**{k: np.concatenate([old[k], r[k][new]]) for k in STATE_KEYS},
                     "track_iou": max(old["track_iou"], r["track_iou"], key=len)}
            out[f.stem] = r
    return out


@one_line_errors
def main(argv=None):
    from experiments.configs import splits
    from rdt_jax.errors import InputError
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("command", choices=("collect", "bank", "analyse"))
    ap.add_argument("--workdir", required=True)
    ap.add_argument("--also", nargs="*", default=[],
                    help="bank, analyse: more collect folders (other phases) whose states join WORK's")
    ap.add_argument("--matcher", default="xcorr_nano")
    ap.add_argument("--data", default=DEFAULT_DATA)
    ap.add_argument("--sequences", nargs="*", default=["TRAIN"])
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--stride", type=int, default=4)
    ap.add_argument("--max-frames", type=int, default=300)
    ap.add_argument("--min-spread", type=float, default=0.05)
    ap.add_argument("--phase", type=int, default=0, help="collect: branch at frames k with k %% stride == phase")
    ap.add_argument("--out", default=None, help="analyse: JSON report (default WORK/analysis_H.json)")
    a = ap.parse_args(argv)
    if a.horizon < 1 or a.stride < 1 or a.max_frames < 0 or not 0 <= a.phase < a.stride:
        raise InputError("--horizon and --stride must be >= 1, --max-frames >= 0, 0 <= --phase < --stride")
    work = Path(a.workdir)
    meta_path = work / "lookahead.json"
    if a.command == "collect":
        from tqdm import tqdm

        from rdt_jax.api import Tracker
        try:
            names = splits.resolve(a.sequences)
        except (KeyError, ValueError) as e:
            raise InputError(f"--sequences: {e}")
        paths = sequence_paths(a.data, names)
        t = Tracker.from_pretrained(matcher=a.matcher, variant="ml")
        meta = {"matcher": a.matcher, "tracker": t.fingerprint(), "horizon": a.horizon,
                "stride": a.stride, "max_frames": a.max_frames, "min_spread": a.min_spread,
                "behaviour": "ml"}
        if a.phase:
            meta["phase"] = a.phase
        if meta_path.is_file() and json.loads(meta_path.read_text()) != meta:
            raise InputError(f"{work} was collected with other settings or another tracker "
                             f"(see {meta_path}): use a new --workdir")
        (work / "raw").mkdir(parents=True, exist_ok=True)
        meta_path.write_text(json.dumps(meta, indent=2))
        todo = [p for p in paths if not (work / "raw" / f"{p.name}.npz").is_file()]
        bar = tqdm(todo, desc=f"lookahead/{a.matcher}", unit="seq", initial=len(paths) - len(todo),
                   total=len(paths))
        for p in bar:
            seq = load_quietly(p)
            raw = collect_sequence(t, seq, a.horizon, a.stride, a.max_frames, a.min_spread, a.phase)
            tmp = work / "raw" / f"{seq.name}.npz.tmp"
            with open(tmp, "wb") as fh:
                np.savez(fh, **raw)
            tmp.replace(work / "raw" / f"{seq.name}.npz")      # a killed run leaves no partial .npz
            bar.set_postfix(states=len(raw["t"]), seq=seq.name)
        return 0
    raws = load_raws([work, *a.also])
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {"matcher": a.matcher}
    try:
        if a.command == "bank":
            print(json.dumps(write_banks(work, raws, a.horizon, meta["matcher"])))
            return 0
        res = analyse(raws, a.horizon)
    except ValueError as e:
        raise InputError(str(e))
    res["matcher"] = meta["matcher"]
    print(f"{res['states']} states, horizon {a.horizon}")
    print(f"{'rule':11s} frame IoU  {a.horizon}-frame IoU  initial")
    for r, v in res["rules"].items():
        print(f"{r:11s} {v['frame']:.4f}     {v['q']:.4f}          {100 * v['initial']:5.1f} %")
    out = write_json(a.out or work / f"analysis_{a.horizon}.json", res, indent=1)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
