"""rdt_jax.report and experiments/report.py on a tiny synthetic result cache (no tracker runs)."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rdt_jax import benchmark, report, synthetic

REPO = Path(__file__).resolve().parents[1]
PERFECT_AUC = 20 / 21   # the t = 1 point of the success curve is 0 (strict count)


def _seqs():
    return {s.name: s for s in (synthetic.make_sequence(k, n_frames=30, size=(160, 120),
                                                        target_size=(30, 20)) for k in range(3))}


def _save(cache, tracker, protocol, seq, shift=0.0):
    runs = benchmark.protocol_runs(protocol, seq)
    boxes = [np.asarray(seq.gt[r.start:], np.float64) + [shift, 0, 0, 0] for r in runs]
    times = [np.concatenate([[0.0], np.full(len(b) - 1, 0.01)]) for b in boxes]   # 100 fps
    cache.save(benchmark.SeqResult(tracker, protocol, seq.name, runs, boxes, times, "k"),
               benchmark.sequence_digest(seq))


def _info(cache, tracker, label, kind):
    d = cache.root / tracker
    d.mkdir(parents=True, exist_ok=True)
    (d / "info.json").write_text(json.dumps({"name": tracker, "label": label, "kind": kind,
                                             "description": f"{kind} tracker"}))


@pytest.fixture()
def bench(tmp_path):
    """perfect (ours, OPE + TRE), shifted (peer, OPE), partial (peer, OPE on 2 of 3)."""
    seqs = _seqs()
    cache = benchmark.ResultCache(tmp_path / "cache")
    for s in seqs.values():
        _save(cache, "perfect", "ope", s)
        _save(cache, "perfect", "tre", s)
        _save(cache, "shifted", "ope", s, shift=8.0)
    for s in list(seqs.values())[:2]:
        _save(cache, "partial", "ope", s, shift=2.0)
    _info(cache, "perfect", "Perfect (ours)", "ours")
    _info(cache, "shifted", "Shifted peer", "peer")
    _info(cache, "partial", "Partial peer", "peer")
    return cache, seqs


def _collect(cache, seqs, external=None):
    return report.collect(cache, ["shifted", "partial", "perfect"], ["ope", "tre", "sre"],
                          seqs, external)


def test_collect_scores_and_ranks(bench):
    cache, seqs = bench
    c = _collect(cache, seqs)
    perfect, shifted = c["perfect"]["ope"], c["shifted"]["ope"]
    assert perfect.complete and perfect.label == "Perfect (ours)" and perfect.kind == "ours"
    assert perfect.auc == pytest.approx(PERFECT_AUC)
    assert perfect.precision20 == pytest.approx(1.0)
    assert set(perfect.scores) == set(seqs)
    assert all(s.auc == pytest.approx(PERFECT_AUC) for s in perfect.scores.values())
    assert c["perfect"]["tre"].auc == pytest.approx(PERFECT_AUC)
    assert shifted.complete and shifted.auc < perfect.auc
    assert perfect.fps == pytest.approx(100.0)
    assert c["perfect"]["sre"].status == "not run" and not c["perfect"]["sre"].run
    drawn = report.plot_success([shifted, perfect], Path(cache.root) / "s.png", "t")
    assert drawn == ["perfect", "shifted"]


def test_missing_sequence_marks_incomplete(bench, tmp_path):
    cache, seqs = bench
    c = _collect(cache, seqs)
    partial = c["partial"]["ope"]
    missing = list(seqs)[2]
    assert not partial.complete and partial.run
    assert partial.status == "incomplete 2/3"
    assert partial.missing == {missing: "not computed"}
    assert np.isnan(partial.auc)                      # never an average over a subset
    entries = [by["ope"] for by in c.values()]
    assert "partial" not in report.plot_success(entries, tmp_path / "s.png", "t")
    assert "partial" not in report.plot_precision(entries, tmp_path / "p.png", "t")


def test_result_of_wrong_length_is_not_scored(bench):
    cache, seqs = bench
    name = list(seqs)[0]
    ext = {"pub": {s: np.asarray(q.gt) for s, q in seqs.items()}}
    ext["pub"][name] = ext["pub"][name][:-5]
    e = _collect(cache, seqs, ext)["pub"]
    assert e["ope"].status == "incomplete 2/3" and "25 boxes for 30 frames" in e["ope"].missing[name]
    assert np.isnan(e["ope"].fps) and e["tre"].status == "not run"


def test_attributes(bench):
    cache, seqs = bench
    a, b, _ = seqs
    attrs = {a: {"SV", "OCC"}, b: {"SV"}}
    per = report.collect_attributes(_collect(cache, seqs), attrs)
    assert list(per) == list(benchmark.ATTRIBUTES)
    assert per["SV"]["sequences"] == [a, b] and per["BC"]["sequences"] == []
    assert per["SV"]["entries"]["perfect"].auc == pytest.approx(PERFECT_AUC)
    assert per["SV"]["entries"]["partial"].complete            # has both SV sequences
    assert per["BC"]["entries"]["perfect"].status == "not run"


def test_write_report(bench, tmp_path):
    cache, seqs = bench
    c = _collect(cache, seqs)
    attrs = {list(seqs)[0]: {"SV", "OCC"}, list(seqs)[1]: {"SV"}}
    per = report.collect_attributes(c, attrs)
    out = tmp_path / "rep"
    path = report.write_report(out, c, per, "test machine, 2 cores", ["make bench", "echo x"],
                               ["a free-text note"], date="2024-01-01")
    text = path.read_text()
    assert path == out / "REPORT.md"
    for s in ("2024-01-01", "test machine, 2 cores", "```sh\nmake bench\necho x\n```",
              "| Perfect (ours) | ours | 0.952 | 1.000 | 0.952 | 1.000 | — | — | 100.0 |",
              "| Partial peer | peer | incomplete 2/3 | incomplete 2/3 | — | — | — | — |",
              "Left out of the plots (incomplete): Partial peer (2/3)",
              "SV (n=2)", "BC (n=0)", "![OPE success](success_ope.png)",
              "![attributes](attributes_ope.png)", "- a free-text note",
              "image decoding excluded"):
        assert s in text, s
    assert text.index("| Perfect (ours) |") < text.index("| Shifted peer |") < text.index("| Partial peer |")
    for png in ("success_ope.png", "precision_ope.png", "success_tre.png", "precision_tre.png",
                "attributes_ope.png"):
        data = (out / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000, png
    assert not (out / "success_sre.png").exists()        # nobody ran SRE
    assert "No tracker has complete SRE results" in text
    seq_rows = [line for line in text.splitlines() if line.startswith(f"| {list(seqs)[2]} |")]
    assert seq_rows and "—" in seq_rows[-1]               # partial has no result there


def _cli(*args):
    return subprocess.run([sys.executable, str(REPO / "experiments" / "report.py"), *args],
                          capture_output=True, text=True, timeout=120)


def test_cli_missing_cache(tmp_path):
    r = _cli("--cache", str(tmp_path / "nope"), "--data", str(tmp_path))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("report: error: cache folder not found")


def test_cli_bad_argument_is_one_line(tmp_path):
    r = _cli("--protocols", "xyz")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert r.stderr.startswith("report: error:")


def test_stale_results_are_unusable_and_say_why(bench, tmp_path):
    """A result made by another version of the tracker (another key in its info.json) or on
    other frames is not scored: its cell reads `unusable` and the notes give the reason."""
    cache, seqs = bench
    info = json.loads((cache.root / "shifted" / "info.json").read_text())
    (cache.root / "shifted" / "info.json").write_text(json.dumps({**info, "key": "new-weights"}))
    c = _collect(cache, seqs)
    e = c["shifted"]["ope"]
    assert not e.run and all(why == report.STALE for why in e.missing.values())
    assert c["perfect"]["ope"].complete              # no key recorded: any result
    text = report.write_report(tmp_path / "rep", c, None, "m", ["x"], date="d").read_text()
    assert "| Shifted peer | peer | unusable | unusable |" in text
    assert f"Shifted peer OPE {list(seqs)[0]}: stale" in text
    broken = cache.path("perfect", "ope", list(seqs)[1])
    broken.write_bytes(b"PK\x03\x04 truncated")
    e = _collect(cache, seqs)["perfect"]["ope"]
    assert e.missing == {list(seqs)[1]: report.UNREADABLE} and e.status == "incomplete 2/3"


def test_cli_with_no_results_for_the_sequences_is_one_line(tmp_path):
    (tmp_path / "cache").mkdir()
    (tmp_path / "ext" / "Pub").mkdir(parents=True)
    (tmp_path / "ext" / "Pub" / "Elsewhere.txt").write_text("1,1,5,5\n")
    s = synthetic.make_sequence(1, n_frames=5, size=(64, 48), target_size=(10, 10), name="Here")
    synthetic.write_sequence(s, tmp_path / "data" / "Here")
    (tmp_path / "attrs.csv").write_text("sequence,SV\nHere,1\n")     # a fresh clone has no ../shared
    r = _cli("--cache", str(tmp_path / "cache"), "--external", str(tmp_path / "ext"),
             "--sequences", "Here", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "rep"),
             "--attributes", str(tmp_path / "attrs.csv"))
    assert r.returncode == 2 and r.stderr.startswith("report: error: no results"), r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_an_rdt_eval_folder_is_keyed_by_its_summary(bench, tmp_path):
    """``rdt eval`` writes no info.json: its summary's fingerprint is the key, so a result
    another tracker left in the folder reads stale instead of joining the row."""
    cache, seqs = bench
    first, second, third = list(seqs.values())
    runs = benchmark.protocol_runs("ope", first)
    cache.save(benchmark.SeqResult("ev", "ope", first.name, runs, [np.asarray(first.gt, float)],
                                   [np.zeros(len(first))], "fp-a"), benchmark.sequence_digest(first))
    cache.save(benchmark.SeqResult("ev", "ope", second.name, runs, [np.asarray(second.gt, float)],
                                   [np.zeros(len(second))], "fp-b"), benchmark.sequence_digest(second))
    e = _collect_one(cache, seqs)
    assert e.missing == {third.name: "not computed"}               # no summary: any key
    (cache.root / "ev" / "summary.json").write_text(json.dumps(
        {"fingerprint": "fp-b", "matcher": "ncc", "variant": "single"}))
    info = report.tracker_info(cache, "ev")
    assert info["key"] == "fp-b" and info["kind"] == "ours" and "variant single" in info["description"]
    e = _collect_one(cache, seqs)
    assert e.missing == {first.name: report.STALE, third.name: "not computed"}
    assert list(e.scores) == [second.name]


def _collect_one(cache, seqs):
    return report.collect(cache, ["ev"], ["ope"], seqs)["ev"]["ope"]


def test_cli_out_that_is_a_file_is_one_line(tmp_path):
    (tmp_path / "cache").mkdir()
    (tmp_path / "afile").write_text("x")
    for out in (tmp_path / "afile", tmp_path / "afile" / "rep"):
        r = _cli("--cache", str(tmp_path / "cache"), "--data", str(tmp_path), "--out", str(out))
        assert r.returncode == 2 and r.stderr.startswith(f"report: error: --out {out} is not a folder"), r.stderr
