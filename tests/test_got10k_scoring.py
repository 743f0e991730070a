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


def test_average_overlap_matches_got10k_experiment_got10k(tmp_path):
    """A tiny GOT-10k val set scored by the toolkit's ``ExperimentGOT10k.report`` and by
    ``benchmark.tracked_ious`` + ``metrics.average_overlap``: the same AO and SR per
    sequence and pooled (frame 0 left out, frames with cover 0 left out, frames pooled)."""
    import cv2
    g10 = pytest.importorskip("got10k.experiments.got10k")
    from rdt_jax import benchmark, datasets
    rs = np.random.RandomState(5)
    names, seqs, preds = ["GOT-10k_Val_000001", "GOT-10k_Val_000002"], [], []
    for k, (name, n) in enumerate(zip(names, (12, 7))):
        d = tmp_path / "val" / name
        d.mkdir(parents=True)
        for i in range(n):
            cv2.imwrite(str(d / f"{i + 1:08d}.jpg"), np.full((60, 80, 3), 100, np.uint8))
        gt = np.column_stack([rs.uniform(10, 30, n), rs.uniform(10, 20, n),
                              rs.uniform(10, 30, (n, 2))])
        pred = gt + rs.uniform(-6, 6, (n, 4))        # inside the 80×60 image: no clipping
        cover = rs.randint(0, 9, n)
        cover[0] = 8
        np.savetxt(d / "groundtruth.txt", gt, delimiter=",", fmt="%.4f")
        np.savetxt(d / "cover.label", cover, fmt="%d")
        for f in ("absence", "cut_by_image"):
            np.savetxt(d / f"{f}.label", np.zeros(n), fmt="%d")
        (d / "meta_info.ini").write_text("[METAINFO]\nresolution: (80, 60)\n")
        out = tmp_path / "results" / "GOT-10k" / "ours" / name
        out.mkdir(parents=True)
        np.savetxt(out / f"{name}_001.txt", pred, delimiter=",", fmt="%.4f")
        np.savetxt(out / f"{name}_time.txt", np.full(n, 0.01), fmt="%.3f")   # the report reads it
        seqs.append(datasets.load_sequence(d))
        preds.append(np.loadtxt(out / f"{name}_001.txt", delimiter=","))
    (tmp_path / "val" / "list.txt").write_text("\n".join(names) + "\n")
    exp = g10.ExperimentGOT10k(str(tmp_path), subset="val", result_dir=str(tmp_path / "results"),
                               report_dir=str(tmp_path / "reports"))
    perf = exp.report(["ours"])["ours"]
    tracked = {s.name: benchmark.tracked_ious([p], [benchmark.Run(0, tuple(s.gt[0]), "ope")],
                                              s.gt, s.valid) for s, p in zip(seqs, preds)}
    assert all(0 < len(t) < len(s) for t, s in zip(tracked.values(), seqs))   # some cover 0
    for name, t in tracked.items():
        ours = metrics.average_overlap([t])
        assert ours["ao"] == pytest.approx(perf["seq_wise"][name]["ao"], abs=1e-9)
        assert ours["sr50"] == pytest.approx(perf["seq_wise"][name]["sr"], abs=1e-9)
    ours = metrics.average_overlap(tracked)
    assert ours["ao"] == pytest.approx(perf["overall"]["ao"], abs=1e-9)
    assert ours["sr50"] == pytest.approx(perf["overall"]["sr"], abs=1e-9)
