"""Is each template the pool admits worth having? A log of every admission of an ``ml`` run.

    python experiments/admission_log.py [--matcher xcorr_nano] [--sequences TRAIN]
        [--out reports/admissions_<matcher>.json]

For each template added to the pool: the IoU of the box it was cut from, the peak of the
template that steered that frame, the matcher's scores of the new template (the reference
head's against the initial template, the quality head's; ``xcorr_nano`` only), and, over
the rest of the sequence, how its box compares with the initial template's box in the same
frames (IoU with the ground truth): on every frame it was in the pool, and on the frames
where ``ml`` picked it. Prints the summary the README quotes.
"""
import sys
from pathlib import Path

from common import ROOT, load_quietly, one_line_errors, split_args, write_json

import numpy as np

from rdt_jax import metrics, tracker
from rdt_jax.api import Tracker


def log_sequence(t: Tracker, seq) -> list:
    quality = getattr(t.matcher, "quality", False)
    if quality:
        from rdt_jax.matchers.xcorr import QualityHead
        q_of = lambda feat: float(QualityHead().apply({"params": t.params.matcher["quality"]}, feat))
    frames = iter(seq)
    t.init(next(frames), seq.gt[0])
    live, done = {}, []
    for i, frame in enumerate(frames, start=1):
        box = np.asarray(t.update(frame))
        info = t.info
        bx = np.asarray(tracker.cxcywh_to_xywh(info.boxes), np.float64)
        ious = metrics.iou(bx, np.repeat(seq.gt[i][None], len(bx), 0))
        chosen = int(info.chosen)
        for s, rec in live.items():
            gain = float(ious[s] - ious[0])
            rec["frames"] += 1
            rec["gain_all"] += gain
            if chosen == s:
                rec["picked"] += 1
                rec["gain_picked"] += gain
        if i % t.config.interval == 0 and t.config.pool_size > 1:
            st = t.state
            s = int(np.flatnonzero(np.asarray(st.valid) & (np.asarray(st.ages) == 0))[0])
            if s in live:
                done.append(live.pop(s))
            rec = dict(sequence=seq.name, frame=i, slot=s,
                       iou_cut=float(metrics.iou(box[None], seq.gt[i][None])[0]),
                       peak=float(np.asarray(info.peaks)[chosen]), frames=0, gain_all=0.0,
                       picked=0, gain_picked=0.0)
            if isinstance(st.pool, dict) and "bias" in st.pool:
                b = np.asarray(st.pool["bias"])
                rec["ref_score_vs_initial"] = float(b[s] - b[0])
            if quality:
                feat = st.pool["feat"] if isinstance(st.pool, dict) else st.pool
                rec["quality_vs_initial"] = q_of(feat[s]) - q_of(feat[0])
            live[s] = rec
    return done + list(live.values())


def summary(rows) -> list:
    rows = [r for r in rows if r["frames"] > 0]
    if not rows:
        return ["no template was admitted (sequences shorter than the interval?)"]
    picked = np.array([r["picked"] for r in rows])
    gp = np.array([r["gain_picked"] for r in rows])
    adv = np.array([r["gain_all"] / r["frames"] for r in rows])
    cut = np.array([r["iou_cut"] for r in rows])
    out = [f"{len(rows)} templates; picked on {picked.sum()} frames; IoU gain over the initial "
           f"template where picked: {gp.sum() / max(picked.sum(), 1):+.4f} per frame; "
           f"templates that gained / lost where picked: {(gp > 0).sum()} / {(gp < 0).sum()}"]
    for lo, hi in ((0.0, 0.3), (0.3, 0.6), (0.6, 0.75), (0.75, 1.01)):
        m = (cut >= lo) & (cut < hi)
        out.append(f"  cut IoU [{lo:.2f}, {min(hi, 1):.2f}): {m.sum()} templates, picked {picked[m].sum()} "
                   f"frames, gain where picked {gp[m].sum() / max(picked[m].sum(), 1):+.4f} per frame")
    for key in ("iou_cut", "peak", "ref_score_vs_initial", "quality_vs_initial"):
        if key in rows[0] and len(rows) > 2:
            x = np.array([r[key] for r in rows])
            out.append(f"  corr({key}, mean IoU gain over the initial template) = {np.corrcoef(x, adv)[0, 1]:+.3f}")
    return out


@one_line_errors
def main():
    a, paths = split_args(__doc__)
    t = Tracker.from_pretrained(matcher=a.matcher, variant="ml")
    rows = []
    for p in paths:
        seq = load_quietly(p)
        rows += log_sequence(t, seq)
        print(f"{seq.name}: {sum(r['sequence'] == seq.name for r in rows)} templates", flush=True)
    out = Path(a.out or ROOT / "reports" / f"admissions_{a.matcher}.json")
    write_json(out, rows, indent=1)
    print("\n".join(summary(rows)))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
