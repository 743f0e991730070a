"""experiments/internal_comparison.py: one table per run, one-line errors on bad input."""
import json
from pathlib import Path

from conftest import run_script, synthetic_sequences

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = str(ROOT / "experiments/internal_comparison.py")


def _run(*args):
    return run_script(SCRIPT, *args, cwd=ROOT)


def test_table_for_the_variants_and_one_line_errors(tmp_path):
    data = synthetic_sequences(tmp_path / "data", seeds=(1,), n_frames=20)
    common = ["--matcher", "ncc", "--data", str(data), "--sequences", "syn1", "--out", str(tmp_path / "out"),
              "--cache", str(tmp_path / "cache")]
    p = _run(*common, "--variants", "single", "ml", "--tag", "t", "--force", "--interval", "7")
    assert p.returncode == 0, p.stderr
    rep = json.loads((tmp_path / "out/internal_ncc_t.json").read_text())
    assert rep["interval"] == 7 and rep["protocol"] == "ope"        # what the runs were made with
    res = rep["results"]
    assert set(res) == {"single", "ml"} and all(0.0 <= r["auc"] <= 1.0 for r in res.values())
    assert res["ml"]["config"]["interval"] == 7 and res["ml"]["config"]["variant"] == "ml"
    assert res["ml"]["fingerprint"] != res["single"]["fingerprint"] and res["ml"]["seed"] == 0
    table = (tmp_path / "out/internal_ncc_t.md").read_text().splitlines()
    assert table[0] == "| variant | AUC | P@20 | fps |" and len(table) == 4
    assert any((tmp_path / "cache").rglob("*.npz"))
    # a missing policy file is found before any variant runs (ml tracks nothing)
    p = _run(*common[:-1], str(tmp_path / "cache2"), "--variants", "ml", "rdt", "--policy-weights",
             str(tmp_path / "none.npz"), "--force")
    assert p.returncode == 2 and p.stderr.startswith("error:") and "none.npz" in p.stderr
    assert "Traceback" not in p.stderr and not (tmp_path / "cache2").exists()
    import subprocess
    import sys
    p = subprocess.run([sys.executable, SCRIPT, "--matcher", "ncc", "--data", str(data), "--sequences", "nope"],
                       capture_output=True, text=True, cwd=ROOT)    # a real process: its whole stderr
    assert p.returncode == 2 and p.stderr.startswith("error:") and len(p.stderr.strip().splitlines()) == 1
    assert "missing sequences" in p.stderr and "Traceback" not in p.stderr
    p = _run("--matcher", "ncc", "--data", str(tmp_path / "empty"), "--sequences", "TRAIN")
    assert p.returncode == 2 and "missing sequences" in p.stderr      # the split's names, resolved
    assert "Bird1" in p.stderr and "Couple" not in p.stderr and "TRAIN" not in p.stderr


def test_split_names_resolve_and_a_name_counts_once(tmp_path):
    import pytest
    from experiments.configs import splits
    assert splits.resolve(["TRAIN"]) == list(splits.TRAIN) and len(splits.TRAIN) == 24
    assert splits.resolve(["validation"]) == list(splits.VALIDATION) and len(splits.VALIDATION) == 8
    assert not set(splits.TRAIN) & set(splits.VALIDATION)
    assert splits.resolve(["Woman", "Girl", "Woman"]) == ["Woman", "Girl"]
    with pytest.raises(ValueError, match="ATTRIBUTED needs an attribute file"):
        splits.resolve(["ATTRIBUTED"])
    f = tmp_path / "attr.csv"
    f.write_text("sequence,IV\nGirl,1\nWoman,0\n")
    assert splits.resolve(["ATTRIBUTED"], f) == ["Girl", "Woman"]


def test_scale_moves_counts_size_changes_toward_the_ground_truth():
    import sys
    import numpy as np
    sys.path.insert(0, str(ROOT / "experiments"))
    from experiments import scale_moves
    gt = np.array([[0, 0, 10, 10], [0, 0, 12, 12], [0, 0, 12, 12], [0, 0, 9, 9], [0, 0, 9, 9]], float)
    # frame 1: 10 -> 11 (toward 12); 2: unchanged; 3: 11 -> 12 (away from 9); 4: 12 -> 10 (toward 9)
    boxes = np.array([[0, 0, 10, 10], [0, 0, 11, 11], [0, 0, 11, 11], [0, 0, 12, 12], [0, 0, 10, 10]], float)
    valid = np.ones(5, bool)
    assert scale_moves.moves(boxes, gt, valid) == (3, 2)
    valid[4] = False                                  # an unscored frame is not counted
    assert scale_moves.moves(boxes, gt, valid) == (2, 1)
    np.testing.assert_allclose(scale_moves.side(np.array([[0, 0, 4, 9.0]])), [6.0])
