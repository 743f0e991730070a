"""Calibrate ``TrackerRDT``'s lost-target flag: the peak threshold of each matcher.

    python experiments/ok_threshold.py [--matchers nanotrack ncc xcorr xcorr_nano]
        [--sequences TRAIN] [--check VALIDATION] [--out reports/ok_threshold.json]

``TrackerRDT.update`` returns ``ok = False`` when the chosen template's map peak
(``Tracker.info.peaks[info.chosen]``) is below the matcher's threshold. This tracks each
matcher with its default variant over ``--sequences`` (the training split: thresholds are
chosen where nothing is validated), records the chosen peak in every frame, and calls a
frame *found* when the target is annotated there and the box overlaps it by IoU >= 0.2
(the episode-success level of SPEC.md). The threshold is the highest peak at which at
least ``--found-ok`` (default 0.95) of the found frames are still flagged ``ok``: a loop
that stops or re-detects on ``ok = False`` should rarely do so while the tracker is on
the target, and within that the flag catches as many lost frames as it can. Its balanced
accuracy (the mean of the found frames flagged ``ok`` and the others flagged not ``ok``)
is reported beside it. The same threshold is then scored on ``--check`` (the validation
split) without changing it. ``--reuse`` reads the frames' peaks and labels from the
``.npz`` files of an earlier run instead of tracking again.

Writes one JSON report with, per matcher, the threshold, its balanced accuracy and the
rates on both splits (and those of the threshold ``TrackerRDT`` uses now), the number of
found / not-found frames, and beside it ``<out>_<matcher>.npz`` with every frame's peak
and label.
"""
import argparse
import sys
from pathlib import Path

from common import DEFAULT_DATA, ROOT, load_quietly, one_line_errors, sequence_paths, write_json

import numpy as np

from experiments.configs import splits


def frame_peaks(trk, seq):
    """``(peaks, found)`` over the frames after the first: the chosen template's peak and
    whether the box overlaps the annotated target by IoU >= 0.2."""
    from rdt_jax import evaluation, metrics
    peaks = np.full(len(seq), np.nan)

    def record(i):
        peaks[i] = float(trk.info.peaks[int(trk.info.chosen)])

    r = evaluation.run_sequence(trk, seq, on_frame=record)
    n = len(r.boxes)
    iou = metrics.iou(r.boxes, np.asarray(seq.gt[:n], np.float64))
    found = np.asarray(seq.valid[:n], bool) & (np.nan_to_num(iou) >= 0.2)
    keep = np.isfinite(peaks[:n])
    keep[0] = False                                 # the given box: no peak
    return peaks[:n][keep], found[keep]


def rates(peaks, found, threshold):
    """``(balanced accuracy, found frames flagged ok, lost frames flagged not ok)``."""
    ok = peaks >= threshold
    tpr = float(ok[found].mean()) if found.any() else float("nan")
    tnr = float((~ok[~found]).mean()) if (~found).any() else float("nan")
    return float(np.nanmean([tpr, tnr])), tpr, tnr


def best_threshold(peaks, found, found_ok: float = 0.95):
    """The highest threshold that flags at least ``found_ok`` of the found frames ``ok``
    (the midpoint between two recorded peaks of found frames, so that it does not sit on
    one frame's value); NaN without found frames."""
    v = np.sort(peaks[found])
    if len(v) == 0:
        return float("nan")
    k = int(np.floor((1.0 - found_ok) * len(v) + 1e-9))     # found frames that may fall below
    if k == 0:
        return float(v[0] - 1e-6)
    return float((v[k - 1] + v[k]) / 2) if v[k] > v[k - 1] else float(v[k])


def measure(matcher, paths, progress=True):
    from tqdm import tqdm

    from rdt_jax.api import Tracker
    trk = Tracker.from_pretrained(matcher=matcher)
    ps, fs = [], []
    for p in tqdm(paths, desc=f"{matcher} {trk.config.variant}", unit="seq", disable=not progress, leave=False):
        a, b = frame_peaks(trk, load_quietly(p))
        ps.append(a)
        fs.append(b)
    return trk.config.variant, np.concatenate(ps), np.concatenate(fs)


def load_cached(cached: Path, matcher: str, splits_wanted: dict):
    """``(variant, {split: (peaks, found)})`` from an earlier run's ``.npz``, or an
    ``InputError`` when it is missing or holds other splits than ``splits_wanted``
    (``{"fit": names, "check": names}``; an empty one is not read)."""
    from rdt_jax.api import default_variant
    from rdt_jax.errors import InputError
    if not cached.is_file():
        raise InputError(f"--reuse: no {cached}")
    d = np.load(cached)
    variant = str(d["variant"]) if "variant" in d.files else default_variant(matcher)
    got = {}
    for split, wanted in splits_wanted.items():
        if not wanted:
            continue
        if f"{matcher}_{split}_peaks" not in d.files:
            raise InputError(f"--reuse: {cached} holds no {split} split; run without --reuse")
        stored = [str(x) for x in d[f"{split}_names"]] if f"{split}_names" in d.files else None
        if stored is not None and stored != list(wanted):
            raise InputError(f"--reuse: {cached} holds the {split} split {', '.join(stored)}, not "
                             f"{', '.join(wanted)}")
        got[split] = d[f"{matcher}_{split}_peaks"], d[f"{matcher}_{split}_found"]
    return variant, got


@one_line_errors
def main(argv=None):
    from rdt_jax.errors import InputError
    from rdt_jax.opencv import default_peak_threshold
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--matchers", nargs="*", default=["nanotrack", "ncc", "xcorr", "xcorr_nano"])
    ap.add_argument("--data", default=DEFAULT_DATA)
    ap.add_argument("--sequences", nargs="*", default=["TRAIN"])
    ap.add_argument("--check", nargs="*", default=["VALIDATION"])
    ap.add_argument("--out", default=str(ROOT / "reports" / "ok_threshold.json"))
    ap.add_argument("--found-ok", type=float, default=0.95,
                    help="the least share of found frames the threshold keeps ok (default 0.95)")
    ap.add_argument("--reuse", action="store_true", help="read the peaks from an earlier run's .npz files")
    a = ap.parse_args(argv)
    if not 0 < a.found_ok <= 1:
        raise InputError(f"--found-ok must be in (0, 1], got {a.found_ok}")
    wanted = {"fit": splits.resolve(a.sequences), "check": splits.resolve(a.check) if a.check else []}
    if not a.reuse:            # --reuse reads no frames: the sequences need not be there
        sequence_paths(a.data, wanted["fit"] + wanted["check"])
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    out = {"sequences": wanted["fit"], "check": wanted["check"],
           "found": "annotated and IoU >= 0.2", "found_ok": a.found_ok, "matchers": {}}
    names = ("balanced", "found_ok", "lost_flagged")
    for m in a.matchers:
        cached = Path(a.out).with_name(Path(a.out).stem + f"_{m}.npz")
        if a.reuse:
            variant, got = load_cached(cached, m, wanted)
        else:
            got = {}
            for split, seqs in wanted.items():
                if seqs:
                    variant, *got[split] = measure(m, [Path(a.data) / n for n in seqs])
            arrays = {f"{m}_{split}_{k}": v for split, (pk, fd) in got.items()
                      for k, v in (("peaks", pk), ("found", fd))}
            np.savez_compressed(cached, variant=np.array(variant), fit_names=np.array(wanted["fit"]),
                                check_names=np.array(wanted["check"]), **arrays)
        p, f = got["fit"]
        t = best_threshold(p, f, a.found_ok)
        now = default_peak_threshold(m)            # the threshold TrackerRDT uses now
        row = {"variant": variant, "threshold": t, "frames": int(len(p)), "not_found": int((~f).sum()),
               "current_threshold": now}
        for split, (ps, fs) in got.items():
            row[split] = dict(zip(names, rates(ps, fs, t)))
            row[f"{split}_current"] = dict(zip(names, rates(ps, fs, now)))
        if "check" in got:
            pc, fc = got["check"]
            row["check_frames"], row["check_not_found"] = int(len(pc)), int((~fc).sum())
        out["matchers"][m] = row
        check = "check" in got
        print(f"{m} ({variant}): threshold {t:.3f}; balanced accuracy {row['fit']['balanced']:.3f} "
              f"on {len(p)} frames ({row['not_found']} not found)"
              + (f", {row['check']['balanced']:.3f} on the check split" if check else "")
              + f"; at the current {now:.3f}: {row['fit_current']['balanced']:.3f}"
              + (f" and {row['check_current']['balanced']:.3f}" if check else ""), flush=True)
        write_json(a.out, out)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
