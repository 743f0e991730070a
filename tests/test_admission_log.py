"""experiments/admission_log.py: one record per admitted template, and its summary."""
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

from experiments import admission_log  # noqa: E402
from rdt_jax import synthetic  # noqa: E402
from rdt_jax.api import Tracker  # noqa: E402

def test_every_admission_is_logged_with_its_later_record():
    seq = synthetic.make_sequence(5, n_frames=25)
    t = Tracker(matcher="ncc", variant="ml", interval=10)
    rows = admission_log.log_sequence(t, seq)
    assert [r["frame"] for r in rows] == [10, 20]                 # frames 10 and 20 admit
    assert [r["slot"] for r in rows] == [1, 2]
    assert [r["frames"] for r in rows] == [14, 4]                 # frames 11-24, 21-24 in the pool
    for r in rows:
        assert 0.0 <= r["iou_cut"] <= 1.0 and 0 <= r["picked"] <= r["frames"]
        assert abs(r["gain_picked"]) <= r["picked"] + 1e-9

def test_summary_counts_gains_by_hand():
    rows = [dict(iou_cut=0.8, peak=0.5, frames=10, gain_all=-1.0, picked=4, gain_picked=-0.4),
            dict(iou_cut=0.5, peak=0.6, frames=10, gain_all=2.0, picked=6, gain_picked=0.6),
            dict(iou_cut=0.1, peak=0.7, frames=0, gain_all=0.0, picked=0, gain_picked=0.0)]
    lines = admission_log.summary(rows)
    # the unused template is left out; (-0.4 + 0.6) / 10 picked frames = +0.02 per frame
    assert lines[0].startswith("2 templates; picked on 10 frames")
    assert "+0.0200 per frame" in lines[0] and "gained / lost where picked: 1 / 1" in lines[0]
    assert any("[0.75, 1.00): 1 templates, picked 4 frames, gain where picked -0.1000" in ln for ln in lines)
    assert admission_log.summary([])[0].startswith("no template")
