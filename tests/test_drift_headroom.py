"""experiments/drift_headroom.py: the rotation drift by hand, and one run end to end."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

from experiments import drift_headroom as dh  # noqa: E402
from rdt_jax import train_policy  # noqa: E402
from tests.conftest import synthetic_sequences  # noqa: E402


def test_rotation_keeps_the_target_centre_and_turns_the_rest():
    frames = np.zeros((3, 41, 61, 3), np.uint8)
    frames[:, 20, 30:] = 255                      # a bright ray from the centre to the right
    gt = np.tile([25.0, 15.0, 10.0, 10.0], (3, 1))  # centre (30, 20)
    gt[2] = np.nan
    assert train_policy.rotate_frames(np.random.RandomState(0), frames, gt, 0.0) is frames
    out = train_policy.rotate_frames(np.random.RandomState(0), frames, gt, 1.0, knot=1)
    assert out.shape == frames.shape and out.dtype == np.uint8
    np.testing.assert_array_equal(frames[:, 20, 30:], 255)        # the input is not modified
    assert np.all(out[:2, 20, 30] > 200)                           # the centre stays in place
    assert np.any(out[0] != frames[0]) and np.any(out[1] != frames[1])
    np.testing.assert_array_equal(out[2], frames[2])               # no box: left as it is


def test_one_run_writes_every_variant(tmp_path):
    data = synthetic_sequences(tmp_path / "seqs", seeds=(1,), n_frames=12)
    out = tmp_path / "r.json"
    assert dh.main(["--matcher", "ncc", "--data", str(data), "--sequences", "syn1", "--frames", "10",
                    "--drift", "rotation", "--strength", "0.3", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert set(r["mean"]) == {"single", "ml", "oracle"} and set(r["per_sequence"]) == {"syn1"}
    assert all(0 <= v <= 1 for v in r["mean"].values())


def test_bad_strength_is_a_usage_error(tmp_path):
    with pytest.raises(SystemExit) as e:
        dh.main(["--strength", "-1", "--data", str(tmp_path)])
    assert e.value.code == 2
