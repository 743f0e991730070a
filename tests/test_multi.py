"""Several targets of one video in one compiled step: ``tracker.init_states`` /
``tracker.step_many`` and ``MultiTracker``."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rdt_jax import InputError, MultiTracker, Tracker, metrics, synthetic, tracker

pytestmark = pytest.mark.exact        # a target's boxes are a Tracker's, bit for bit


@pytest.fixture(scope="module")
def seq():
    return synthetic.make_sequence(7, n_frames=12, size=(200, 150), motion="walk", speed=3.0,
                                   target_size=(28, 28))


@pytest.fixture(scope="module")
def frames(seq):
    return [seq.frame(i) for i in range(len(seq))]


def _boxes(seq):
    g = seq.gt[0]
    return [g, g + np.array([40.0, 30.0, 6.0, -4.0]), g + np.array([-30.0, 20.0, 0.0, 0.0])]


CFG = dict(matcher="ncc", variant="ml", interval=4, pool_size=3)


@pytest.mark.parametrize("batch", ["map", "vmap"])
def test_each_target_gets_the_boxes_it_gets_alone(seq, frames, batch):
    """ncc, ml, K = 4: every target's boxes (admissions included) are those of a Tracker
    tracking it alone, in both batch modes; the target that is the synthetic object is
    tracked well."""
    boxes = _boxes(seq)
    alone = np.stack([Tracker(**CFG).track(frames, b) for b in boxes], 1)
    mt = MultiTracker(**CFG, batch=batch)
    got = mt.track(frames, boxes)
    assert got.shape == (len(frames), 3, 4) and len(mt) == 3
    np.testing.assert_array_equal(got, alone)
    np.testing.assert_array_equal(np.asarray(mt.state.valid.sum(axis=1)), [3, 3, 3])  # at 4, 8
    assert metrics.evaluate_sequence(got[:, 0], seq.gt, seq.valid).auc > 0.5


def test_a_target_does_not_depend_on_the_others(seq, frames):
    boxes = _boxes(seq)
    two = MultiTracker(matcher="ncc", variant="single").track(frames, boxes[:2])
    one = MultiTracker(matcher="ncc", variant="single").track(frames, boxes[1:2])
    np.testing.assert_array_equal(two[:, 1], one[:, 0])
    assert not np.array_equal(two[:, 0], two[:, 1])


def test_step_many_shapes_and_admission_at_k(seq, frames):
    t = Tracker(**{**CFG, "interval": 3})
    boxes = jnp.asarray(np.stack(_boxes(seq)), jnp.float32)
    st = tracker.init_states(t.params, jnp.asarray(frames[0]), boxes, jax.random.PRNGKey(0),
                             t.matcher, t.config)
    assert st.box.shape == (3, 4) and st.valid.shape == (3, 3) and st.frame_index.shape == (3,)
    np.testing.assert_array_equal(np.asarray(st.valid.sum(1)), [1, 1, 1])
    for i in range(1, 4):
        st, out, info = tracker.step_many(t.params, st, jnp.asarray(frames[i]), t.matcher,
                                          t.config, None, t.policy_net, "vmap")
        assert out.shape == (3, 4) and info.maps.shape == (3, 3, 31, 31)
        assert info.chosen.shape == (3,) and info.boxes.shape == (3, 3, 4)
        # slots fill at frame 3 (K = 3), for every target at once
        np.testing.assert_array_equal(np.asarray(st.valid.sum(1)), [1 + (i >= 3)] * 3)
    # oracle: each target picks by its own row of gt_boxes. Two targets on the same object
    # have the same per-template boxes (which do not depend on the ground truth); give
    # target 0 the box of slot 1 and target 1 that of slot 0, and each must pick its slot
    oc = t.config.replace(variant="oracle")
    two = tracker.init_states(t.params, jnp.asarray(frames[0]), boxes[:1].repeat(2, 0),
                              jax.random.PRNGKey(0), t.matcher, oc)
    for i in range(1, 4):
        two, _, info = tracker.step_many(t.params, two, jnp.asarray(frames[i]), t.matcher, oc,
                                         jnp.asarray(seq.gt[i:i + 1].repeat(2, 0), jnp.float32),
                                         t.policy_net)
    fr = jnp.asarray(frames[4])
    _, _, info = tracker.step_many(t.params, two, fr, t.matcher, oc, jnp.zeros((2, 4)), t.policy_net)
    b = np.asarray(info.boxes)
    assert np.array_equal(b[0], b[1]) and not np.array_equal(b[0, 0], b[0, 1])
    gt = tracker.cxcywh_to_xywh(info.boxes[np.arange(2), np.array([1, 0])])
    for mode in tracker.BATCH_MODES:
        _, _, info = tracker.step_many(t.params, two, fr, t.matcher, oc, gt, t.policy_net, mode)
        np.testing.assert_array_equal(np.asarray(info.chosen), [1, 0])
    with pytest.raises(ValueError, match="batch mode"):
        tracker.step_many(t.params, st, jnp.asarray(frames[4]), t.matcher, t.config, None,
                          t.policy_net, "loop")


def test_oracle_reads_one_ground_truth_box_per_target(seq, frames):
    """Each target's oracle reads its own row of ``gt_boxes``: target 1's ground truth is
    the real one shifted, and each target's boxes are those of a one-target oracle run."""
    gts = [seq.gt, seq.gt + np.array([40.0, 30.0, 0.0, 0.0])]
    cfg = dict(matcher="ncc", variant="oracle", interval=4, pool_size=2)
    alone = [Tracker(**cfg).track(frames[:10], g[0], gt=g) for g in gts]
    mt = MultiTracker(**cfg)
    got = mt.track(frames[:10], [g[0] for g in gts], gt=np.stack(gts, 1))
    for k in range(2):
        np.testing.assert_array_equal(got[:, k], alone[k])
    mt.init(frames[0], [seq.gt[0], seq.gt[0]])
    mt.warm_up(frames[1])                       # compiles, leaves the state as it was
    assert int(mt.state.frame_index[0]) == 0
    with pytest.raises(InputError, match="pass gt_boxes"):
        mt.update(frames[1])
    with pytest.raises(InputError, match=r"gt_boxes must be \(2, 4\)"):
        mt.update(frames[1], gt_boxes=seq.gt[1])
    with pytest.raises(InputError, match="gt has 3 rows for 10 frames"):
        mt.track(frames[:10], [seq.gt[0], seq.gt[0]], gt=np.stack(gts, 1)[:3])


def test_bad_input_is_one_line_naming_the_target(seq, frames):
    mt = MultiTracker(matcher="ncc", variant="ml")
    with pytest.raises(RuntimeError, match="before update"):
        mt.update(frames[0])
    with pytest.raises(InputError, match="empty"):
        mt.init(frames[0], [])
    with pytest.raises(InputError, match="list of"):
        mt.init(frames[0], 3.0)
    with pytest.raises(InputError, match=r"wrap one box in a list"):
        mt.init(frames[0], seq.gt[0])
    with pytest.raises(InputError, match="target 1: box has NaN"):
        mt.init(frames[0], [seq.gt[0], [np.nan, 1, 2, 3]])
    with pytest.raises(InputError, match="target 0: .*outside"):
        mt.init(frames[0], [[1000, 1000, 5, 5]])
    assert mt.state is None and len(mt) == 0
    with pytest.raises(InputError, match="unknown batch mode"):
        MultiTracker(matcher="ncc", batch="loop")
    with pytest.raises(InputError, match="not both"):
        MultiTracker(matcher="ncc", tracker=mt.tracker)
    with pytest.warns(UserWarning, match="target.s. 1 smaller than min_size"):
        mt.init(frames[0], [seq.gt[0], [10, 10, 2, 2]])


def test_from_pretrained_and_batch_auto():
    mt = MultiTracker.from_pretrained(matcher="ncc")
    assert mt.config.variant == "single" and "ncc" in mt.description
    assert mt.batch == tracker.batch_mode("auto") == ("map" if jax.default_backend() == "cpu" else "vmap")
    with pytest.raises(ValueError, match="unknown batch mode"):
        tracker.batch_mode("loop")


def test_boxes_of_several_targets_are_written_and_drawn(tmp_path):
    from rdt_jax import evaluation, visualize
    evaluation.write_boxes(tmp_path / "none.txt", np.zeros((0, 4)))
    assert (tmp_path / "none.txt").read_text() == ""
    b = np.array([[[1, 2, 3, 4], [5, 6, 7, 8]], [[1.5, 2, 3, 4], [5, 6.25, 7, 8]]])   # (N=2, M=2, 4)
    evaluation.write_boxes(tmp_path / "b.txt", b)
    np.testing.assert_allclose(np.loadtxt(tmp_path / "b.txt", delimiter=","), b.reshape(2, 8))
    img = visualize.draw(np.zeros((60, 80, 3), np.uint8), [[5, 30, 10, 10], [50, 30, 20, 20]])
    red = (img[..., 2] == 255) & (img[..., 1] == 0)
    assert red[30:41, 5].all() and red[30:51, 50].all()      # the left edges of both boxes
    assert not red[:, 30:45].any()                            # nothing between them


@pytest.mark.parametrize("batch", ["map", "vmap"])
def test_targets_added_and_removed_mid_video(seq, frames, batch):
    """A target added at frame 3 gets the boxes a Tracker started there gives, admitting
    templates every K of its own frames (K = 4: at its frames 4 and 8, i.e. video frames 7
    and 11, while the first targets admit at 4 and 8); removing one leaves the others'
    boxes as they were."""
    boxes = _boxes(seq)
    alone0 = Tracker(**CFG).track(frames, boxes[0])
    alone1 = Tracker(**CFG).track(frames, boxes[1])
    late = Tracker(**CFG).track(frames[3:], boxes[2])
    mt = MultiTracker(**CFG, batch=batch)
    mt.init(frames[0], boxes[:2])
    assert mt.ids == (0, 1)
    got = {0: [boxes[0]], 1: [boxes[1]], 2: []}
    for i in range(1, len(frames)):
        out = mt.update(frames[i])
        assert out.shape == (len(mt), 4)
        for tid, row in zip(mt.ids, out):
            got[tid].append(row)
        if i == 3:
            assert mt.add(frames[3], boxes[2]) == 2 and mt.ids == (0, 1, 2) and mt.info is None
            got[2].append(boxes[2])
            n_valid = lambda: np.asarray(mt.state.valid.sum(axis=1)).tolist()
        if i == 4:
            assert n_valid() == [2, 2, 1]      # targets 0 and 1 admitted at 4, target 2 not
        if i == 7:
            assert n_valid() == [2, 2, 2]      # target 2 at its own frame 4
        if i == 9:
            mt.remove(1)
            assert mt.ids == (0, 2)
    np.testing.assert_array_equal(np.stack(got[0]), alone0)
    np.testing.assert_array_equal(np.stack(got[1]), alone1[:10])
    np.testing.assert_array_equal(np.stack(got[2]), late)
    assert np.asarray(mt.state.frame_index).tolist() == [len(frames) - 1, len(frames) - 4]


def test_add_without_init_remove_all_and_bad_ids(seq, frames):
    mt = MultiTracker(matcher="ncc", variant="single")
    with pytest.raises(RuntimeError, match="init"):
        mt.update(frames[0])
    with pytest.raises(InputError, match="no target 0"):
        mt.remove(0)
    with pytest.raises(InputError):
        mt.add(frames[0], (10, 10, 0, 5))          # a flat box: nothing started
    assert len(mt) == 0 and mt.state is None
    assert mt.add(frames[0], seq.gt[0]) == 0
    np.testing.assert_array_equal(mt.update(frames[1])[0],
                                  Tracker(matcher="ncc", variant="single").track(frames[:2], seq.gt[0])[1])
    with pytest.raises(InputError, match=r"no target 5; the targets are \[0\]"):
        mt.remove(5)
    mt.remove(0)
    assert len(mt) == 0 and mt.ids == ()
    assert mt.update(frames[2]).shape == (0, 4)    # no targets: nothing tracked, no error
    assert mt.add(frames[2], seq.gt[2]) == 1       # ids are never reused
    assert mt.update(frames[3]).shape == (1, 4)
    for bad in (True, 1.0, "1"):
        with pytest.raises(InputError, match="no target"):
            mt.remove(bad)
    mt.init(frames[0], [seq.gt[0]])
    assert mt.ids == (0,)
    with pytest.raises(InputError):
        mt.init(frames[0], [seq.gt[0], (0, 0, 0, 0)])   # a failed init leaves no targets ...
    assert mt.add(frames[0], seq.gt[0]) == 0             # ... and restarts the ids
    with pytest.warns(UserWarning, match="target.s. 1 smaller"):
        assert mt.add(frames[0], (10, 10, 2, 2)) == 1    # the warning names the added id


def test_oracle_and_warm_up_after_every_target_is_removed(seq, frames):
    mt = MultiTracker(matcher="ncc", variant="oracle")
    mt.init(frames[0], [seq.gt[0]])
    mt.remove(0)
    mt.warm_up(frames[1])
    assert mt.update(frames[1]).shape == (0, 4)          # no gt_boxes needed for no targets


def test_run_targets_starts_each_target_on_its_own_frame(seq, frames):
    """``evaluation.run_targets``: target k from frame ``starts[k]`` (zeros before), the
    boxes a Tracker started there gives; a start on an unreadable frame moves to the next
    frame, with a warning; bad starts are ValueErrors."""
    from rdt_jax import datasets, evaluation

    class Holey:                           # seq with frame ``bad`` unreadable
        name, gt, bad = seq.name, seq.gt, 3

        def __len__(self):
            return len(frames)

        def frame(self, i):
            if i == self.bad:
                raise datasets.FrameError(f"{i:04d}.jpg")
            return frames[i]

    class Counted(MultiTracker):
        warmed = 0

        def warm_up(self, image):          # compiles the step for a new number of targets
            Counted.warmed += 1
            return super().warm_up(image)

    boxes = _boxes(seq)
    res = evaluation.run_targets(Counted(**CFG), seq, boxes, [0, 5, 0])
    assert Counted.warmed == 2            # frames 0 and 5, untimed
    assert res.boxes.shape == (len(frames), 3, 4) and (res.boxes[:5, 1] == 0).all()
    np.testing.assert_array_equal(res.boxes[:, 0], Tracker(**CFG).track(frames, boxes[0]))
    np.testing.assert_array_equal(res.boxes[:, 2], Tracker(**CFG).track(frames, boxes[2]))
    np.testing.assert_array_equal(res.boxes[5:, 1], Tracker(**CFG).track(frames[5:], boxes[1]))
    assert len(res.times) == len(frames) - 1
    with pytest.warns(UserWarning, match=r"frame 4: .*target\(s\) 2 start on the next frame"):
        res = evaluation.run_targets(MultiTracker(**CFG), Holey(), boxes[:2], [0, 3])
    assert res.bad_frames == [3] and (res.boxes[:4, 1] == 0).all()
    np.testing.assert_array_equal(res.boxes[3, 0], res.boxes[2, 0])      # the last box kept
    np.testing.assert_array_equal(res.boxes[4, 1], boxes[1])
    Holey.bad = len(frames) - 1            # a start on the last frame, which cannot be read
    with pytest.warns(UserWarning) as rec:
        res = evaluation.run_targets(MultiTracker(**CFG), Holey(), boxes[:2], [0, len(frames) - 1])
    said = [str(w.message) for w in rec]
    assert len(said) == 2 and "next frame" not in said[0] and "target(s) 2 never started" in said[1]
    assert (res.boxes[:, 1] == 0).all()
    with pytest.raises(ValueError, match="outside the sequence's frames"):
        evaluation.run_targets(MultiTracker(**CFG), seq, boxes[:1], [len(frames)])
    with pytest.raises(ValueError, match="2 boxes, 1 start frames"):
        evaluation.run_targets(MultiTracker(**CFG), seq, boxes[:2], [0])


def test_run_targets_stops_each_target_after_its_end_frame(seq, frames):
    """``ends[k]``: target k is tracked through that frame, then removed (zeros after);
    the others keep the boxes a Tracker alone gives; each change of the number of targets
    is compiled untimed; a target whose frames are all unreadable never starts."""
    from rdt_jax import datasets, evaluation

    class Counted(MultiTracker):
        warmed = 0

        def warm_up(self, image):
            Counted.warmed += 1
            return super().warm_up(image)

    boxes = _boxes(seq)
    n = len(frames)
    res = evaluation.run_targets(Counted(**CFG), seq, boxes, [0, 2, 0], ends=[None, 5, 3])
    assert Counted.warmed == 4            # added at 0 and 2; fewer at 4 and at 6
    np.testing.assert_array_equal(res.boxes[:, 0], Tracker(**CFG).track(frames, boxes[0]))
    np.testing.assert_array_equal(res.boxes[2:6, 1], Tracker(**CFG).track(frames[2:6], boxes[1]))
    np.testing.assert_array_equal(res.boxes[:4, 2], Tracker(**CFG).track(frames[:4], boxes[2]))
    assert (res.boxes[:2, 1] == 0).all() and (res.boxes[6:, 1] == 0).all() and (res.boxes[4:, 2] == 0).all()
    assert len(res.times) == n - 1
    # every target ended: the frames after read zeros, and a later start still works
    res = evaluation.run_targets(MultiTracker(**CFG), seq, boxes[:2], [0, 4], ends=[2, None])
    assert (res.boxes[3:, 0] == 0).all() and (res.boxes[3, 1] == 0).all()
    np.testing.assert_array_equal(res.boxes[4:, 1], Tracker(**CFG).track(frames[4:], boxes[1]))

    class Holey:                           # frames 2 and 3 unreadable
        name, gt = seq.name, seq.gt

        def __len__(self):
            return n

        def frame(self, i):
            if i in (2, 3):
                raise datasets.FrameError(f"{i:04d}.jpg")
            return frames[i]

    with pytest.warns(UserWarning) as rec:
        res = evaluation.run_targets(MultiTracker(**CFG), Holey(), boxes[:2], [0, 2], ends=[None, 3])
    said = [str(w.message) for w in rec]
    assert any("target 2 never started (no readable frame among its frames 3-4, counted from 1)" in w
               for w in said), said
    assert not any("start on the next frame" in w for w in said if "frame 4:" in w), said  # its last frame
    assert (res.boxes[:, 1] == 0).all()

    class Counting(Holey):                 # every frame readable; counts the reads
        reads = 0

        def frame(self, i):
            Counting.reads += 1
            return frames[i]

    res = evaluation.run_targets(MultiTracker(**CFG), Counting(), boxes[:2], [0, 1], ends=[2, 1])
    assert Counting.reads == 3 and res.boxes.shape == (n, 2, 4)        # nothing read after frame 2
    assert (res.boxes[3:] == 0).all() and len(res.times) == 2
    with pytest.raises(ValueError, match="end frame 1 is not in the target's frames 2"):
        evaluation.run_targets(MultiTracker(**CFG), seq, boxes[:1], [2], ends=[1])
    with pytest.raises(ValueError, match=f"end frame {n} is not in"):
        evaluation.run_targets(MultiTracker(**CFG), seq, boxes[:1], [0], ends=[n])
