"""Policy experiment scripts: ensemble_agreement.py (hand-computed agreement statistics, a
run on a synthetic sequence, one-line errors), average_policy.py (--ensemble),
choice_accuracy.py (a run on a synthetic sequence) and seed_selection.py (hand-computed
ranks, the pick by training AUC, one-line errors), and paired_compare.py (a paired
comparison by hand, both result-file kinds, one-line errors)."""
import json
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from conftest import run_script, synthetic_sequences
from rdt_jax import policy, weights

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = str(ROOT / "experiments/ensemble_agreement.py")
sys.path.insert(0, str(ROOT / "experiments"))
import ensemble_agreement  # noqa: E402


def test_leave_statistics_by_hand():
    leave = np.array([[1, 1, 0, 0, 0],
                      [1, 0, 1, 0, 0],
                      [0, 0, 0, 0, 0]], bool)
    s = ensemble_agreement.leave_statistics(leave)
    assert s["frames"] == 5
    np.testing.assert_allclose(s["leave_rate"], [0.4, 0.4, 0.0])
    assert s["jaccard"]["0-1"] == 1 / 3                  # together at 1 frame of 3 where either leaves
    assert s["jaccard"]["0-2"] == 0.0 and s["jaccard"]["1-2"] == 0.0
    assert s["majority_leave_rate"] == 0.2              # frame 0 only: 2 of 3 leave
    assert np.isnan(ensemble_agreement.leave_statistics(np.zeros((2, 3), bool))["jaccard"]["0-1"])
    empty = ensemble_agreement.leave_statistics(np.zeros((2, 0), bool))      # no frame with 2+ templates
    assert empty["frames"] == 0 and np.all(np.isnan(empty["leave_rate"])) and np.isnan(empty["majority_leave_rate"])


def _policy_files(tmp_path, n, prefix="p"):
    """``n`` freshly initialised extended softmax policies for ``ncc``, saved as PREFIXk.npz."""
    files = []
    for k in range(n):
        net = policy.PolicyNet(n_extra=3, softmax=True)
        p = jax.device_get(policy.init_policy(jax.random.PRNGKey(k), net))
        files.append(str(weights.save(tmp_path / f"{prefix}{k}.npz", "ncc", {}, None, policy_params=p, kind="policy",
                                      policy_kwargs={"n_extra": 3, "softmax": True})))
    return files


def test_run_on_a_synthetic_sequence_and_errors(tmp_path):
    data = synthetic_sequences(tmp_path / "data", seeds=(1,), n_frames=12)
    files = _policy_files(tmp_path, 2, prefix="m")
    common = ["--matcher", "ncc", "--data", str(data), "--sequences", "syn1",
              "--out", str(tmp_path / "out"), "--interval", "3"]
    p = run_script(SCRIPT, *common, *files, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    res = json.loads((tmp_path / "out/agreement_ncc.json").read_text())
    assert res["members"] == ["m0.npz", "m1.npz"] and set(res["all"]["jaccard"]) == {"0-1"}
    assert len(res["all"]["leave_rate"]) == 2 and all(0.0 <= r <= 1.0 for r in res["all"]["leave_rate"])
    p = run_script(SCRIPT, *common, files[0], tmp_path / "none.npz", cwd=ROOT)
    assert p.returncode == 2 and p.stderr.startswith("error:") and "none.npz" in p.stderr
    assert "Traceback" not in p.stderr


def test_average_policy_script_averages_or_stacks(tmp_path):
    files = _policy_files(tmp_path, 2)
    script = str(ROOT / "experiments/average_policy.py")
    p = run_script(script, "--ensemble", "--out", tmp_path / "e.npz", *files, cwd=ROOT)
    assert p.returncode == 0 and "ensemble of 2" in p.stdout, p.stderr
    meta, _, pp = weights.load(tmp_path / "e.npz")
    assert meta["policy_kwargs"]["members"] == 2 and pp["Dense_0"]["kernel"].shape[0] == 2
    p = run_script(script, "--out", tmp_path / "a.npz", *files, cwd=ROOT)
    assert p.returncode == 0 and "average of 2" in p.stdout, p.stderr
    _, _, pa = weights.load(tmp_path / "a.npz")
    np.testing.assert_allclose(pa["Dense_0"]["kernel"], pp["Dense_0"]["kernel"].mean(0), rtol=1e-6)
    p = run_script(script, "--out", tmp_path / "x.npz", tmp_path / "none.npz", cwd=ROOT)
    assert p.returncode == 2 and p.stderr.startswith("error:") and "Traceback" not in p.stderr


def test_choice_accuracy_script_judges_rules_on_one_trajectory(tmp_path):
    data = synthetic_sequences(tmp_path / "data", seeds=(2,), n_frames=70)   # the pool fills at K = 50
    files = _policy_files(tmp_path, 1)
    p = run_script(ROOT / "experiments/choice_accuracy.py", "--matcher", "ncc",
                   "--policy-weights", files[0], "--data", data, "--sequences", "syn2",
                   "--margin", "0.0", "--out", tmp_path / "out", cwd=ROOT)
    assert p.returncode == 0, p.stderr
    r = json.loads((tmp_path / "out/choices_ncc.json").read_text())[files[0]]
    assert r["decisive_frames"] > 0                      # frames 51-69 hold two templates
    for k in ("rdt", "ml", "single"):
        assert 0.0 <= r[f"{k}_best"] <= 1.0 and r[f"{k}_regret"] >= 0.0
    # a regret of 0 is taking the best template: the two must agree
    assert (r["single_regret"] == 0.0) == (r["single_best"] == 1.0)


def test_seed_selection_ranks_and_picks_by_training_auc(tmp_path):
    import seed_selection
    np.testing.assert_allclose(seed_selection.ranks([0.3, 0.1, 0.3, 0.2]), [3.5, 1, 3.5, 2])
    assert seed_selection.spearman([1, 2, 3], [10, 20, 30]) == 1.0
    assert seed_selection.spearman([1, 2, 3], [3, 2, 1]) == -1.0
    # hand-computed: ranks (1,2,3,4) against (2,1,4,3): d^2 = 4, rho = 1 - 6*4/(4*15) = 0.6
    np.testing.assert_allclose(seed_selection.spearman([1, 2, 3, 4], [0.2, 0.1, 0.4, 0.3]), 0.6)
    assert np.isnan(seed_selection.spearman([1, 1], [1, 2]))

    def rep(name, auc, seqs=None):
        seqs = seqs or (("a", "b") if name.startswith("t") else ("c",))
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps({"results": {"rdt": {"auc": auc, "per_sequence":
                                                        {s: auc for s in seqs}}}}))
        return str(path)

    cands = [f"s{k}={rep(f't{k}', t)}:{rep(f'v{k}', v)}" for k, (t, v) in
             enumerate([(0.50, 0.60), (0.55, 0.58), (0.52, 0.66)])]
    out = tmp_path / "sel.json"
    p = subprocess.run([sys.executable, str(ROOT / "experiments/seed_selection.py"), *cands, "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    res = json.loads(out.read_text())
    assert res["pick"] == "s1" and res["pick_val"] == 0.58          # highest training AUC, not validation
    np.testing.assert_allclose(res["mean_val"], (0.60 + 0.58 + 0.66) / 3)
    np.testing.assert_allclose(res["spearman"], -0.5)                # ranks (1,3,2) vs (2,1,3)
    for bad, msg in ((["s0=only_one.json"], "expected LABEL"),
                     ([f"s0={rep('t9', 0.5)}:{tmp_path / 'none.json'}"], "no report"),
                     # a training report over other sequences, a NaN training AUC, overlap
                     ([cands[0], f"s9={rep('t8', 0.9, ('a',))}:{rep('v8', 0.6)}"],
                      "the training reports cover different sequences"),
                     ([cands[0], f"s9={rep('t7', float('nan'))}:{rep('v7', 0.6)}"], "no AUC (NaN) for s9"),
                     ([f"s9={rep('t6', 0.5)}:{rep('v6', 0.6, ('a', 'c'))}"], "share sequences: a")):
        p = subprocess.run([sys.executable, str(ROOT / "experiments/seed_selection.py"), *bad],
                           capture_output=True, text=True, cwd=ROOT)
        assert p.returncode == 2 and p.stderr.startswith("error:") and "Traceback" not in p.stderr
        assert msg in p.stderr, p.stderr


def test_paired_compare_by_hand_and_errors(tmp_path):
    import paired_compare
    a, b = {"x": 0.5, "y": 0.7}, {"x": 0.4, "y": 0.7}
    r = paired_compare.paired(a, b, boot=4000, seed=0)
    assert np.isclose(r["a"], 0.6) and np.isclose(r["b"], 0.55) and np.isclose(r["diff"], 0.05)
    assert r["wins"] == ["x"] and r["losses"] == [] and r["sequences"] == 2
    assert 0.0 <= r["ci95_bootstrap"][0] <= r["ci95_bootstrap"][1] <= 0.1 + 1e-12
    assert abs(r["p_ahead"] - 0.75) < 0.03          # A - B > 0 unless both draws are y
    # t interval by hand: d = (0.1, 0), mean 0.05, sd 0.0707, t(0.975, 1) = 12.706
    half = 12.7062 * np.std([0.1, 0.0], ddof=1) / np.sqrt(2)
    np.testing.assert_allclose(r["ci95"], [0.05 - half, 0.05 + half], atol=1e-4)
    # sign flips of (0.1, 0): means 0.05, 0.05, -0.05, -0.05 -> all as far out: p = 1
    assert r["p_sign_flip"] == 1.0
    d = np.array([0.02, 0.01, 0.03, 0.015, 0.025, 0.01, 0.02, 0.005])   # 8 positive: 2 of 256
    assert paired_compare.sign_flip_p(d) == pytest.approx(2 / 256)
    assert paired_compare.sign_flip_p(-d) == pytest.approx(2 / 256)          # two-sided
    d[0] = -0.02                                      # patterns as extreme: 2 of 256 still?
    exact = np.mean([abs(np.mean(d * s)) >= abs(d.mean()) - 1e-12 for s in
                     (1 - 2 * ((np.arange(256)[:, None] >> np.arange(8)) & 1))])
    assert paired_compare.sign_flip_p(d) == pytest.approx(exact) and exact > 2 / 256
    back = paired_compare.paired(b, a, boot=4000, seed=0)
    assert np.isclose(back["diff"], -0.05) and back["losses"] == ["x"] and back["p_ahead"] == 0.0
    # both file kinds: an rdt eval summary and an internal_comparison report with its variant
    summ = tmp_path / "summary.json"
    summ.write_text(json.dumps({"auc": 0.6, "sequences": {"x": {"auc": 0.5, "frames": 10},
                                                          "y": {"auc": 0.7, "frames": 90}}}))
    rep = tmp_path / "internal.json"
    rep.write_text(json.dumps({"results": {"ml": {"auc": 0.55, "per_sequence": {"x": 0.4, "y": 0.7}}}}))
    out = tmp_path / "cmp.json"
    script = str(ROOT / "experiments/paired_compare.py")
    p = subprocess.run([sys.executable, script, str(summ), f"{rep}:ml", "--out", str(out)],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "A - B +0.050" in p.stdout and "note:" not in p.stderr
    assert json.loads(out.read_text())["wins"] == ["x"]
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"auc": 0.5, "sequences": {"x": {"auc": 0.5}}}))
    part = tmp_path / "part" / "summary.json"    # unscored (null as rdt eval writes it; NaN, older), failed
    part.parent.mkdir()
    part.write_text(json.dumps({"auc": 0.5, "failed": ["z"], "sequences": {
        "x": {"auc": 0.5}, "y": {"auc": 0.7}, "w": {"auc": float("nan")}, "v": {"auc": None}}}))
    p = subprocess.run([sys.executable, script, str(part), f"{rep}:ml"], capture_output=True, text=True)
    assert p.returncode == 0 and f"note: {part} leaves out v, w, z (no score; failed)" in p.stderr, p.stderr
    tre = tmp_path / "summary_tre.json"
    tre.write_text(json.dumps({"protocol": "tre", "auc": 0.6, "sequences": {"x": {"auc": 0.5},
                                                                            "y": {"auc": 0.7}}}))
    p = subprocess.run([sys.executable, script, str(tre), f"{rep}:ml"], capture_output=True, text=True)
    assert p.returncode == 2 and "A is a TRE result and B a OPE one" in p.stderr, p.stderr
    for bad in ([str(tmp_path / "missing.json"), str(summ)], [str(summ), str(rep)],
                [str(summ), str(other)]):
        p = subprocess.run([sys.executable, script, *bad], capture_output=True, text=True)
        assert p.returncode == 2 and p.stderr.count("\n") == 1 and "error:" in p.stderr, p.stderr
    # files of the right kind without the numbers, nothing scored, an unwritable --out: one line
    no_per = tmp_path / "no_per.json"
    no_per.write_text(json.dumps({"results": {"ml": {"auc": 0.5}}}))
    no_auc = tmp_path / "no_auc.json"
    no_auc.write_text(json.dumps({"auc": 0.5, "sequences": {"x": {"frames": 3}}}))
    empty = tmp_path / "empty.json"
    empty.write_text(json.dumps({"auc": None, "sequences": {"x": {"auc": float("nan")}}}))
    for bad in ([f"{no_per}:ml", str(summ)], [str(no_auc), str(summ)], [str(empty), str(summ)],
                [str(summ), f"{rep}:ml", "--out", "/proc/x/cmp.json"]):
        assert paired_compare.main(bad) == 2, bad


def test_plot_policy_curve_reads_the_log_and_the_snapshot_reports(tmp_path):
    import plot_policy_curve as ppc
    run = tmp_path / "run"
    run.mkdir()
    rows = [{"update": 8 * k, "episodes": 8 * k, "success_rate": s} for k, s in enumerate([1.0, 0.5, 0.0], 1)]
    (run / "log.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    ep, succ = ppc.training_curve(run / "log.jsonl")
    np.testing.assert_array_equal(ep, [8, 16, 24])
    np.testing.assert_array_equal(succ, [1.0, 0.5, 0.0])
    np.testing.assert_allclose(ppc.running_mean(succ, 2), [1.0, 0.75, 0.25])
    rep = tmp_path / "reports"
    rep.mkdir()
    for e, auc in ((400, 0.70), (200, 0.72)):               # out of order on purpose
        (rep / f"internal_m_long_ep{e}.json").write_text(json.dumps({"results": {"rdt": {"auc": auc}}}))
    (rep / "internal_m_long_notes.json").write_text("{}")   # no _epN: ignored
    snap_ep, auc = ppc.snapshot_aucs(str(rep / "internal_m_long_*.json"))
    np.testing.assert_array_equal(snap_ep, [200, 400])
    np.testing.assert_allclose(auc, [0.72, 0.70])
    base = rep / "internal_m.json"
    base.write_text(json.dumps({"results": {"ml": {"auc": 0.69}, "single": {"auc": 0.721}}}))
    out = tmp_path / "curve.png"
    assert ppc.main(["--run", str(run), "--reports", str(rep / "internal_m_long_ep*.json"),
                     "--baseline", str(base), "--out", str(out)]) == 0
    assert out.stat().st_size > 1000
    # a missing log or no matching report: one error line, exit 2
    assert ppc.main(["--run", str(tmp_path / "nope"), "--reports", str(rep / "*.json")]) == 2
    assert ppc.main(["--run", str(run), "--reports", str(tmp_path / "none_ep*.json")]) == 2
    # two runs, one glob each; a missing glob is refused
    assert ppc.main(["--run", str(run), str(run), "--reports", str(rep / "internal_m_long_ep*.json"),
                     str(rep / "internal_m_long_ep2*.json"), "--out", str(out)]) == 0
    assert ppc.main(["--run", str(run), str(run), "--reports", str(rep / "*_ep*.json")]) == 2
