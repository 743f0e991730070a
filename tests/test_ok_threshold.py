"""experiments/ok_threshold.py: the threshold rule and its rates by hand, and a run."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

from experiments import ok_threshold as okt  # noqa: E402
from conftest import run_script, synthetic_sequences  # noqa: E402


def test_rates_by_hand():
    peaks = np.array([0.9, 0.8, 0.3, 0.2, 0.6])
    found = np.array([True, True, True, False, False])
    bal, tpr, tnr = okt.rates(peaks, found, 0.5)
    assert tpr == pytest.approx(2 / 3) and tnr == pytest.approx(1 / 2)   # 0.3 found, 0.6 lost
    assert bal == pytest.approx((2 / 3 + 1 / 2) / 2)


def test_threshold_keeps_the_share_of_found_frames_ok():
    found_peaks = np.arange(1, 21) / 20.0                  # 0.05 .. 1.0, 20 found frames
    peaks = np.r_[found_peaks, [0.01, 0.02]]
    found = np.r_[np.ones(20, bool), [False, False]]
    t = okt.best_threshold(peaks, found, 0.95)              # one of 20 found frames may fall below
    assert t == pytest.approx((0.05 + 0.10) / 2)
    assert okt.rates(peaks, found, t)[1] == pytest.approx(0.95)
    t = okt.best_threshold(peaks, found, 0.90)              # two may
    assert t == pytest.approx((0.10 + 0.15) / 2)
    assert okt.best_threshold(peaks, found, 1.0) < 0.05      # every found frame ok
    assert np.isnan(okt.best_threshold(peaks[20:], found[20:]))  # no found frame


def test_a_run_on_synthetic_sequences_and_its_reuse(tmp_path):
    data = synthetic_sequences(tmp_path / "d", seeds=(1, 2), n_frames=12)
    out = tmp_path / "r" / "ok.json"
    r = run_script(ROOT / "experiments" / "ok_threshold.py", "--matchers", "ncc", "--data", data,
                   "--sequences", "syn1", "--check", "syn2", "--out", out)
    assert r.returncode == 0, r.stderr
    rep = json.loads(out.read_text())["matchers"]["ncc"]
    assert rep["variant"] == "single" and rep["frames"] == 11 and rep["check_frames"] == 11
    assert rep["current_threshold"] == 0.72 and rep["fit"]["found_ok"] >= 0.95 - 1e-9
    import shutil
    shutil.rmtree(data)                                      # --reuse reads no frame
    r = run_script(ROOT / "experiments" / "ok_threshold.py", "--matchers", "ncc", "--data", data,
                   "--sequences", "syn1", "--check", "syn2", "--out", out, "--reuse", "--found-ok", "0.5")
    assert r.returncode == 0, r.stderr
    again = json.loads(out.read_text())["matchers"]["ncc"]
    assert again["frames"] == 11 and again["threshold"] >= rep["threshold"]
    for extra, msg in [(("--sequences", "syn2", "--check", "syn1"), "holds the fit split syn1, not syn2"),
                       (("--sequences", "syn1", "--check", "syn2", "syn3"), "holds the check split syn2, not"),
                       (("--found-ok", "0", "--sequences", "syn1"), "--found-ok must be in (0, 1]")]:
        r = run_script(ROOT / "experiments" / "ok_threshold.py", "--matchers", "ncc", "--data", data,
                       "--out", out, "--reuse", *extra)
        assert r.returncode == 2 and msg in r.stderr and "Traceback" not in r.stderr, r.stderr
