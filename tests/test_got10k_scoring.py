"""Our OTB scoring agrees with the got10k toolkit's ``ExperimentOTB.report`` to 1e-6 on
the same result files (got10k is optional: ``pip install got10k``)."""
import numpy as np
import pytest

from rdt_jax import evaluation, metrics, synthetic

otb_mod = pytest.importorskip("got10k.experiments.otb",
                              reason="got10k is not installed (optional: pip install got10k)")


class _Dataset:
    """What ``ExperimentOTB.report`` iterates: ``(img_files, anno)`` pairs + ``seq_names``."""

    def __init__(self, seqs):
        self.seqs = seqs
        self.seq_names = [s.name for s in seqs]

    def __len__(self):
        return len(self.seqs)

    def __iter__(self):
        return iter([(None, s.gt) for s in self.seqs])


def test_scores_match_got10k_experiment_otb(tmp_path):
    import matplotlib
    matplotlib.use("Agg")
    rs = np.random.RandomState(0)
    seqs = [synthetic.make_sequence(k, n_frames=n, size=(160, 120), target_size=(24, 20))
            for k, n in ((1, 40), (2, 75), (3, 23))]
    exp = object.__new__(otb_mod.ExperimentOTB)      # no dataset download: set what report reads
    exp.dataset = _Dataset(seqs)
    exp.result_dir = str(tmp_path / "results")
    exp.report_dir = str(tmp_path / "reports")
    exp.nbins_iou, exp.nbins_ce = 21, 51
    ours = []
    for s in seqs:
        boxes = s.gt + rs.normal(0, 6, s.gt.shape) * [1, 1, 0.5, 0.5]   # a noisy tracker
        boxes[-5:, 0] += 80                                            # and a drift
        f = tmp_path / "results" / "noisy" / f"{s.name}.txt"
        evaluation.write_boxes(f, boxes)
        ours.append(metrics.evaluate_sequence(evaluation.read_boxes(f), s.gt, s.valid))
    perf = exp.report(["noisy"])["noisy"]
    agg = metrics.aggregate(ours)
    assert abs(perf["overall"]["success_score"] - agg["auc"]) < 1e-6
    assert abs(perf["overall"]["precision_score"] - agg["precision20"]) < 1e-6
    np.testing.assert_allclose(perf["overall"]["success_curve"], agg["success_curve"], atol=1e-6)
    np.testing.assert_allclose(perf["overall"]["precision_curve"], agg["precision_curve"], atol=1e-6)
    for s, sc in zip(seqs, ours):
        w = perf["seq_wise"][s.name]
        assert abs(w["success_score"] - sc.auc) < 1e-6
        assert abs(w["precision_score"] - sc.precision20) < 1e-6
    assert 0.2 < agg["auc"] < 0.8          # a test that can fail: neither perfect nor lost


def test_average_overlap_matches_got10k_experiment_got10k():
    g10 = pytest.importorskip("got10k.experiments.got10k")
    rs = np.random.RandomState(3)
    ious = rs.uniform(0, 1, 500)
    ious[::7] = 0.5                                 # ties at the threshold
    ao, sr, _, _ = g10.ExperimentGOT10k._evaluate(None, ious, np.zeros(0))
    ours = metrics.average_overlap([ious[:200], ious[200:]])
    assert ours["ao"] == pytest.approx(ao, abs=1e-12) and ours["sr50"] == pytest.approx(sr, abs=1e-12)
