"""REINFORCE: sign of the update, discount weights, replay ring buffers, rollout shapes."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rdt_jax import crops, matchers, policy, reinforce, synthetic, tracker
from rdt_jax.config import TrackerConfig


def test_episode_weights_beta():
    mask = jnp.array([True, True, True, False])
    w = reinforce.episode_weights(mask, jnp.array(True), 0.95)
    np.testing.assert_allclose(np.asarray(w), [0.95 ** 2, 0.95, 1.0, 0.0], rtol=1e-6)
    w = reinforce.episode_weights(mask, jnp.array(False), 0.95)
    np.testing.assert_allclose(np.asarray(w), [-0.95 ** 2, -0.95, -1.0, 0.0], rtol=1e-6)


def test_success_criterion_last_20():
    ious = jnp.concatenate([jnp.zeros(30), jnp.full(20, 0.25), jnp.zeros(10)])
    mask = jnp.arange(60) < 50
    assert bool(reinforce.success_of(ious, mask))          # last 20 of 50 decisions: 0.25
    assert not bool(reinforce.success_of(ious, jnp.arange(60) < 60))
    assert not bool(reinforce.success_of(jnp.full(60, 0.19), mask))


def test_success_is_mean_iou_of_the_last_20_at_least_0_2():
    assert (reinforce.LAST_N, reinforce.SUCCESS_IOU) == (20, 0.2)     # SPEC.md
    ones = jnp.ones(25, bool)
    assert bool(reinforce.success_of(jnp.concatenate([jnp.zeros(5), jnp.full(20, 0.201)]), ones))
    assert not bool(reinforce.success_of(jnp.concatenate([jnp.zeros(5), jnp.full(20, 0.199)]), ones))
    # (above: a window of 21 or more would fall under 0.2; here one of 19 or fewer would pass)
    assert not bool(reinforce.success_of(jnp.concatenate([jnp.zeros(6), jnp.full(19, 0.205)]), ones))


def test_success_skips_frames_without_ground_truth():
    # an episode that ends out of view is judged on the last 20 annotated boxes before
    ious = jnp.concatenate([jnp.full(40, 0.9), jnp.full(20, jnp.nan)])
    assert bool(reinforce.success_of(ious, jnp.ones(60, bool)))
    ious = jnp.concatenate([jnp.zeros(30), jnp.full(10, 0.5), jnp.full(5, jnp.nan), jnp.full(10, 0.0)])
    mask = jnp.ones(55, bool)       # last 20 annotated: 10 x 0.5 and 10 x 0.0 -> 0.25
    assert bool(reinforce.success_of(ious, mask))
    assert not bool(reinforce.success_of(ious.at[37:40].set(0.0), mask))       # 7 x 0.5: 0.175
    assert not bool(reinforce.success_of(jnp.full(30, jnp.nan), jnp.ones(30, bool)))


def test_memory_keeps_the_newest_when_one_add_overfills_it():
    mem = reinforce.empty_memory(3, 2)
    mem = reinforce.memory_add(mem, jnp.zeros((6, 2, 31, 31)), jnp.ones((6, 2), bool),
                               jnp.arange(6), jnp.ones(6), jnp.array([1, 1, 0, 1, 1, 1], bool))
    assert int(mem.size) == 3 and sorted(np.asarray(mem.action).tolist()) == [3, 4, 5]


def test_replay_is_drawn_from_earlier_episodes_only():
    """The batch's own decisions are stored after the replay draw: on empty memories an
    update with replay equals one without (before, the one new decision was drawn 40 more
    times), and the decision is in the memory afterwards."""
    opt = reinforce.make_optimizer(0.05)
    fresh = lambda: reinforce.init_train_state(jax.random.PRNGKey(0), opt, pool=4,
                                               capacity_success=8, capacity_failure=8)
    copy = lambda t: jax.tree_util.tree_map(jnp.copy, t)       # update donates its state
    ro = _one_decision_rollout(True)
    a, _ = reinforce.update(fresh(), ro, opt, 0.95, 40, dropout=False)
    b, _ = reinforce.update(fresh(), ro, opt, 0.95, 0, dropout=False)
    for x, y in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params)):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-8)    # zero-weight terms: round-off
    assert int(a.replay.success.size) == 1
    c, _ = reinforce.update(copy(a), ro, opt, 0.95, 40, dropout=False)    # now it is replayed
    d, _ = reinforce.update(copy(a), ro, opt, 0.95, 0, dropout=False)
    assert any(not np.allclose(x, y, rtol=1e-3) for x, y in zip(jax.tree_util.tree_leaves(c.params),
                                                                 jax.tree_util.tree_leaves(d.params)))


def test_replay_wraps_around():
    mem = reinforce.empty_memory(5, 2)
    for k in range(3):
        acts = jnp.arange(3) + 10 * k
        mem = reinforce.memory_add(mem, jnp.zeros((3, 2, 31, 31)), jnp.ones((3, 2), bool), acts,
                                   jnp.ones(3), jnp.array([True, True, True]))
    # 9 decisions into 5 slots: slots hold the last 5 (written in order, wrapping)
    assert int(mem.size) == 5 and int(mem.ptr) == 9 % 5
    assert sorted(np.asarray(mem.action).tolist()) == [11, 12, 20, 21, 22]
    mem2 = reinforce.memory_add(mem, jnp.zeros((3, 2, 31, 31)), jnp.ones((3, 2), bool),
                                jnp.array([7, 8, 9]), jnp.ones(3), jnp.array([False, True, False]))
    assert int(mem2.ptr) == 0 and int(mem2.action[4]) == 8
    _, _, a, w, _ = reinforce.memory_sample(reinforce.empty_memory(4, 2), jax.random.PRNGKey(0), 6)
    assert a.shape == (6,) and float(jnp.abs(w).sum()) == 0.0


def _one_decision_rollout(success: bool):
    maps = jax.random.uniform(jax.random.PRNGKey(4), (1, 1, 4, 31, 31))
    return reinforce.Rollout(maps, jnp.ones((1, 1, 4), bool), jnp.array([[2]]),
                             jnp.ones((1, 1), bool), jnp.zeros((1, 1, 4, 3)), jnp.zeros((1, 1, 4)),
                             jnp.ones((1, 1)),
                             jnp.array([success]))


def test_a_replayed_failure_lowers_the_probability_of_its_action():
    opt = reinforce.make_optimizer(0.05)
    ts = reinforce.init_train_state(jax.random.PRNGKey(0), opt, pool=4, capacity_success=8,
                                    capacity_failure=8)
    ts, _ = reinforce.update(ts, _one_decision_rollout(False), opt, 0.95, 0, dropout=False)
    assert int(ts.replay.failure.size) == 1
    ro = _one_decision_rollout(True)._replace(mask=jnp.zeros((1, 1), bool))   # no fresh decision
    lp = lambda p: float(policy.log_prob(p, ro.maps[0, 0], ro.valid[0, 0], 2))
    before = lp(ts.params)
    ts, _ = reinforce.update(ts, ro, opt, 0.95, 40, dropout=False)       # only the replay acts
    assert lp(ts.params) < before


def test_the_optimiser_is_adagrad():
    import optax
    state = reinforce.make_optimizer(1e-4).init({"w": jnp.zeros(2)})
    assert isinstance(state[0], optax.ScaleByRssState)      # Adagrad's sum of squares


@pytest.mark.parametrize("success", [True, False])
def test_update_sign(success):
    opt = reinforce.make_optimizer(0.05)
    ts = reinforce.init_train_state(jax.random.PRNGKey(0), opt, pool=4, capacity_success=8,
                                    capacity_failure=8)
    ro = _one_decision_rollout(success)
    before = float(policy.log_prob(ts.params, ro.maps[0, 0], ro.valid[0, 0], 2))
    p0 = ts.params
    ts, m = reinforce.update(ts, ro, opt, 0.95, 0, dropout=False)
    after = float(policy.log_prob(ts.params, ro.maps[0, 0], ro.valid[0, 0], 2))
    assert (after > before) if success else (after < before), (before, after)
    mem = ts.replay.success if success else ts.replay.failure
    assert int(mem.size) == 1 and int(mem.action[0]) == 2


def _synthetic_rollout(seed: int, interval: int):
    """A 40-frame synthetic sequence, ncc and a fresh paper policy: the leading arguments
    of ``reinforce.rollout`` (params, frames, gt), then the matcher and the config."""
    seq = synthetic.make_sequence(seed, n_frames=40, size=(128, 96), target_size=(24, 24))
    frames = jnp.asarray(np.stack([seq.frame(i) for i in range(len(seq))]))
    gt = jnp.asarray(seq.gt, jnp.float32)
    params = tracker.Params({}, policy.init_policy(jax.random.PRNGKey(0)))
    return (params, frames, gt), matchers.get("ncc"), TrackerConfig(interval=interval)


def test_rollout_shapes_and_masks():
    head, m, cfg = _synthetic_rollout(5, interval=5)
    ro = reinforce.rollout(*head, jnp.array([0, 10]), jnp.array([31, 20]),
                           jax.random.PRNGKey(1), m, cfg, 30)
    assert ro.maps.shape == (2, 30, 4, 31, 31) and ro.actions.shape == (2, 30)
    assert ro.mask.sum(1).tolist() == [30, 19]
    assert ro.success.shape == (2,) and bool(ro.success.all())   # easy target
    # the pool fills every 5 frames; the chosen template is always a valid one
    v = np.asarray(ro.valid)
    a = np.asarray(ro.actions)
    assert v[0, -1].sum() == 4
    assert all(v[b, t, a[b, t]] for b in range(2) for t in range(30))
    opt = reinforce.make_optimizer()
    ts = reinforce.init_train_state(jax.random.PRNGKey(0), opt, pool=4, capacity_success=100,
                                    capacity_failure=100)
    ts, metrics = reinforce.update(ts, ro, opt)
    assert int(ts.step) == 1 and float(metrics["success_rate"]) == 1.0
    assert int(ts.replay.success.size) > 0 and int(ts.replay.failure.size) == 0


@pytest.mark.exact
def test_rollout_modes_agree_inside_episodes():
    """``mode="map"`` (episodes one by one, padded steps skipped) makes the same decisions
    as the lockstep ``vmap`` inside each episode, and pads the rest with masked zeros."""
    head, m, cfg = _synthetic_rollout(7, interval=4)
    args = (*head, jnp.array([0, 10, 3]), jnp.array([31, 20, 9]), jax.random.PRNGKey(1), m, cfg, 30)
    a = reinforce.rollout(*args, mode="vmap")
    b = reinforce.rollout(*args, mode="map")
    mask = np.asarray(a.mask)
    np.testing.assert_array_equal(np.asarray(b.mask), mask)
    assert mask.sum(1).tolist() == [30, 19, 8]
    np.testing.assert_array_equal(np.asarray(a.actions)[mask], np.asarray(b.actions)[mask])
    for x, y in [(a.maps, b.maps), (a.boxes, b.boxes), (a.template_boxes, b.template_boxes),
                 (a.ious, b.ious), (a.extra, b.extra)]:
        np.testing.assert_allclose(np.asarray(y)[mask], np.asarray(x)[mask], rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(np.asarray(a.success), np.asarray(b.success))
    assert np.all(np.asarray(b.maps)[~mask] == 0) and np.all(np.isnan(np.asarray(b.ious)[~mask]))
    assert reinforce.rollout_mode("auto") in reinforce.ROLLOUT_MODES
    with pytest.raises(ValueError, match="rollout mode"):
        reinforce.rollout(*args, mode="scan")


def test_extended_policy_features_and_net():
    valid = jnp.array([True, True, False, False])
    ages = jnp.array([120, 20, 0, 0])
    boxes = jnp.array([[10.0, 10, 4, 4], [12.0, 10, 4, 4], [0, 0, 1, 1], [0, 0, 1, 1]])
    f = policy.template_features(valid, ages, boxes, 50)
    assert f.shape == (4, 3)
    np.testing.assert_allclose(np.asarray(f[:2]), [[1, 0.24, 1.0], [0, 0.04, 1 / 3]], rtol=1e-5)
    net = policy.PolicyNet(n_extra=3)
    p = policy.init_policy(jax.random.PRNGKey(0), net)
    assert p["Dense_0"]["kernel"].shape == (5 * 5 * 8 + 3, 128)
    maps = jnp.ones((4, 31, 31)) * 0.5
    a = policy.scores(p, maps, net, extra=f)
    b = policy.scores(p, maps, net, extra=f.at[:, 0].set(0.0))
    assert a.shape == (4,) and not np.allclose(a[0], b[0])
    # n_extra 1 and 2 read the first columns of the three (the flag, then the age)
    for k in (1, 2):
        net = policy.PolicyNet(n_extra=k)
        p = policy.init_policy(jax.random.PRNGKey(0), net)
        assert p["Dense_0"]["kernel"].shape == (5 * 5 * 8 + k, 128)
        a = policy.scores(p, maps, net, extra=f)
        assert a.shape == (4,)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(policy.scores(p, maps, net, extra=f.at[:, k:].set(7.0))))
        assert not np.allclose(a[0], policy.scores(p, maps, net, extra=f.at[:, k - 1].set(7.0))[0])


def test_rich_features_compare_each_template_with_the_pool():
    valid = jnp.array([True, True, True, False])
    base = jnp.zeros((4, 3))
    boxes = jnp.array([[10.0, 10, 4, 4], [12.0, 10, 8, 8], [10.0, 10, 2, 8], [0, 0, 1, 1]])
    maps = jnp.zeros((4, 31, 31)).at[0, 3, 3].set(0.5).at[1, 7, 7].set(0.9).at[2, 0, 0].set(0.2)
    maps = maps.at[3, 0, 0].set(5.0)                     # invalid: ignored
    f = np.asarray(policy.rich_features(base, maps, boxes, valid))
    assert f.shape == (4, 7) and np.all(f[:, 6] == 0)                          # no last box
    prev = jnp.array([10.0, 10, 4, 4])
    near = np.asarray(policy.rich_features(base, maps, boxes, valid, prev))[:, 6]
    np.testing.assert_allclose(near[:3], [1.0, 16 / 64, 8 / 24], atol=1e-6)     # IoU with the last box
    np.testing.assert_allclose(f[:3, 3], [0.0, np.log(2.0), 0.0], atol=1e-6)    # sqrt(area ratio)
    np.testing.assert_allclose(f[:3, 4], [0.0, 0.4, -0.3], atol=1e-6)           # peak - initial's
    np.testing.assert_allclose(f[:3, 5], [-0.4, 0.0, -0.7], atol=1e-6)          # peak - highest
    assert np.all(f[3] == 0)
    net = policy.PolicyNet(n_extra=5, softmax=True)
    assert policy.net_features(net, base, maps, boxes, valid).shape == (4, 5)
    assert policy.net_features(policy.PolicyNet(n_extra=3), base, maps, boxes, valid) is base
    with pytest.raises(ValueError, match="give prev"):
        policy.net_features(policy.PolicyNet(n_extra=7), base, maps, boxes, valid)
    assert policy.net_features(policy.PolicyNet(n_extra=7), base, maps, boxes, valid, prev).shape == (4, 7)
    with pytest.raises(ValueError, match="at most"):
        policy.net_features(policy.PolicyNet(n_extra=8), base, maps, boxes, valid)


def test_softmax_policy_stays_finite_on_a_state_with_no_template():
    """A replay draw from an empty memory has no valid slot and weight 0: its loss and
    gradient must be 0, not NaN."""
    net = policy.PolicyNet(n_extra=3, softmax=True)
    p = policy.init_policy(jax.random.PRNGKey(0), net)
    maps, none = jnp.zeros((4, 31, 31)), jnp.zeros((4,), bool)
    g = jax.grad(lambda q: reinforce.reinforce_loss(q, maps, none, 0, 0.0, None, net, False))(p)
    assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(g))
    g = jax.grad(lambda q: jnp.where(False, reinforce.frame_iou_loss(
        q, maps, none, jnp.zeros(4), None, net, False), 0.0))(p)
    assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(g))
    pi = policy.policy_probabilities(jnp.array([0.3, 2.0, 0.0, 0.0]), jnp.array([True, True, False, False]), net)
    np.testing.assert_allclose(np.asarray(pi), np.r_[np.asarray(jax.nn.softmax(jnp.array([0.3, 2.0]))), 0, 0],
                               rtol=1e-6)


def test_tracker_and_rollout_run_a_rich_policy():
    """``n_extra=6``: the tracker feeds the net the rich inputs, and the online update's
    replay memories take their width."""
    seq = synthetic.make_sequence(5, n_frames=14, size=(128, 96), target_size=(24, 24))
    frames = jnp.asarray(np.stack([seq.frame(i) for i in range(len(seq))]))
    gt = jnp.asarray(seq.gt, jnp.float32)
    net = policy.PolicyNet(n_extra=6, softmax=True)
    params = tracker.Params({}, policy.init_policy(jax.random.PRNGKey(0), net))
    ro = reinforce.rollout(params, frames, gt, jnp.array([0]), jnp.array([13]),
                           jax.random.PRNGKey(1), matchers.get("ncc"), TrackerConfig(interval=4), 12, net)
    assert ro.extra.shape == (1, 12, 4, 6)
    opt = reinforce.make_optimizer(1e-2)
    ts = reinforce.init_train_state(jax.random.PRNGKey(2), opt, 4, 20, 20, net)
    ts, met = reinforce.update(ts, ro, opt, 0.95, 4, net)
    assert ts.replay.success.extra.shape == (20, 4, 6) and np.isfinite(float(met["loss"]))


def test_softmax_policy_probabilities_and_gradient_when_saturated():
    valid = jnp.array([True, True, True, False])
    lg = jnp.array([20.0, 21.0, 19.0, 50.0])     # every sigmoid saturated at ~1
    ratio = policy.policy_probabilities(lg, valid, policy.PolicyNet())
    soft = policy.policy_probabilities(lg, valid, policy.PolicyNet(softmax=True))
    np.testing.assert_allclose(np.asarray(ratio), [1 / 3, 1 / 3, 1 / 3, 0], atol=1e-6)
    e = np.exp([20.0, 21.0, 19.0])
    np.testing.assert_allclose(np.asarray(soft), list(e / e.sum()) + [0.0], rtol=1e-5)
    # d log pi_1 / d logit: ~0 for the sigmoid ratio, (onehot - pi) for the softmax
    g_ratio = jax.grad(lambda z: jnp.log(policy.policy_probabilities(z, valid)[1]))(lg)
    g_soft = jax.grad(lambda z: jnp.log(policy.policy_probabilities(
        z, valid, policy.PolicyNet(softmax=True))[1]))(lg)
    assert float(jnp.abs(g_ratio).max()) < 1e-6
    np.testing.assert_allclose(np.asarray(g_soft[:3]), np.array([0, 1, 0]) - e / e.sum(), rtol=1e-4)


def test_peak_gain_policy_starts_as_ml_and_records_its_option(tmp_path):
    """``PolicyNet(peak_gain=g)``: untrained, logit = g · max(map) exactly (last layer
    zero), so argmax pi is the ``ml`` pick; the gain is a trained parameter; the weights
    file records the option and fine-tuning checks it."""
    from rdt_jax import train_policy, weights
    from rdt_jax.errors import InputError
    net = policy.PolicyNet(n_extra=3, softmax=True, peak_gain=10.0)
    p = policy.init_policy(jax.random.PRNGKey(0), net)
    assert float(p["peak_gain"]) == 10.0 and not np.any(np.asarray(p["Dense_1"]["kernel"]))
    peaks = jnp.array([0.5, 0.9, 0.7, 0.2])
    maps = jax.random.uniform(jax.random.PRNGKey(1), (4, 31, 31)) * peaks[:, None, None]
    lg = policy.logits(p, maps, net, extra=jnp.ones((4, 3)))
    np.testing.assert_allclose(np.asarray(lg), 10.0 * np.asarray(maps.max((1, 2))), rtol=1e-5)
    pi = policy.policy_probabilities(lg, jnp.array([True, True, True, False]), net)
    assert int(jnp.argmax(pi)) == 1 and float(pi[3]) == 0.0
    g = jax.grad(lambda q: policy.logits(q, maps, net, extra=jnp.ones((4, 3)))[1])(p)
    assert float(g["peak_gain"]) > 0 and np.any(np.asarray(g["Dense_1"]["kernel"]))
    assert "peak_gain" not in policy.init_policy(jax.random.PRNGKey(0), policy.PolicyNet())
    assert train_policy.policy_kwargs(policy.PolicyNet()) == {"n_extra": 0, "softmax": False}
    kw = train_policy.policy_kwargs(net)
    assert kw == {"n_extra": 3, "softmax": True, "peak_gain": 10.0}
    f = weights.save(tmp_path / "p.npz", "ncc", {}, None, policy_params=p, kind="policy", policy_kwargs=kw)
    assert train_policy.init_policy_params(str(f), net) is not None
    with pytest.raises(InputError, match="policy options"):
        train_policy.init_policy_params(str(f), policy.PolicyNet(n_extra=3, softmax=True))
    # init_gain: untrained, the initial template (extra[:, 0] = 1) wins whatever the maps
    net = policy.PolicyNet(n_extra=3, softmax=True, init_gain=3.0)
    p = policy.init_policy(jax.random.PRNGKey(0), net)
    f3 = policy.template_features(jnp.ones(4, bool), jnp.array([200, 10, 60, 110]), jnp.ones((4, 4)), 50)
    lg = policy.logits(p, maps, net, extra=f3)
    np.testing.assert_allclose(np.asarray(lg), [3.0, 0, 0, 0], atol=1e-6)
    assert train_policy.policy_kwargs(net)["init_gain"] == 3.0
    with pytest.raises(ValueError, match="n_extra"):
        policy.init_policy(jax.random.PRNGKey(0), policy.PolicyNet(init_gain=3.0))


@pytest.mark.parametrize("success", [True, False])
def test_update_sign_softmax_policy(success):
    net = policy.PolicyNet(softmax=True)
    opt = reinforce.make_optimizer(0.05)
    ts = reinforce.init_train_state(jax.random.PRNGKey(0), opt, pool=4, capacity_success=8,
                                    capacity_failure=8, policy_net=net)
    ro = _one_decision_rollout(success)
    before = float(policy.log_prob(ts.params, ro.maps[0, 0], ro.valid[0, 0], 2, net))
    ts, m = reinforce.update(ts, ro, opt, 0.95, 0, policy_net=net, dropout=False)
    after = float(policy.log_prob(ts.params, ro.maps[0, 0], ro.valid[0, 0], 2, net))
    assert (after > before) if success else (after < before), (before, after)


def test_frame_iou_update_moves_pi_towards_the_best_template():
    """The per-frame reward (extension): the expected IoU sum_i pi_i IoU_i rises, and so
    does pi of the best template; a decision where every template agrees has no gradient."""
    opt = reinforce.make_optimizer(0.05)
    ts = reinforce.init_train_state(jax.random.PRNGKey(0), opt, pool=4, capacity_success=8,
                                    capacity_failure=8)
    ro = _one_decision_rollout(True)._replace(
        template_ious=jnp.array([[[0.1, 0.8, 0.3, jnp.nan]]]),
        valid=jnp.array([[[True, True, True, False]]]))
    maps, valid = ro.maps[0, 0], ro.valid[0, 0]
    pi0 = policy.probabilities(policy.scores(ts.params, maps), valid)
    ts, m = reinforce.update_frame_iou(ts, ro, opt, dropout=False)
    pi1 = policy.probabilities(policy.scores(ts.params, maps), valid)
    r = jnp.array([0.1, 0.8, 0.3, 0.0])
    assert float(pi1[1]) > float(pi0[1]) and float(pi1 @ r) > float(pi0 @ r), (pi0, pi1)
    assert float(pi1[3]) == 0.0 and np.isfinite(float(m["loss"]))
    assert int(m["decisions"]) == 1
    # same IoU everywhere (or none valid): zero loss gradient
    g = jax.grad(reinforce.frame_iou_loss)(ts.params, maps, valid, jnp.array([0.5, 0.5, 0.5, 0.0]),
                                           None, train=False)
    assert max(float(jnp.abs(x).max()) for x in jax.tree_util.tree_leaves(g)) == 0.0
    g = jax.grad(reinforce.frame_iou_loss)(ts.params, maps, valid, jnp.full(4, jnp.nan),
                                           None, train=False)
    assert max(float(jnp.abs(x).max()) for x in jax.tree_util.tree_leaves(g)) == 0.0


def test_frame_iou_replay_keeps_past_decisions_in_every_step():
    """``replay_samples`` (``iou_replay``): a rollout's real decisions are stored once
    (``store``), by episode outcome, and a later rollout that carries no signal (every
    template gives the same box) still moves pi towards the stored decision's best template;
    without replay the same step leaves the weights unchanged."""
    opt = reinforce.make_optimizer(0.05)
    ts0 = reinforce.init_train_state(jax.random.PRNGKey(0), opt, pool=4, capacity_success=8,
                                     capacity_failure=8)
    good = _one_decision_rollout(True)._replace(template_ious=jnp.array([[[0.1, 0.8, 0.3, 0.2]]]))
    flat = _one_decision_rollout(True)._replace(template_ious=jnp.full((1, 1, 4), 0.5))
    ts, m = reinforce.update_frame_iou(ts0, good, opt, dropout=False, replay_samples=4)
    assert int(ts.replay.success.size) == 1 and int(ts.replay.failure.size) == 0
    assert int(m["decisions"]) == 1        # the draw precedes the store: nothing past yet
    np.testing.assert_allclose(np.asarray(ts.replay.success.tiou[0]), [0.1, 0.8, 0.3, 0.2])
    ts, _ = reinforce.update_frame_iou(ts, good, opt, dropout=False, replay_samples=4, store=False)
    assert int(ts.replay.success.size) == 1            # not stored twice
    maps, valid = good.maps[0, 0], good.valid[0, 0]
    pi = lambda p: policy.probabilities(policy.scores(p, maps), valid)
    before = float(pi(ts.params)[1])
    with_replay, m = reinforce.update_frame_iou(ts, flat, opt, dropout=False, replay_samples=4)
    assert float(pi(with_replay.params)[1]) > before
    assert int(m["decisions"]) == 1 + 4 + 0            # the batch's one, 4 drawn, none failed
    ts_b = reinforce.init_train_state(jax.random.PRNGKey(0), opt, pool=4, capacity_success=8,
                                      capacity_failure=8)
    p_b = jax.tree_util.tree_map(np.asarray, ts_b.params)   # the step donates its input
    no_replay, _ = reinforce.update_frame_iou(ts_b, flat, opt, dropout=False)
    for a, b in zip(jax.tree_util.tree_leaves(no_replay.params), jax.tree_util.tree_leaves(p_b)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_rollout_records_every_templates_iou():
    seq = synthetic.make_sequence(5, n_frames=30, size=(128, 96), target_size=(24, 24))
    frames = jnp.asarray(np.stack([seq.frame(i) for i in range(len(seq))]))
    gt = jnp.asarray(seq.gt, jnp.float32)
    params = tracker.Params({}, policy.init_policy(jax.random.PRNGKey(0)))
    ro = reinforce.rollout(params, frames, gt, jnp.array([0]), jnp.array([21]),
                           jax.random.PRNGKey(1), matchers.get("ncc"), TrackerConfig(interval=5), 20)
    t = np.asarray(ro.template_ious)
    v = np.asarray(ro.valid)
    assert t.shape == (1, 20, 4)
    assert np.all(np.isnan(t[~v])) and np.all((t[v] >= 0) & (t[v] <= 1))
    # the chosen template's IoU is the tracker's own IoU for that frame
    chosen = np.take_along_axis(t, np.asarray(ro.actions)[..., None], -1)[..., 0]
    np.testing.assert_allclose(chosen, np.asarray(ro.ious), atol=1e-4)
    # every template's box: the chosen one is the tracker's box (x, y, w, h -> cx, cy, w, h)
    tb = np.asarray(ro.template_boxes)
    assert tb.shape == (1, 20, 4, 4)
    got = np.take_along_axis(tb, np.asarray(ro.actions)[..., None, None], 2)[:, :, 0]
    b = np.asarray(ro.boxes)
    np.testing.assert_allclose(got[..., 2:], b[..., 2:], rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(got[..., :2], b[..., :2] + b[..., 2:] / 2, rtol=1e-4, atol=1e-3)


def test_ensemble_logits_are_the_mean_of_its_members_and_load_through_the_tracker(tmp_path):
    """``PolicyNet(members=M)``: stacked parameters, logit = mean of the members' logits
    (so argmax follows the members' consensus, not any one member); ``weights.stack``
    writes such a file from single-policy files, and ``Tracker`` runs it."""
    from rdt_jax import Tracker, weights
    from rdt_jax.errors import InputError
    net = policy.PolicyNet(n_extra=3, softmax=True)
    members = [policy.init_policy(jax.random.PRNGKey(k), net) for k in range(3)]
    maps = jax.random.uniform(jax.random.PRNGKey(7), (4, 31, 31))
    extra = jax.random.uniform(jax.random.PRNGKey(8), (4, 3))
    each = np.stack([np.asarray(policy.logits(p, maps, net, extra=extra)) for p in members])
    assert each.std(0).max() > 1e-3                    # the members disagree
    files = []
    for k, p in enumerate(members):
        files.append(weights.save(tmp_path / f"s{k}.npz", "ncc", {}, None, policy_params=jax.device_get(p),
                                  kind="policy", policy_kwargs={"n_extra": 3, "softmax": True}))
    out = weights.stack(files, tmp_path / "ens.npz")
    meta, _, stacked = weights.load(out)
    assert meta["policy_kwargs"] == {"n_extra": 3, "softmax": True, "members": 3}
    assert meta["ensemble_of"] == ["s0.npz", "s1.npz", "s2.npz"]
    ens = policy.PolicyNet(**meta["policy_kwargs"])
    lg = policy.logits(jax.tree_util.tree_map(jnp.asarray, stacked), maps, ens, extra=extra)
    assert lg.shape == (4,)
    np.testing.assert_allclose(np.asarray(lg), each.mean(0), rtol=1e-5, atol=1e-6)
    # the shapes a fresh ensemble has are the stacked ones (what Tracker checks a file against)
    fresh = policy.init_policy(jax.random.PRNGKey(0), ens)
    assert fresh["Dense_0"]["kernel"].shape == (3,) + members[0]["Dense_0"]["kernel"].shape
    seq = synthetic.make_sequence(3, n_frames=8, size=(160, 120), target_size=(24, 24))
    t = Tracker(matcher="ncc", variant="rdt", pool_size=4, interval=3, policy_weights=str(out))
    boxes = t.track([seq.frame(i) for i in range(8)], seq.gt[0])
    assert boxes.shape == (8, 4) and np.all(np.isfinite(boxes))
    assert t.policy_net.members == 3
    with pytest.raises(InputError, match="already an ensemble"):
        weights.stack([out, out], tmp_path / "x.npz")
    with pytest.raises(InputError, match="no policy"):
        weights.stack([weights.save(tmp_path / "m.npz", "ncc", {}, {"a": np.zeros(2, np.float32)})],
                      tmp_path / "x.npz")


@pytest.mark.exact
def test_rollout_template_starts_cut_the_initial_template_elsewhere():
    """``template_starts``: the initial template comes from another frame, the first box
    from the episode's start. The start itself reproduces the default rollout exactly; an
    earlier frame changes the maps; and the first box is the start's ground truth."""
    head, m, cfg = _synthetic_rollout(5, interval=5)
    params, frames, gt = head
    starts, lengths = jnp.array([20, 30]), jnp.array([8, 8])
    args = (jax.random.PRNGKey(1), m, cfg, 7)
    base = reinforce.rollout(params, frames, gt, starts, lengths, *args)
    same = reinforce.rollout(params, frames, gt, starts, lengths, *args, template_starts=starts)
    for x, y in [(base.maps, same.maps), (base.boxes, same.boxes)]:
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    old = reinforce.rollout(params, frames, gt, starts, lengths, *args,
                            template_starts=jnp.array([0, 30]))
    m0, m1 = np.asarray(old.maps[0, 0, 0]), np.asarray(base.maps[0, 0, 0])
    assert np.abs(m0 - m1).max() > 1e-3                     # episode 0: another template
    np.testing.assert_array_equal(np.asarray(old.maps[1]), np.asarray(base.maps[1]))
    # the pool is the one init_state cuts at frame 0; the search starts at frame 20's box
    st = tracker.init_state(params, frames[0], gt[0], jax.random.PRNGKey(0), m, cfg)
    st20 = tracker.init_state(params, frames[20], gt[20], jax.random.PRNGKey(0), m, cfg)
    run = jax.jit(m.evaluate_pool, static_argnums=(5,))      # eager, it took 13-16 s here
    out = run(params.matcher, tracker.to_float_frame(frames[21]), st20.box, st.pool,
              crops.mean_colour(tracker.to_float_frame(frames[21])), cfg)
    np.testing.assert_allclose(m0, np.asarray(out.maps[0]), rtol=1e-4, atol=1e-4)


def test_template_starts_sampling():
    from rdt_jax.train_policy import Canvas, template_starts
    gt = np.tile(np.array([[5.0, 5, 10, 10]], np.float32), (50, 1))
    gt[10:20] = np.nan                                          # no usable box on 10..19
    c = Canvas("s", None, gt)
    rs = np.random.RandomState(0)
    starts = np.array([25, 25, 25, 40, 20, 5] * 50, np.int32)
    t = template_starts(rs, c, starts, 12)
    assert t.dtype == np.int32 and t.shape == starts.shape
    assert np.all(t <= starts) and np.all(t >= starts - 12)
    assert not np.any((t >= 10) & (t < 20))                     # always on a usable box
    assert set(t[starts == 25]) == set(range(20, 26))           # 13..19 unusable
    assert set(t[starts == 20]) == {8, 9, 20}                   # 10..19 skipped
    assert set(t[starts == 5]) == set(range(0, 6))
    assert len(set(t[starts == 40])) > 5
    assert np.all(template_starts(rs, c, np.array([15], np.int32), 3) == 15)  # none usable: the start
