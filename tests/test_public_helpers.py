"""Direct tests of public helpers that other tests reach only indirectly, if at all: shapes,
signs and values against hand-computed expectations (in the comments). Kept fast: no
network is trained, no frame is tracked (``track_auc``'s tracking loop is replaced by
hand-made results)."""
import json
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from rdt_jax import (api, benchmark, cli, datasets, evaluation, matchers, metrics, pairs,
                     policy, policy_bank, report, synthetic, train_matching, train_policy, weights)
from rdt_jax.matchers import nanotrack
from rdt_jax.errors import InputError

REPO = Path(__file__).resolve().parents[1]
PNG = b"\x89PNG\r\n\x1a\n"


def _png(path):
    data = Path(path).read_bytes()
    return data[:8] == PNG and len(data) > 1000


# =============================================================================== policy_bank
def _peak_bank():
    """Two decisions of three slots; each map is zero but for one peak (slot peaks below)."""
    peaks = np.array([[0.2, 0.9, 0.5],     # decision 0: all valid, highest peak slot 1
                      [0.3, 0.1, 0.8]])    # decision 1: slot 2 (highest) invalid -> slot 0
    maps = np.zeros((2, 3, 31, 31), np.float16)
    for k in range(2):
        for n in range(3):
            maps[k, n, 4 + n, 7] = peaks[k, n]
    valid = np.array([[True, True, True], [True, True, False]])
    tiou = np.array([[0.1, 0.6, 0.3], [0.7, 0.2, np.nan]], np.float32)
    extra = np.zeros((2, 3, 3), np.float32)
    return policy_bank.Bank(maps, valid, extra, tiou, np.array(["s", "s"]),
                            np.ones((2, 3, 4), np.float32))


def _gain_params(net):
    """Zero weights but the gains (``peak_gain``, ``init_gain``: the net's own constants):
    logit = peak_gain * max(map) + init_gain * extra[0], exactly. (Built from the shapes:
    a real ``init_policy`` costs seconds of compilation on a slow CPU.)"""
    shapes = jax.eval_shape(lambda k: policy.init_policy(k, net), jax.random.PRNGKey(0))
    pp = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), shapes)
    for name in ("peak_gain", "init_gain"):
        if name in pp:
            pp[name] = jnp.asarray(getattr(net, name), jnp.float32)
    return pp


def test_policy_choice_is_argmax_over_valid_slots_by_peak():
    b = _peak_bank()
    net = policy.PolicyNet(n_extra=3, peak_gain=1.0)
    got = policy_bank.policy_choice(_gain_params(net), b, net)
    assert got.shape == (2,) and np.issubdtype(got.dtype, np.integer)
    assert got.tolist() == [1, 0]
    assert policy_bank.policy_choice(_gain_params(net), b, net, chunk=1).tolist() == [1, 0]


def test_policy_choice_sign_negative_gain_picks_lowest_peak():
    b = _peak_bank()
    net = policy.PolicyNet(n_extra=3, peak_gain=-1.0)
    # decision 0: lowest peak 0.2 at slot 0; decision 1: lowest valid 0.1 at slot 1
    assert policy_bank.policy_choice(_gain_params(net), b, net).tolist() == [0, 1]


def test_policy_choice_reads_given_extra_not_the_banks():
    b = _peak_bank()
    net = policy.PolicyNet(n_extra=3, init_gain=2.0)
    pp = _gain_params(net)
    ex = np.zeros((2, 3, 3), np.float32)
    ex[0, 2, 0] = 1.0                     # logit = 2 * extra[0]: decision 0 -> slot 2
    ex[1, 1, 0] = 1.0                     # decision 1 -> slot 1
    assert policy_bank.policy_choice(pp, b, net, extra=ex).tolist() == [2, 1]
    b2 = policy_bank.Bank(b.maps, b.valid, ex, b.tiou, b.seq, b.boxes)
    assert policy_bank.policy_choice(pp, b2, net).tolist() == [2, 1]


def test_policy_iou_hand_computed():
    b = _peak_bank()
    net = policy.PolicyNet(n_extra=3, peak_gain=1.0)
    # choices [1, 0] -> IoUs 0.6 and 0.7
    assert policy_bank.policy_iou(b, _gain_params(net), net) == pytest.approx(0.65)
    neg = policy.PolicyNet(n_extra=3, peak_gain=-1.0)
    # choices [0, 1] -> IoUs 0.1 and 0.2
    assert policy_bank.policy_iou(b, _gain_params(neg), neg) == pytest.approx(0.15)
    assert policy_bank.choice_iou(b, _gain_params(net), net)["policy"] == pytest.approx(0.65)


# =============================================================================== train_matching
def _matching_config():
    from conftest import load_module
    return load_module(REPO / "experiments/configs/matching.py").get_config()


def test_pair_options_takes_known_fields_and_sets_augment():
    cfg = ml_collections.ConfigDict({"pairs": {"sigma": 2.0, "max_gap": 7, "not_an_option": 3,
                                               "augment": True}})
    o = train_matching.pair_options(cfg, augment=False)
    assert isinstance(o, pairs.PairOptions)
    assert o.sigma == 2.0 and o.max_gap == 7 and o.augment is False
    assert o.p_still == pairs.PairOptions().p_still            # untouched fields: defaults
    assert train_matching.pair_options(cfg).augment is True


def test_matching_config_holds_the_papers_numbers():
    import optax
    from rdt_jax.matchers.ycnn import YCNNMatcher
    c = _matching_config()
    assert (c.batch_size, c.learning_rate, c.pairs.sigma) == (64, 1e-4, 1.5)    # SPEC.md
    assert YCNNMatcher().dropout_rate == 0.2                                    # keep 0.8
    assert isinstance(train_matching._adam(1e-4).init({"w": np.zeros(2)})[0], optax.ScaleByAdamState)


def test_pair_options_of_the_matching_config():
    cfg = _matching_config()
    o = train_matching.pair_options(cfg)
    for k, v in dict(cfg.pairs).items():
        if hasattr(o, k) and k != "augment":
            assert getattr(o, k) == v, k


@pytest.mark.parametrize("value, want", [("", ()), (None, ()), ("head", ("head",)),
                                         (" features, head ,,", ("features", "head"))])
def test_trainable_keys(value, want):
    assert train_matching.trainable_keys(ml_collections.ConfigDict({"trainable": value})) == want


def test_trainable_keys_missing_is_all():
    assert train_matching.trainable_keys({}) == ()


class _StubMatcher:
    """template -> its sum; pool entry -> sum + 10 * ref; search -> itself; logits ->
    search[..., 0] * template entry; records (train, rng) of every call."""

    def __init__(self):
        self.calls = []

    def embed_template(self, params, t, train=False, rng=None):
        self.calls.append(("template", train, rng))
        return t.sum()

    def pool_embed(self, params, t, ref=None, train=False, rng=None):
        self.calls.append(("pool", train, rng))
        return t.sum() + (0.0 if ref is None else 10.0 * ref)

    def embed_search(self, params, s, train=False, rng=None):
        self.calls.append(("search", train, rng))
        return s

    def logits(self, params, te, se, train=False, rng=None):
        self.calls.append(("logits", train, rng))
        return se[..., 0] * te


def test_pair_logits_wiring_hand_computed():
    m = _StubMatcher()
    t = jnp.ones((2, 2, 3))                                  # sum 12
    s = jnp.arange(4 * 4 * 3, dtype=jnp.float32).reshape(4, 4, 3)
    z = train_matching.pair_logits(m, {}, t, s, None, False)
    assert z.shape == (4, 4)
    np.testing.assert_allclose(np.asarray(z), 12.0 * np.asarray(s[..., 0]))
    assert [c[0] for c in m.calls] == ["template", "search", "logits"]
    assert all(c[1] is False and c[2] is None for c in m.calls)
    # with a reference: pool_embed(template, pool_embed(ref)) = 12 + 10 * 24 = 252
    m = _StubMatcher()
    z = train_matching.pair_logits(m, {}, t, s, None, False, ref=2 * t)
    np.testing.assert_allclose(np.asarray(z), 252.0 * np.asarray(s[..., 0]))
    assert [c[0] for c in m.calls] == ["pool", "pool", "search", "logits"]


def test_pair_logits_splits_the_key_three_ways_and_passes_train():
    m = _StubMatcher()
    rng = jax.random.PRNGKey(3)
    train_matching.pair_logits(m, {}, jnp.ones((2, 2, 3)), jnp.ones((4, 4, 3)), rng, True)
    want = jax.random.split(rng, 3)
    got = [c[2] for c in m.calls]
    assert len(got) == 3 and all(c[1] is True for c in m.calls)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))


def test_pair_logits_on_ncc_peaks_where_the_template_was_cut():
    m = matchers.get("ncc")                                 # template 32, search 64, map 31
    search = jnp.asarray(np.random.RandomState(0).uniform(0, 255, (64, 64, 3)), jnp.float32)
    f = jax.jit(lambda t, x: train_matching.pair_logits(m, None, t, x, None, False))
    z = np.asarray(f(search[16:48, 16:48], search))
    assert z.shape == (31, 31)
    # the crop's centre is the search's: offset 16 of 33, cell 15 of 31; NCC 1 there gives
    # a positive logit (the antialiased resize blurs it to ~2), ~0 elsewhere (NCC ~0 on
    # noise, confidence 0.5); a sign flip would make the centre the minimum
    assert np.unravel_index(z.argmax(), z.shape) == (15, 15)
    assert z.max() > 1.5 and abs(float(np.median(z))) < 0.3


def _static_sequence(seed, name, n=5):
    return synthetic.make_sequence(seed, n_frames=n, size=(128, 96), target_size=(24, 24),
                                   motion="static", name=name)


class _FakeTracker:
    def __init__(self, matcher=None, variant=None, params=None, **overrides):
        self.matcher, self.variant, self.params, self.overrides = matcher, variant, params, overrides


def test_track_auc_hand_computed(monkeypatch):
    a, b = _static_sequence(1, "a"), _static_sequence(2, "b")
    seen = []

    def fake_run(trk, seq, init_box=None):
        seen.append((trk.matcher, trk.variant, trk.overrides, np.asarray(init_box)))
        boxes = np.asarray(seq.gt, np.float64).copy()
        if seq.name == "b":
            boxes += [100.0, 0, 0, 0]        # IoU 0 and centre error 100 px after frame 0
        times = np.full(len(seq) - 1, 0.01)
        times[0] = 5.0                         # the first update compiles: not counted
        return evaluation.RunResult(seq.name, boxes, times, [])

    monkeypatch.setattr(api, "Tracker", _FakeTracker)          # no network, no tracking
    monkeypatch.setattr(evaluation, "run_sequence", fake_run)
    r = train_matching.track_auc("ncc", None, [a, b], {"pool_size": 2}, variant="single")
    assert [s[:3] for s in seen] == [("ncc", "single", {"pool_size": 2})] * 2
    np.testing.assert_allclose(seen[0][3], a.gt[0])
    # a: perfect, AUC 20/21 (the t = 1 point is 0); b: only frame 0 (set to gt) succeeds,
    # 1/5 of the 20 points below 1: 4/21; P@20 1 and 1/5
    assert r["auc"] == pytest.approx((20 / 21 + 4 / 21) / 2)
    assert r["precision20"] == pytest.approx(0.6)
    assert r["fps"] == pytest.approx(100.0)
    assert r["sequences"] == {"a": round(20 / 21, 4), "b": round(4 / 21, 4)}


def test_track_auc_hands_the_matcher_params_to_the_tracker(monkeypatch):
    made = []

    class Stop(Exception):
        pass

    def record(*a, **k):
        made.append(_FakeTracker(*a, **k))
        raise Stop

    monkeypatch.setattr(api, "Tracker", record)
    with pytest.raises(Stop):
        train_matching.track_auc("xcorr", {"w": np.ones(2, np.float32)}, [])
    p = made[0].params
    assert made[0].variant == "ml" and made[0].overrides == {}
    assert p.policy is None and isinstance(p.matcher["w"], jax.Array)
    np.testing.assert_array_equal(np.asarray(p.matcher["w"]), np.ones(2))


def test_plot_curves_writes_png(tmp_path):
    log = tmp_path / "metrics.jsonl"
    recs = [{"kind": "train", "step": s, "loss": 1.0 / s} for s in (1, 2, 3)]
    recs += [{"kind": "val", "step": 2, "val_err_box": 0.4, "train_err_box": 0.3},
             {"kind": "track", "step": 2, "setting": "pool4", "auc": 0.5},
             {"kind": "track", "step": 3, "setting": "pool4", "auc": 0.6},
             {"kind": "baseline", "setting": "pool4", "auc": 0.45}]
    log.write_text("\n".join(json.dumps(r) for r in recs) + "\n{cut line\n")
    out = tmp_path / "sub" / "curve.png"
    assert train_matching.plot_curves(log, out) == out
    assert _png(out)


def test_plot_curves_without_records_writes_nothing(tmp_path):
    out = tmp_path / "curve.png"
    assert train_matching.plot_curves(tmp_path / "missing.jsonl", out) is None
    (tmp_path / "empty.jsonl").write_text("")
    assert train_matching.plot_curves(tmp_path / "empty.jsonl", out) is None
    assert not out.exists()


# =============================================================================== train_policy
@pytest.mark.parametrize("kind", ["colour", "rotation"])
def test_check_drift_kind_accepts(kind):
    assert train_policy.check_drift_kind(kind) == kind


@pytest.mark.parametrize("kind", ["color", "Colour", "", "rotate"])
def test_check_drift_kind_rejects_naming_the_kinds(kind):
    with pytest.raises(ValueError, match=r"drift_kind must be one of colour, rotation, not " + repr(kind)):
        train_policy.check_drift_kind(kind)


def test_matcher_params_from_a_weights_file(tmp_path):
    m = matchers.get("xcorr")
    ref = m.export_params(m.init_params(jax.random.PRNGKey(3)))
    p = weights.save(tmp_path / "w.npz", "xcorr", {}, ref)
    got = train_policy.matcher_params(m, str(p))
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(ref)
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(ref)):
        assert a.dtype == np.float32 and a.shape == b.shape
        np.testing.assert_array_equal(a, np.asarray(b, np.float32))
    with pytest.raises(InputError, match="is for matcher 'xcorr', not 'ncc'"):
        train_policy.matcher_params(matchers.get("ncc"), str(p))
    bad = weights.save(tmp_path / "bad.npz", "xcorr", {}, {"g": {"w": np.full((2, 3), 1.5)}})
    with pytest.raises(InputError, match="bad.npz"):                 # arrays of another net
        train_policy.matcher_params(m, str(bad))


def test_matcher_params_prefers_pretrained_then_shipped():
    sentinel = {"pre": 1}
    m = types.SimpleNamespace(name="xcorr", learned=True, pretrained_params=lambda: sentinel)
    assert train_policy.matcher_params(m) is sentinel
    shipped = weights.load(REPO / "rdt_jax" / "weights" / "xcorr.npz")[1]
    got = train_policy.matcher_params(types.SimpleNamespace(name="xcorr", learned=True))
    assert sorted(got) == sorted(shipped)
    for x, y in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(shipped)):
        np.testing.assert_array_equal(x, y)


def test_matcher_params_untrained():
    learned = types.SimpleNamespace(name="no_such_matcher", learned=True)
    with pytest.raises(ValueError, match="no_such_matcher has no trained weights"):
        train_policy.matcher_params(learned)
    fixed = types.SimpleNamespace(name="no_such_matcher", learned=False, init_params=lambda k: k)
    np.testing.assert_array_equal(np.asarray(train_policy.matcher_params(fixed)),
                                  np.asarray(jax.random.PRNGKey(0)))


# =============================================================================== weights / api
def _npy_file(tmp_path):
    p = tmp_path / "plain.npz"              # a .npy array under an .npz name
    with open(p, "wb") as f:
        np.save(f, np.zeros(3))
    return p


def test_is_foreign_npz(tmp_path):
    np.savez(tmp_path / "foreign.npz", a=np.zeros(2))
    assert weights.is_foreign_npz(tmp_path / "foreign.npz") is True
    assert weights.is_foreign_npz(nanotrack.default_weights_path()) is True    # the docstring's example
    ours = weights.save(tmp_path / "ours.npz", "ncc", {}, {"w": np.zeros(2)})
    assert weights.is_foreign_npz(ours) is False
    assert weights.is_foreign_npz(str(REPO / "rdt_jax/weights/policy_ncc.npz")) is False
    (tmp_path / "junk.npz").write_bytes(b"not a zip at all")
    assert weights.is_foreign_npz(tmp_path / "junk.npz") is False
    assert weights.is_foreign_npz(tmp_path / "missing.npz") is False
    assert weights.is_foreign_npz(tmp_path) is False                            # a folder


def test_is_foreign_npz_of_a_npy_file_is_false(tmp_path):
    assert weights.is_foreign_npz(_npy_file(tmp_path)) is False


def test_weights_matcher(tmp_path):
    assert api.weights_matcher(None) is None and api.weights_matcher("") is None
    p = weights.save(tmp_path / "w.npz", "xcorr_nano", {}, {"w": np.zeros(2)})
    assert api.weights_matcher(p) == "xcorr_nano"
    assert api.weights_matcher(str(p)) == "xcorr_nano"
    assert api.weights_matcher(REPO / "rdt_jax/weights/policy_ncc.npz") == "ncc"
    assert api.weights_matcher(tmp_path / "missing.npz") is None
    np.savez(tmp_path / "foreign.npz", a=np.zeros(2))
    assert api.weights_matcher(tmp_path / "foreign.npz") is None
    (tmp_path / "junk.npz").write_bytes(b"junk")
    assert api.weights_matcher(tmp_path / "junk.npz") is None


def test_weights_matcher_of_a_npy_file_is_none(tmp_path):
    assert api.weights_matcher(_npy_file(tmp_path)) is None
    with pytest.raises(InputError, match="not an .npz"):
        weights.load(_npy_file(tmp_path))


# =============================================================================== report
def test_tracker_info_defaults_and_file(tmp_path):
    cache = benchmark.ResultCache(tmp_path)
    assert report.tracker_info(cache, "mine") == {"name": "mine", "label": "mine",
                                                  "kind": "unknown", "description": "", "key": ""}
    d = tmp_path / "a_b"                    # "a/b" is stored as a_b
    d.mkdir()
    (d / "info.json").write_text(json.dumps({"label": "Mine v2", "kind": "ours", "name": 5,
                                             "description": None, "other": "x", "key": "abc"}))
    assert report.tracker_info(cache, "a/b") == {"name": "5", "label": "Mine v2",
                                                 "kind": "ours", "description": "", "key": "abc"}


@pytest.mark.parametrize("text, match", [("{not json", "not valid JSON"),
                                         ('["a list"]', "must hold a JSON object")])
def test_tracker_info_bad_file(tmp_path, text, match):
    (tmp_path / "t").mkdir()
    (tmp_path / "t" / "info.json").write_text(text)
    with pytest.raises(benchmark.BenchmarkError, match=match):
        report.tracker_info(benchmark.ResultCache(tmp_path), "t")


def test_line_styles_hand_computed():
    s = report.line_styles({"b": "peer", "A": "peer", "zed": "ours", "c": "external"})
    # ours first, then case-insensitive names: zed, A, b, c
    assert list(s) == ["zed", "A", "b", "c"]
    assert s["zed"] == {"color": "#d62728", "linestyle": "-", "linewidth": 2.8}
    assert s["A"] == {"color": "#1f77b4", "linestyle": "--", "linewidth": 1.6}
    assert s["b"] == {"color": "#2ca02c", "linestyle": "-.", "linewidth": 1.6}
    assert s["c"] == {"color": "#ff7f0e", "linestyle": ":", "linewidth": 1.6}
    assert report.line_styles({}) == {}


def test_line_styles_44_distinct_then_repeat():
    s = report.line_styles({f"t{i:02d}": "peer" for i in range(45)})
    pairs_ = [(v["color"], v["linestyle"]) for v in s.values()]
    assert len(set(pairs_[:44])) == 44
    assert pairs_[44] == pairs_[0]


def _entry(tracker, kind, auc, seqs=("a", "b"), missing=()):
    n = len(metrics.IOU_THRESHOLDS)
    curve = np.full(n, auc)
    sc = {s: None for s in seqs if s not in missing}
    return report.Entry(tracker, "ope", tracker.upper(), kind, tuple(seqs), sc,
                        {s: "not computed" for s in missing},
                        {"auc": auc, "precision20": auc, "success_curve": curve})


def test_plot_attributes_writes_png_and_ranks(tmp_path):
    sv = {"low": _entry("low", "peer", 0.3), "high": _entry("high", "ours", 0.7),
          "part": _entry("part", "peer", 0.9, missing=("b",))}
    per = {"SV": {"name": "scale variation", "sequences": ["a", "b"], "evaluated": ["a", "b", "c"],
                  "entries": sv},
           "BC": {"name": "background clutter", "sequences": [], "evaluated": ["a", "b", "c"],
                  "entries": {"low": _entry("low", "peer", 0.3, seqs=())}}}
    out = tmp_path / "attributes.png"
    drawn = report.plot_attributes(per, out)
    assert list(drawn) == list(benchmark.ATTRIBUTES)
    assert drawn["SV"] == ["high", "low"]             # best AUC first, incomplete left out
    assert drawn["BC"] == [] and drawn["IV"] == []
    assert _png(out)


# =============================================================================== cli
def test_machine_string(monkeypatch):
    monkeypatch.setattr(cli.platform, "processor", lambda: "Some CPU")
    monkeypatch.setattr(cli.platform, "machine", lambda: "x86_64")
    monkeypatch.setattr(cli.platform, "system", lambda: "Linux")
    monkeypatch.setattr(cli.os, "cpu_count", lambda: 2)
    assert cli.machine_string() == "Some CPU, 2 CPUs, Linux"
    monkeypatch.setattr(cli.platform, "processor", lambda: "")
    assert cli.machine_string() == "x86_64, 2 CPUs, Linux"


# =============================================================================== nanotrack
def test_arch_config_hand_written_and_json_able():
    c = nanotrack.arch_config()
    assert c == {"format": "rdt_jax.nanotrack/1", "stem": 16, "head": [48, 8, 96, 6],
                 "backbone": [[3, 0, 16, 2, "relu", 8, True, False],
                              [3, 72, 24, 2, "relu", 0, False, False],
                              [3, 88, 24, 1, "relu", 0, False, True],
                              [5, 96, 40, 2, "hswish", 24, False, False],
                              [5, 240, 40, 1, "hswish", 64, False, True],
                              [5, 240, 40, 1, "hswish", 64, False, True],
                              [5, 120, 48, 1, "hswish", 32, False, False],
                              [5, 144, 48, 1, "hswish", 40, False, True]]}
    assert json.loads(json.dumps(c)) == c
    with np.load(nanotrack.default_weights_path(), allow_pickle=False) as z:
        stored = json.loads(str(z["__config__"]))
    assert {k: stored[k] for k in c} == c


def test_flatten_params():
    x, y, z = np.zeros(1), np.ones(2), np.full(3, 2.0)
    flat = nanotrack.flatten_params({"a": {"b": x, "c": {"d": y}}, "e": z, 1: {"f": x}})
    assert list(flat) == ["a/b", "a/c/d", "e", "1/f"]
    assert flat["a/b"] is x and flat["a/c/d"] is y and flat["e"] is z
    assert list(nanotrack.flatten_params({"k": {"w": y}}, "p")) == ["p/k/w"]
    from flax.core import FrozenDict
    assert list(nanotrack.flatten_params(FrozenDict({"k": {"w": y}}))) == ["k/w"]


def test_init_nanotrack_params_shapes():
    tree = jax.eval_shape(nanotrack.init_nanotrack_params, jax.random.PRNGKey(0))
    s = {k: (v.shape, v.dtype) for k, v in nanotrack.flatten_params(tree).items()}
    assert sorted(tree) == ["backbone", "head"]
    assert all(d == jnp.float32 for _, d in s.values())
    assert s["backbone/stem/kernel"][0] == (3, 3, 3, 16)
    assert s["backbone/block8/project/kernel"][0] == (144, 48)
    assert s["head/kernel/kernel"][0] == (2, 48, 48)            # (cls, reg) x 48 -> 48
    assert s["head/ca_fc1/kernel"][0] == (2, 64, 64)            # 8 x 8 template positions
    assert s["head/cls_pred/kernel"][0] == (96, 2) and s["head/reg_pred/kernel"][0] == (96, 4)
    for size in (112, 129):                     # 7x7 and 9x9 template features
        with pytest.raises(ValueError, match="takes 8x8"):
            nanotrack.init_nanotrack_params(jax.random.PRNGKey(0), template_size=size)


# =============================================================================== pairs
def test_matplotlib_stills_rgb_uint8():
    import matplotlib
    import matplotlib.image as mpimg
    stills = pairs.matplotlib_stills()
    assert isinstance(stills, list)
    p = Path(matplotlib.get_data_path()) / "sample_data" / "grace_hopper.jpg"
    if not p.is_file():
        assert stills == []
        pytest.skip("this matplotlib ships no grace_hopper.jpg")
    assert len(stills) == 1
    img = stills[0]
    assert img.shape == (600, 512, 3) and img.dtype == np.uint8
    ref = mpimg.imread(p).astype(np.int16)                      # RGB
    assert np.abs(img - ref).mean() < 2 < np.abs(img[..., ::-1] - ref).mean()


GEO = pairs.Geometry(template_size=16, search_size=32, map_size=31, template_context=1.0,
                     search_factor=2.0, map_span=0.5)


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("seqs") / "tiny"
    synthetic.write_sequence(_static_sequence(5, "tiny", n=6), d)
    return d


def test_load_sources_shapes_and_values(seq_dir):
    opts = pairs.PairOptions()
    # R = max(0.5 * 2 * 1.25 * (1 + 0.5 * 0.9), 0.5 * 2) + 0.05 = 1.8625;
    # px_per_box = max(16 / 2, 32 / 2) = 16; P = ceil(2 * 1.8625 * 16) = ceil(59.6) = 60
    cache, stills = pairs.load_sources([seq_dir], GEO, opts, still_every=2, synthetic=1,
                                       synthetic_frames=3, threads=1)
    assert cache.radius == pytest.approx(1.8625) and cache.size == 60
    assert cache.regions.shape == (9, 60, 60, 3) and cache.regions.dtype == np.uint8
    assert cache.boxes.shape == (9, 4) and cache.fills.shape == (9, 3) and cache.fills.dtype == np.float32
    assert cache.seq_start.tolist() == [0, 6] and cache.seq_len.tolist() == [6, 3]
    assert cache.frame_index.tolist() == [0, 1, 2, 3, 4, 5, 0, 1, 2]
    assert cache.names == ["tiny", "synthetic_10000"]
    gt = datasets.load_sequence(seq_dir).gt
    np.testing.assert_allclose(cache.boxes[:6, :2], gt[:, :2] + gt[:, 2:] / 2)   # centre form
    np.testing.assert_allclose(cache.boxes[:6, 2:], gt[:, 2:])
    # stills: frames 0, 2, 4 of the real sequence (128 x 96, kept) + grace_hopper (shrunk)
    n_extra = len(pairs.matplotlib_stills())
    assert len(stills) == 3 + n_extra
    assert all(im.shape == (96, 128, 3) and im.dtype == np.uint8 for im in stills.images[:3])
    if n_extra:
        assert max(stills.images[3].shape[:2]) == 320
    capped, _ = pairs.load_sources([seq_dir], GEO, opts, max_region=32, extra_stills=False,
                                   threads=1)
    assert capped.size == 32 and capped.regions.shape == (6, 32, 32, 3)


def test_load_sources_without_stills_or_sources(seq_dir):
    cache, stills = pairs.load_sources([seq_dir], GEO, pairs.PairOptions(p_still=0.0), threads=1)
    assert stills is None and len(cache) == 6
    assert pairs.load_sources([], GEO, pairs.PairOptions(), extra_stills=False) == (None, None)


def test_load_sources_cache_dir_round_trip(seq_dir, tmp_path):
    opts = pairs.PairOptions()
    a, sa = pairs.load_sources([seq_dir], GEO, opts, extra_stills=False, threads=1, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("*/done"))) == 1
    b, sb = pairs.load_sources([seq_dir], GEO, opts, extra_stills=False, threads=1, cache_dir=tmp_path)
    assert isinstance(b.regions, np.memmap)
    np.testing.assert_array_equal(np.asarray(b.regions), a.regions)
    np.testing.assert_array_equal(b.boxes, a.boxes)
    assert b.names == a.names and b.size == a.size and b.radius == a.radius
    assert len(sb) == len(sa) and all(np.array_equal(x, y) for x, y in zip(sb.images, sa.images))


# =============================================================================== runs
def test_run_folders_checkpoint_and_resume_check(tmp_path):
    import ml_collections
    from rdt_jax import runs
    cfg = ml_collections.ConfigDict({"lr": 0.1, "episodes": 4, "seqs": ("a", "b")})
    assert not runs.has_checkpoint(tmp_path / "ckpt")
    (tmp_path / "config.json").write_text(cfg.to_json())
    other = ml_collections.ConfigDict({"lr": 0.5, "episodes": 8, "seqs": ("a",)})
    runs.check_resume(tmp_path, other, ["episodes"], "ckpt")      # no checkpoint: afresh
    (tmp_path / "ckpt" / "tmp_3").mkdir(parents=True)               # unfinished: not one
    assert not runs.has_checkpoint(tmp_path / "ckpt")
    (tmp_path / "ckpt" / "3").mkdir()
    assert runs.has_checkpoint(tmp_path / "ckpt")
    with pytest.raises(InputError, match=r"started with lr=0.1 \(now 0.5\), seqs=\['a', 'b'\] \(now \['a'\]\)"):
        runs.check_resume(tmp_path, other, ["episodes"], "ckpt")
    runs.check_resume(tmp_path, ml_collections.ConfigDict({"lr": 0.1, "episodes": 8, "seqs": ("a", "b")}),
                      ["episodes"], "ckpt")                          # only a resumable key differs
    # a key newer than the run: its config.json lacks it, and it was made with the old value
    newer = ml_collections.ConfigDict({"lr": 0.1, "episodes": 4, "seqs": ("a", "b"), "flip": 0.5})
    runs.check_resume(tmp_path, newer, ["episodes"], "ckpt")        # not told: not compared
    with pytest.raises(InputError, match=r"started with flip=0.0 \(now 0.5\)"):
        runs.check_resume(tmp_path, newer, ["episodes"], "ckpt", {"flip": 0.0})
    newer.flip = 0.0
    runs.check_resume(tmp_path, newer, ["episodes"], "ckpt", {"flip": 0.0})
    # a nested key (dotted): a run whose pairs lack it resumes only with its old value
    (tmp_path / "config.json").write_text(ml_collections.ConfigDict(
        {"lr": 0.1, "pairs": {"sigma": 1.5}}).to_json())
    nested = ml_collections.ConfigDict({"lr": 0.1, "pairs": {"sigma": 1.5, "power": 2.0}})
    with pytest.raises(InputError, match=r"started with pairs=\{'sigma': 1.5, 'power': 0.0\}"):
        runs.check_resume(tmp_path, nested, [], "ckpt", {"pairs.power": 0.0})
    nested.pairs.power = 0.0
    runs.check_resume(tmp_path, nested, [], "ckpt", {"pairs.power": 0.0})
    runs.check_resume(tmp_path, nested, [], "ckpt", {"pairs.power": 0.0, "other.x": 1})  # no such dict
    # a key older runs had and the config no longer has (policy: validation_sequences)
    (tmp_path / "config.json").write_text(ml_collections.ConfigDict(
        {"lr": 0.1, "gone": ("x",)}).to_json())
    runs.check_resume(tmp_path, ml_collections.ConfigDict({"lr": 0.1}), [], "ckpt")
    with pytest.raises(InputError, match=r"lr=0.1 \(now 0.2\)"):
        runs.check_resume(tmp_path, ml_collections.ConfigDict({"lr": 0.2}), [], "ckpt")


def test_truncate_log_drops_records_past_the_step(tmp_path):
    from rdt_jax import runs
    f = tmp_path / "log.jsonl"
    f.write_text('{"update": 1}\n{"update": 2}\nnot json\n{"update": 3, "x": 1}\n{"other": 9}\n')
    runs.truncate_log(f, 2, "update")
    assert f.read_text() == '{"update": 1}\n{"update": 2}\nnot json\n{"other": 9}\n'
    runs.truncate_log(tmp_path / "missing.jsonl", 0)          # no file: nothing to do


def test_restore_refuses_other_shapes_before_reading_anything(tmp_path):
    """``runs.restore``: a checkpoint whose stored shapes differ from the target's is refused
    from its metadata, and orbax's restore (whose abandoned reads print tracebacks when a
    shape does not fit) is never called; a fitting one restores."""
    import orbax.checkpoint as ocp
    from rdt_jax import runs
    mngr = ocp.CheckpointManager(tmp_path / "ckpt", options=ocp.CheckpointManagerOptions(create=True))
    mngr.save(3, args=ocp.args.StandardSave({"a": np.arange(3.0, dtype=np.float32), "b": np.zeros((2, 2))}))
    mngr.wait_until_finished()
    calls = []
    real = mngr.restore
    mngr.restore = lambda *a, **k: calls.append(1) or real(*a, **k)
    got, why = runs.restore(mngr, 3, ocp.args.StandardRestore({"a": np.zeros(4, np.float32), "b": np.zeros((2, 2))}))
    assert got is None and why == "stored shape (3,) where this config has (4,)" and not calls
    got, why = runs.restore(mngr, 3, ocp.args.StandardRestore({"a": np.zeros(3, np.float32)}))
    assert got is None and why == "it stores 2 arrays, this config has 1" and not calls
    got, why = runs.restore(mngr, 3, ocp.args.StandardRestore({"a": np.zeros(3, np.float32), "b": np.zeros((2, 2))}))
    assert why is None and calls == [1]
    np.testing.assert_array_equal(got["a"], [0.0, 1.0, 2.0])
    mngr.close()


def test_reports_write_strict_json_with_null_for_nothing_scored(tmp_path):
    """``evaluation.write_json`` and the experiments' ``write_json`` (peers.py and
    internal_comparison.py reports) write a NaN score as ``null``: strict JSON."""
    import sys
    sys.path.insert(0, str(REPO / "experiments"))
    from common import write_json
    obj = {"auc": float("nan"), "fps": np.float32(np.inf), "n": np.int64(3),
           "per_sequence": [{"auc": np.float64(0.5)}, (float("-inf"), 1.0)], "name": "a"}
    want = {"auc": None, "fps": None, "n": 3, "per_sequence": [{"auc": 0.5}, [None, 1.0]], "name": "a"}
    assert evaluation.strict_json(obj) == want
    assert obj["auc"] != obj["auc"]                       # the input is left as it was
    for write in (evaluation.write_json, write_json):
        p = tmp_path / write.__module__ / "r.json"
        write(p, obj)
        text = p.read_text()
        assert "NaN" not in text and "Infinity" not in text
        assert json.loads(text, parse_constant=lambda c: pytest.fail(c)) == want


def test_run_folder_checks_name_the_bad_setting_file_or_frame(tmp_path):
    """``runs``' checks and the experiments' ``load_config`` / ``one_line_errors``: a
    non-finite setting (nested too), a run's ``config.json`` that is not JSON, a config file
    that does not run or is of the other kind, and a corrupt frame are each one line."""
    import sys
    import ml_collections as mlc
    from rdt_jax import runs
    sys.path.insert(0, str(REPO / "experiments"))
    from common import load_config, one_line_errors
    runs.check_finite_settings(mlc.ConfigDict({"lr": 1e-4, "n": 3, "pairs": {"sigma": 1.5}}))
    with pytest.raises(InputError, match="pairs.sigma must be a finite number, got nan"):
        runs.check_finite_settings(mlc.ConfigDict({"lr": 1e-4, "pairs": {"sigma": float("nan")}}))
    with pytest.raises(InputError, match="^lr must be a finite number, got -inf$"):
        runs.check_finite_settings({"lr": float("-inf")})
    assert runs.all_finite({"a": np.ones(3), "b": np.arange(2), "c": 1.0})
    assert not runs.all_finite({"a": np.array([1.0, np.nan])}) and not runs.all_finite([np.inf])
    assert runs.kept(None, "step").startswith("no checkpoint was saved yet")
    assert runs.kept(7, "update").startswith("the checkpoint of update 7 ")
    # a run folder with a checkpoint whose config.json was cut short: refused, not skipped
    (tmp_path / "run" / "ckpt" / "3").mkdir(parents=True)
    (tmp_path / "run" / "config.json").write_text('{"lr": 0.0')
    cfg = mlc.ConfigDict({"lr": 0.01})
    with pytest.raises(InputError, match="config.json is not the JSON object of the run's settings"):
        runs.check_resume(tmp_path / "run", cfg, (), "ckpt")
    (tmp_path / "run" / "config.json").write_text('{"lr": 0.01}')
    runs.check_resume(tmp_path / "run", cfg, (), "ckpt")          # the same settings: fine
    # config files
    (tmp_path / "noget.py").write_text("x = 1\n")
    (tmp_path / "broken.py").write_text("def get_config(:\n")
    (tmp_path / "notes.txt").write_text("x\n")
    for path, msg in ((tmp_path / "noget.py", r"does not give a config through get_config\(\) \(AttributeError"),
                      (tmp_path / "broken.py", r"does not give a config through get_config\(\) \(SyntaxError"),
                      (tmp_path / "notes.txt", "is not a Python file"),
                      (REPO / "experiments/configs/matching_smoke.py", "lacks lr, episodes: is it a policy config")):
        with pytest.raises(InputError, match=msg):
            load_config(str(path), [], want=("lr", "episodes"))
    assert load_config(str(REPO / "experiments/configs/policy_smoke.py"), [], want=("lr", "episodes")).lr > 0

    @one_line_errors
    def main():
        raise datasets.FrameError("truncated or corrupt JPEG: x/0005.jpg")
    assert main() == 2


def test_run_sequence_names_the_frame_of_a_size_change_and_leaves_its_time_out():
    """A frame of another size: the tracker's warning is raised again with the sequence and
    the frame, and that update (a compilation, for ours) does not count towards fps."""
    import time
    import warnings
    from rdt_jax import evaluation

    class Sized:
        def __init__(self):
            self.size = None

        def init(self, image, box):
            self.size, self.box = image.shape[:2], np.asarray(box, float)

        def update(self, image):
            if image.shape[:2] != self.size:
                warnings.warn("frame size changed")
                self.size = image.shape[:2]
                time.sleep(0.05)                  # as a compile would
            return self.box

    class Seq:
        name = "mixed"
        gt = np.tile([[2.0, 2.0, 4.0, 4.0]], (6, 1))

        def __len__(self):
            return 6

        def frame(self, i):
            return np.zeros((20, 30, 3) if i < 3 else (10, 12, 3), np.uint8)
    with pytest.warns(UserWarning, match=r"^mixed: frame 4: frame size changed$") as rec:
        r = evaluation.run_sequence(Sized(), Seq())
    assert len(rec) == 1
    assert len(r.times) == 4 and r.times.max() < 0.04          # 5 updates, the resized one out


def test_peers_script_refuses_an_unknown_peer_before_loading_anything(tmp_path, capsys):
    from conftest import load_module
    peers = load_module(Path(__file__).resolve().parents[1] / "experiments" / "peers.py")
    assert peers.main(["--peers", "csrt", "bogus", "--data", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: unknown peer(s) bogus; choose from csrt, kcf") and err.count("\n") == 1
