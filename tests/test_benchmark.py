"""OTB protocols: TRE starts and SRE boxes pinned to hand-computed values; pooled scoring,
attributes, cache and external result files."""
import numpy as np
import pytest

from rdt_jax import benchmark as bm
from rdt_jax import metrics, synthetic


def test_matlab_round_halves_away_from_zero():
    np.testing.assert_array_equal(bm.matlab_round([0.5, 1.5, 2.5, -0.5, -2.5, 2.4]),
                                  [1, 2, 3, -1, -3, 2])


def test_tre_starts_hand_computed_100_frames():
    # 100 usable frames: candidates with >= 20 frames left are 1..81 (1-based), E = 81,
    # floor(1 : 81/19 : 81) = 1 5 9 13 18 22 26 30 35 39 43 47 52 56 60 64 69 73 77, then 81
    gt = np.tile([10.0, 20, 30, 40], (100, 1))
    expect = np.array([1, 5, 9, 13, 18, 22, 26, 30, 35, 39, 43, 47, 52, 56, 60, 64, 69, 73,
                       77, 81]) - 1
    np.testing.assert_array_equal(bm.tre_starts(gt), expect)
    assert len(expect) == bm.TRE_SEGMENTS == 20


def test_tre_starts_skip_unusable_boxes_and_short_sequences():
    gt = np.tile([10.0, 20, 30, 40], (40, 1))
    gt[0] = np.nan                      # frame 0 unusable: candidates are frames 1..39
    gt[1, 0] = 0.0                      # x <= 0: the toolkit rejects it as a start too
    # candidates 2..39 (0-based); >= 20 frames left: 2..20 -> E = 19 -> step 1
    # floor(1:1:19) = 1..19 plus 19 -> candidate positions 1..19, 19 -> frames 2..20, 20
    np.testing.assert_array_equal(bm.tre_starts(gt), list(range(2, 21)) + [20])
    # fewer than 20 frames: the first usable frame only (the OPE run)
    np.testing.assert_array_equal(bm.tre_starts(gt[:15]), [2])
    with pytest.raises(bm.BenchmarkError):
        bm.tre_starts(np.full((5, 4), np.nan))


def test_sre_boxes_hand_computed():
    # box x=10 y=20 w=30 h=40 in a 320x240 image; centre (25, 40), bottom-right (39, 59)
    b = bm.sre_boxes([10, 20, 30, 40], (320, 240))
    expect = {
        "left": [7, 20, 30, 40], "right": [13, 20, 30, 40],      # ceil(0.1 * 30) = 3
        "up": [10, 16, 30, 40], "down": [10, 24, 30, 40],        # ceil(0.1 * 40) = 4
        "topLeft": [7, 16, 33, 44], "topRight": [10, 16, 33, 44],
        "bottomLeft": [7, 20, 33, 44], "bottomRight": [10, 20, 33, 44],
        "scale_8": [13, 24, 24, 32], "scale_9": [12, 22, 27, 36],  # 11.5 rounds up to 12
        "scale_11": [9, 18, 33, 44], "scale_12": [7, 16, 36, 48],   # 8.5 -> 9
    }
    assert b.shape == (12, 4)
    for k, row in zip(bm.SRE_SHIFTS, b):
        np.testing.assert_array_equal(row, expect[k], err_msg=k)


def test_sre_boxes_clipped_to_the_image():
    b = dict(zip(bm.SRE_SHIFTS, bm.sre_boxes([1, 1, 30, 40], (35, 240))))
    np.testing.assert_array_equal(b["left"], [1, 1, 30, 40])        # x = -2 -> 1
    np.testing.assert_array_equal(b["scale_12"], [1, 1, 35, 48])     # right edge at W = 35
    with pytest.raises(bm.BenchmarkError):
        bm.sre_box([1, 1, 5, 5], "diagonal", (10, 10))


def _seq(n=60):
    return synthetic.make_sequence(3, n_frames=n, size=(128, 96), target_size=(20, 16))


def test_protocol_runs():
    s = _seq()
    assert [r.start for r in bm.protocol_runs("ope", s)] == [0]
    tre = bm.protocol_runs("TRE", s)
    assert len(tre) == 20 and tre[0].start == 0 and tre[-1].start == 40
    np.testing.assert_allclose(tre[5].init_box, s.gt[tre[5].start])
    sre = bm.protocol_runs("sre", s)
    assert [r.label for r in sre] == list(bm.SRE_SHIFTS) and all(r.start == 0 for r in sre)
    with pytest.raises(bm.BenchmarkError):
        bm.protocol_runs("xyz", s)


def test_score_runs_pools_frames_like_genperfmat():
    gt = np.tile([10.0, 10, 10, 10], (10, 1))
    runs = [bm.Run(0, tuple(gt[0]), "a"), bm.Run(6, tuple(gt[6]), "b")]
    good = gt.copy()                                  # run a: 10 frames, all IoU 1
    bad = gt[6:].copy()
    bad[1:, 0] += 100                                 # run b: 4 frames, 1 (start) good, 3 lost
    sc = bm.score_runs([good, bad], runs, gt, np.ones(10, bool))
    # success at t = 0.5: (10 + 1) / 14 frames; a per-run mean would give (1 + 0.25) / 2
    assert sc.n_scored == 14
    assert sc.success_curve[10] == pytest.approx(11 / 14)
    assert sc.success_curve[20] == 0.0                # strict: IoU 1 > 1 is false
    # a NaN prediction on a valid frame is a failure, not a skipped frame
    nan = gt.copy()
    nan[3:] = np.nan
    sc2 = bm.score_runs([nan], runs[:1], gt, np.ones(10, bool))
    assert sc2.n_scored == 10 and sc2.success_curve[0] == pytest.approx(3 / 10)
    # a run whose only valid frame is its given start box adds no frame
    valid = np.ones(10, bool)
    valid[7:] = False
    sc3 = bm.score_runs([good, bad], runs, gt, valid)
    assert sc3.n_scored == 7 and sc3.success_curve[10] == pytest.approx(7 / 7)


def test_attributes(tmp_path):
    f = tmp_path / "a.csv"
    f.write_text("sequence,IV,OCC,SV\nA,1,0,1\nB,0,1,1\n")
    attrs = bm.load_attributes(f)
    assert attrs == {"A": {"IV", "SV"}, "B": {"OCC", "SV"}}
    mk = lambda a: metrics.SeqScore(a, 0.0, np.full(21, a), np.zeros(51), np.zeros(1), np.zeros(1))
    out = bm.attribute_scores({"A": mk(0.2), "B": mk(0.6)}, attrs)
    assert out["SV"]["auc"] == pytest.approx(0.4) and out["SV"]["sequences"] == ["A", "B"]
    assert out["IV"]["auc"] == pytest.approx(0.2) and out["OCC"]["auc"] == pytest.approx(0.6)
    assert out["LR"]["n_sequences"] == 0 and np.isnan(out["LR"]["auc"])
    bad = tmp_path / "b.csv"
    bad.write_text("name,IV\nA,1\n")
    with pytest.raises(bm.BenchmarkError):
        bm.load_attributes(bad)
    bom = tmp_path / "bom.csv"                      # as a spreadsheet saves it
    bom.write_bytes("sequence,IV,OCC\r\nA,1,0\r\n".encode("utf-8-sig"))
    assert bm.load_attributes(bom) == {"A": {"IV"}}
    for flags in ("inf,0", "2,0", "x,0", "nan,1"):
        bad.write_text(f"sequence,IV,OCC\nA,{flags}\n")
        with pytest.raises(bm.BenchmarkError, match="must be 0 or 1"):
            bm.load_attributes(bad)
    bad.write_bytes(b"sequence,IV\nA\xff\xfe,1\n")
    with pytest.raises(bm.BenchmarkError, match="not a UTF-8 CSV"):
        bm.load_attributes(bad)
    with pytest.raises(bm.BenchmarkError):
        bm.load_attributes(tmp_path / "missing.csv")


class _GTTracker:
    """Replays the ground truth, shifted by ``dx`` after the first frame."""

    def __init__(self, seq, dx=0.0):
        self.seq, self.dx, self.i = seq, dx, 0

    def init(self, frame, box):
        self.i = int(np.flatnonzero(np.all(np.isclose(self.seq.gt, box), axis=1))[0]) \
            if np.any(np.all(np.isclose(self.seq.gt, box), axis=1)) else 0

    def update(self, frame):
        self.i += 1
        return self.seq.gt[self.i] + [self.dx, 0, 0, 0]


def test_cache_roundtrip_key_and_force(tmp_path):
    s = _seq(30)
    cache = bm.ResultCache(tmp_path)
    calls = []

    def make():
        calls.append(1)
        return _GTTracker(s)
    r, cached = bm.cached_run(cache, make, s, "tre", "gt", key="k1")
    assert not cached and len(r.runs) == 19 and len(calls) == 1
    r2, cached = bm.cached_run(cache, make, s, "tre", "gt", key="k1")
    assert cached and len(calls) == 1
    for a, b in zip(r.boxes, r2.boxes):
        np.testing.assert_allclose(a, b)
    assert [u.start for u in r2.runs] == [u.start for u in r.runs]
    assert bm.cached_run(cache, make, s, "tre", "gt", key="k2")[1] is False   # stale key
    assert bm.cached_run(cache, make, s, "tre", "gt", key="k2", force=True)[1] is False
    assert len(calls) == 3
    sc = r2.score(s)
    assert sc.auc == pytest.approx(20 / 21)
    assert cache.trackers() == ["gt"]
    assert cache.load("gt", "ope", s.name) is None


def test_cache_tells_same_named_sequences_apart_and_survives_corrupt_files(tmp_path):
    a, b = _seq(30), _seq(30)
    b.gt = b.gt + 1.0                       # same name, another sequence
    assert a.name == b.name and bm.sequence_digest(a) != bm.sequence_digest(b)
    assert bm.sequence_digest(a) == bm.sequence_digest(_seq(30))
    cache = bm.ResultCache(tmp_path)
    ra, cached = bm.cached_run(cache, lambda: _GTTracker(a), a, "ope", "gt", key="k")
    assert not cached
    rb, cached = bm.cached_run(cache, lambda: _GTTracker(b), b, "ope", "gt", key="k")
    assert not cached                       # not a's boxes
    np.testing.assert_allclose(rb.boxes[0][1:], b.gt[1:])
    p = cache.path("gt", "ope", a.name)
    for junk in (b"", p.read_bytes()[:40]):     # empty (a crash before the write), truncated
        p.write_bytes(junk)
        assert cache.load("gt", "ope", a.name) is None
        assert bm.cached_run(cache, lambda: _GTTracker(a), a, "ope", "gt", key="k")[1] is False


def test_sequence_digest_covers_the_frames_and_odd_cache_files_are_recomputed(tmp_path):
    import cv2
    s = synthetic.make_sequence(2, n_frames=4, size=(64, 48), target_size=(10, 10), name="d")
    synthetic.write_sequence(s, tmp_path / "a" / "d")
    from rdt_jax import datasets
    a = datasets.load_sequence(tmp_path / "a" / "d")
    before = bm.sequence_digest(a)
    import shutil
    shutil.copytree(tmp_path / "a", tmp_path / "b")     # a copy (other times): the same
    assert bm.sequence_digest(datasets.load_sequence(tmp_path / "b" / "d")) == before
    f = a.frames[2]
    cv2.imwrite(str(f), np.full((48, 64, 3), 255, np.uint8))     # another image, same boxes
    assert bm.sequence_digest(datasets.load_sequence(tmp_path / "a" / "d")) != before
    # a result cached with the earlier digest (boxes only) is still used, for those boxes
    cache = bm.ResultCache(tmp_path / "c")
    p = cache.path("gt", "ope", a.name)
    a = datasets.load_sequence(tmp_path / "a" / "d")
    bm.cached_run(cache, lambda: _GTTracker(a), a, "ope", "gt", key="k", force=True)
    z = dict(np.load(p))
    import json
    meta = json.loads(str(z["meta"]))
    meta.pop("digest_revision")
    np.savez(p.with_name("x.npz"), **{**z, "meta": np.asarray(json.dumps(
        {**meta, "sequence_digest": bm.sequence_digest(a, 1)}))})
    p.with_name("x.npz").replace(p)
    assert bm.cached_run(cache, lambda: _GTTracker(a), a, "ope", "gt", key="k")[1] is True
    assert cache.load("gt", "ope", a.name, "k", bm.sequence_digest(a)) is None   # no legacy digest given
    # cache files whose parts disagree, or whose meta is not an object: not results
    bm.cached_run(cache, lambda: _GTTracker(a), a, "ope", "gt", key="k", force=True)
    z = dict(np.load(p))
    for bad in ({"meta": np.asarray("null")}, {"meta": np.asarray("[1, 2]")},
                {"lengths": np.array([len(a) + 3])}, {"starts": np.array([0, 1])}):
        np.savez(p.with_name("x.npz"), **{**z, **bad})
        p.with_name("x.npz").replace(p)
        assert cache.load("gt", "ope", a.name) is None, bad


def test_external_otb_results(tmp_path):
    s = _seq(20)
    (tmp_path / "PubTracker").mkdir()
    np.savetxt(tmp_path / "PubTracker" / f"{s.name}.txt", s.gt, fmt="%.2f", delimiter="\t")
    (tmp_path / "Other").mkdir()
    np.savetxt(tmp_path / "Other" / f"{s.name}_Other.txt", s.gt + 50, fmt="%.2f", delimiter=",")
    res = bm.read_otb_results(tmp_path)
    assert set(res) == {"PubTracker", "Other"} and s.name in res["Other"]
    r = bm.external_result("PubTracker", s.name, res["PubTracker"][s.name])
    assert r.score(s).auc == pytest.approx(20 / 21)
    (tmp_path / "Broken").mkdir()
    (tmp_path / "Broken" / f"{s.name}.txt").write_text("not,a,box\n")
    with pytest.raises(bm.BenchmarkError):
        bm.read_otb_results(tmp_path)


def test_bench_run_keeps_finished_results_on_ctrl_c(tmp_path):
    """experiments/bench.py: Ctrl-C in the middle keeps every finished (tracker, protocol,
    sequence) result in the cache, and a rerun computes only the rest."""
    from experiments import bench
    seqs = [synthetic.make_sequence(k, n_frames=25, size=(96, 72), target_size=(16, 12),
                                    name=f"s{k}") for k in range(3)]
    for s in seqs:
        d = tmp_path / "data" / s.name / "img"
        d.mkdir(parents=True)
        import cv2
        for i in range(len(s)):
            cv2.imwrite(str(d / f"{i + 1:04d}.jpg"), s.frame(i)[:, :, ::-1])
        np.savetxt(tmp_path / "data" / s.name / "groundtruth_rect.txt", s.gt, fmt="%.2f",
                   delimiter=",")
    calls = {"n": 0}

    class Boom(_GTTracker):
        inits = 0

        def init(self, frame, box):
            Boom.inits += 1
            if Boom.inits == 2:          # Ctrl-C while tracking the second sequence
                raise KeyboardInterrupt
            super().init(frame, box)

    def make():
        calls["n"] += 1
        return Boom(seqs[0])
    entry = bench.Entry("fake", "Fake", "ours", "k", make)
    cache = bm.ResultCache(tmp_path / "cache")
    paths = [tmp_path / "data" / s.name for s in seqs]
    with pytest.raises(KeyboardInterrupt):
        bench.run([entry], paths, ["ope"], cache, progress=False)
    assert cache.load("fake", "ope", "s0", "k") is not None
    assert cache.load("fake", "ope", "s1", "k") is None
    assert (tmp_path / "cache" / "fake" / "info.json").is_file()
    out = bench.run([entry], paths, ["ope"], cache, progress=False)    # resumes
    assert [r.sequence for _, r in out[("fake", "ope")]] == ["s0", "s1", "s2"]
    assert Boom.inits == 4                      # s0 came from the cache
    # a sequence that cannot start, or cannot load, is skipped; the others are run
    bad = tmp_path / "data" / "s1" / "groundtruth_rect.txt"
    bad.write_text("nan,nan,nan,nan\n" * 25)
    (tmp_path / "data" / "s2" / "img" / "0001.jpg").write_bytes(b"\xff\xd8 not a jpeg")
    failed = []
    out = bench.run([entry], paths + [tmp_path / "data" / "gone"], ["ope"], cache, progress=False,
                    failed=failed, force=True)
    assert [r.sequence for _, r in out[("fake", "ope")]] == ["s0"]
    assert len(failed) == 3 and "s1" in failed[0] and "0001.jpg" in failed[1] and "gone" in failed[2]


def test_tre_runs_init_on_their_own_start_frame():
    """Each TRE run starts the tracker on its own frame with its box, and updates it on
    every later frame once: a run that ignored ``start`` would init on frame 0."""
    s = _seq(30)
    frames = [np.asarray(s.frame(i)) for i in range(len(s))]

    class Recorder:
        def __init__(self):
            self.log = []

        def _index(self, img):
            return next(i for i, f in enumerate(frames) if np.array_equal(f, img))

        def init(self, img, box):
            self.log.append(["init", self._index(img), tuple(np.asarray(box, float))])

        def update(self, img):
            self.log[-1].append(self._index(img))
            return np.array([1.0, 2.0, 3.0, 4.0])

    rec = Recorder()
    res = bm.run_protocol(rec, s, "tre")
    runs = bm.protocol_runs("tre", s)
    assert len(res.boxes) == len(runs) == len(rec.log) > 10
    for run, boxes, entry in zip(runs, res.boxes, rec.log):
        assert entry[1] == run.start and entry[2] == tuple(s.gt[run.start])
        assert entry[3:] == list(range(run.start + 1, len(s)))      # each later frame once
        assert boxes.shape == (len(s) - run.start, 4)
        np.testing.assert_array_equal(boxes[0], s.gt[run.start])    # the given box first
        np.testing.assert_array_equal(boxes[1:], np.tile([1.0, 2, 3, 4], (len(s) - run.start - 1, 1)))
