"""The command line: outputs, exit codes, one-line errors. A few runs go through a
subprocess end to end; the rest call ``rdt_jax.cli.main`` in this process (``run_in``): the
same code path without the ~5 s JAX import per run, and compiled steps shared."""
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import call_main
from rdt_jax import synthetic, datasets

RDT = [sys.executable, "-m", "rdt_jax.cli"]


def run(*args, cwd=None):
    return subprocess.run(RDT + [str(a) for a in args], capture_output=True, text=True, cwd=cwd,
                          timeout=300)


def run_in(*args, cwd=None):
    """``rdt ARGS`` in this process (``conftest.call_main``): what the subprocess returns."""
    from rdt_jax import cli
    return call_main(lambda: cli.main(sys.argv[1:]), ["rdt", *args], cwd)


@pytest.fixture(scope="module")
def seqdir(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    for seed in (1, 2):
        s = synthetic.make_sequence(seed, n_frames=25, size=(160, 120), target_size=(28, 28),
                                    name=f"syn{seed}")
        synthetic.write_sequence(s, root / f"syn{seed}")
    (root / "broken.mp4").write_bytes(np.random.default_rng(0).bytes(20000))   # FFmpeg: "moov atom not found"
    (root / "broken.avi").write_bytes(b"RIFF....AVI garbage")   # OpenCV's AVI reader prints to fd 2
    np.save(root / "plain.npy", np.zeros(3))               # weights files of the wrong kind
    np.savez(root / "foreign.npz", a=np.zeros(2))
    return root


def test_track_writes_boxes(seqdir, tmp_path):
    out = tmp_path / "b.txt"
    r = run("track", seqdir / "syn1", "--output", out, "--matcher", "ncc", "--variant", "ml")
    assert r.returncode == 0, r.stderr
    assert "fps" in r.stdout
    boxes = np.loadtxt(out, delimiter=",")
    gt = datasets.load_sequence(seqdir / "syn1").gt
    assert boxes.shape == (25, 4)
    np.testing.assert_allclose(boxes[0], gt[0], atol=1e-3)


@pytest.mark.exact
def test_track_several_targets(seqdir, tmp_path):
    """Repeated --init: one line per frame with each target's x,y,w,h in --init's order,
    the boxes a one-target run gives each (ncc), and a video of them all."""
    seq = datasets.load_sequence(seqdir / "syn1")
    a, b = seq.gt[0], seq.gt[0] + np.array([40.0, 30.0, 0.0, 0.0])
    box = lambda v: ",".join(f"{x:g}" for x in v)
    r = run_in("track", seqdir / "syn1", "--output", tmp_path / "m.txt", "--matcher", "ncc",
               "--variant", "ml", "--init", box(a), "--init", box(b), "--save-video", tmp_path / "m.mp4")
    assert r.returncode == 0, r.stderr
    assert "2 targets" in r.stdout and "AUC" not in r.stdout
    both = np.loadtxt(tmp_path / "m.txt", delimiter=",")
    assert both.shape == (25, 8)
    np.testing.assert_allclose(both[0], np.r_[a, b], atol=1e-3)
    r = run_in("track", seqdir / "syn1", "--output", tmp_path / "b.txt", "--matcher", "ncc",
               "--variant", "ml", "--init", box(b))
    assert r.returncode == 0, r.stderr
    np.testing.assert_array_equal(both[:, 4:], np.loadtxt(tmp_path / "b.txt", delimiter=","))
    assert (tmp_path / "m.mp4").stat().st_size > 1000


def test_track_targets_that_start_mid_video(seqdir, tmp_path):
    """``--init F:x,y,w,h`` starts a target on frame F (counted from 1, as the lines of
    --output): its columns are 0,0,0,0 before, its box on F, then the boxes a tracker
    started there gives; the targets from frame 0
    keep theirs (ncc). A frame past the end, a bad F and oracle with a late target are
    one line each, exit 2."""
    from rdt_jax import Tracker
    seq = datasets.load_sequence(seqdir / "syn1")
    frames = [seq.frame(i) for i in range(len(seq))]
    a, b = seq.gt[0], seq.gt[10] + np.array([40.0, 30.0, 0.0, 0.0])
    box = lambda v: ",".join(f"{x:g}" for x in v)
    r = run_in("track", seqdir / "syn1", "--output", tmp_path / "m.txt", "--matcher", "ncc",
               "--variant", "ml", "--init", box(a), "--init", f"11:{box(b)}",
               "--save-video", tmp_path / "m.mp4")
    assert r.returncode == 0, r.stderr
    assert "2 targets (from frames 1, 11)" in r.stdout       # frame 11: line 11, index 10
    got = np.loadtxt(tmp_path / "m.txt", delimiter=",")
    assert got.shape == (25, 8) and (got[:10, 4:] == 0).all()
    np.testing.assert_allclose(got[10, 4:], b, atol=1e-3)
    want_b = Tracker(matcher="ncc", variant="ml").track(frames[10:], b)
    np.testing.assert_allclose(got[10:, 4:], want_b, atol=1e-2)
    want_a = Tracker(matcher="ncc", variant="ml").track(frames, a)
    np.testing.assert_allclose(got[:, :4], want_a, atol=1e-2)
    assert (tmp_path / "m.mp4").stat().st_size > 1000
    # one target, from frame 6 (index 5)
    r = run_in("track", seqdir / "syn1", "--output", tmp_path / "one.txt", "--matcher", "ncc",
               "--variant", "ml", "--init", f"6:{box(seq.gt[5])}")
    assert r.returncode == 0, r.stderr
    one = np.loadtxt(tmp_path / "one.txt", delimiter=",")
    assert "1 target (from frame 6)" in r.stdout and one.shape == (25, 4)
    assert (one[:5] == 0).all() and np.abs(one[5:] - seq.gt[5:]).max() < 8
    # F-L: a target tracked on frames 6 to 15 only (indices 5..14), zeros after
    r = run_in("track", seqdir / "syn1", "--output", tmp_path / "span.txt", "--matcher", "ncc",
               "--variant", "ml", "--init", box(a), "--init", f"6-15:{box(seq.gt[5])}")
    assert r.returncode == 0, r.stderr
    assert "2 targets (frames 1-25, 6-15)" in r.stdout
    span = np.loadtxt(tmp_path / "span.txt", delimiter=",")
    assert (span[:5, 4:] == 0).all() and (span[15:, 4:] == 0).all()
    np.testing.assert_allclose(span[5:15, 4:], Tracker(matcher="ncc", variant="ml").track(frames[5:15], seq.gt[5]),
                               atol=1e-2)
    np.testing.assert_allclose(span[:, :4], want_a, atol=1e-2)            # the other target as alone
    r = run_in("track", seqdir / "syn1", "--output", tmp_path / "to_end.txt", "--matcher", "ncc",
               "--variant", "ml", "--init", f"6-25:{box(seq.gt[5])}")     # L = the last frame: to the end
    assert r.returncode == 0 and "1 target (from frame 6)" in r.stdout, r.stdout
    for init, msg in [(f"26:{box(a)}", "frame 26 is past the last frame of"),
                      (f"5-26:{box(a)}", "last frame 26 is past the last frame of"),
                      (f"9-4:{box(a)}", "the last frame L comes at or after F"),
                      (f"3-x:{box(a)}", "takes a frame number F"),
                      (f"x:{box(a)}", "takes a frame number F"),
                      (f"0:{box(a)}", "frame numbers count from 1"),
                      (f"-1:{box(a)}", "frame numbers count from 1")]:
        r = run_in("track", seqdir / "syn1", "--output", tmp_path / "e.txt", "--matcher", "ncc",
                   "--init", init)
        assert r.returncode == 2 and msg in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    r = run_in("track", seqdir / "syn1", "--output", tmp_path / "e.txt", "--matcher", "ncc",
               "--variant", "oracle", "--init", f"3:{box(a)}")
    assert r.returncode == 2 and "give one --init, from frame 1 to the end" in r.stderr
    r = run_in("track", seqdir / "syn1", "--output", tmp_path / "f1.txt", "--matcher", "ncc",
               "--variant", "ml", "--init", f"1:{box(a)}")          # frame 1: the usual start
    assert r.returncode == 0 and "from frame" not in r.stdout
    np.testing.assert_allclose(np.loadtxt(tmp_path / "f1.txt", delimiter=","), want_a, atol=1e-2)


def test_eval_writes_results_and_summary(seqdir, tmp_path):
    r = run_in("eval", seqdir, "--matcher", "ncc", "--variant", "single", "--output-dir", tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "single" / "syn1.txt").is_file() and (tmp_path / "single" / "syn2.txt").is_file()
    s = json.loads((tmp_path / "single" / "summary.json").read_text())
    for k in ("auc", "precision20", "fps", "sequences"):
        assert k in s
    assert set(s["sequences"]) == {"syn1", "syn2"}
    assert 0.3 < s["auc"] <= 1.0
    assert "mean" in r.stdout
    assert 0.3 < s["ao"] <= 1.0 and 0 <= s["sr75"] <= s["sr50"] <= 1      # GOT-10k's metrics
    assert all(0 < v["ao"] <= 1 for v in s["sequences"].values())
    assert "GOT-10k AO" not in r.stdout                  # printed for GOT-10k folders only
    # not a terminal: one progress line per sequence on stderr, in order, no bar
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("rdt eval: ")]
    assert [ln.split()[2:4] for ln in lines] == [["1/2", "syn1"], ["2/2", "syn2"]], r.stderr
    assert all(ln.split()[4] == "done," for ln in lines)


def test_eval_jobs_track_in_worker_processes_as_one_process_does(seqdir, tmp_path, monkeypatch):
    """``--jobs 2``: the sequences tracked by two worker processes give the boxes, summary,
    progress lines and failures (in order) of one process; nothing is tracked in this one."""
    import re
    import shutil
    from rdt_jax import benchmark
    root = tmp_path / "data"
    shutil.copytree(seqdir / "syn1", root / "r1" / "syn1")
    shutil.copytree(seqdir / "syn1", root / "r1" / "bad")            # loads, fails in the tracker
    (root / "r1" / "bad" / "img" / "0001.jpg").write_bytes(b"\xff\xd8 not a jpeg")
    shutil.copytree(seqdir / "syn2", root / "r2" / "syn1")            # fails to load: a second syn1
    shutil.copytree(seqdir / "syn2", root / "r2" / "syn2")
    args = ("eval", root / "r1", root / "r2", "--matcher", "ncc", "--variant", "ml", "--output-dir")
    one = run_in(*args, tmp_path / "one")

    def tracked_here(*a, **k):
        raise AssertionError("tracked in the parent process")
    monkeypatch.setattr(benchmark, "run_protocol", tracked_here)    # the workers import their own
    two = run_in(*args, tmp_path / "two", "--jobs", "2")
    assert one.returncode == two.returncode == 2, (one.stderr, two.stderr)
    s1, s2 = (json.loads((tmp_path / d / "ml" / "summary.json").read_text()) for d in ("one", "two"))
    assert list(s2["sequences"]) == list(s1["sequences"]) == ["syn1", "syn2"]
    no_fps = lambda s: {n: {k: v for k, v in r.items() if k != "fps"} for n, r in s["sequences"].items()}
    assert no_fps(s2) == no_fps(s1) and s2["auc"] == s1["auc"]
    assert list(s2["failed"]) == list(s1["failed"]) == ["bad", str(root / "r2" / "syn1")]
    for n in ("syn1", "syn2"):
        assert (tmp_path / "two" / "ml" / f"{n}.txt").read_bytes() == (tmp_path / "one" / "ml" / f"{n}.txt").read_bytes()
    lines = lambda r: [re.sub(r", \d+ s$", "", ln) for ln in r.stderr.splitlines()
                       if ln.startswith(("rdt eval: ", "rdt: error: "))]
    assert lines(two) == lines(one) and len(lines(one)) == 5, (one.stderr, two.stderr)
    assert lines(one)[0].startswith("rdt: error: bad:") and "0001.jpg" in lines(one)[0]
    assert lines(one)[1] == "rdt eval: 2/4 syn1 done" and lines(one)[3] == "rdt eval: 4/4 syn2 done"
    monkeypatch.undo()
    again = run_in(*args, tmp_path / "two")       # the workers' cache files, read by one process
    assert "(cached)" in again.stderr and "from the cache" in again.stdout
    # every sequence cached: no worker is started (each would import JAX for nothing)
    import concurrent.futures

    def no_pool(*a, **k):
        raise AssertionError("a worker pool for cached sequences")
    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", no_pool)
    cached = run_in("eval", root / "r1" / "syn1", root / "r2" / "syn2", "--matcher", "ncc", "--variant", "ml",
                    "--output-dir", tmp_path / "two", "--jobs", "2")
    assert cached.returncode == 0 and cached.stderr.count("(cached)") == 2, cached.stderr
    for n in ("syn1", "syn2"):
        assert (tmp_path / "two" / "ml" / f"{n}.txt").read_bytes() == (tmp_path / "one" / "ml" / f"{n}.txt").read_bytes()


def test_eval_tre_protocol_caches_and_force(seqdir, tmp_path):
    from rdt_jax import benchmark
    args = ("eval", seqdir / "syn1", "--matcher", "ncc", "--variant", "ml", "--protocol", "tre",
            "--output-dir", tmp_path)
    r = run_in(*args)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "ml" / "summary_tre.json").read_text())
    gt = datasets.load_sequence(seqdir / "syn1").gt
    assert s["protocol"] == "tre" and s["sequences"]["syn1"]["runs"] == len(benchmark.tre_starts(gt))
    assert "ao" not in s and "ao" not in s["sequences"]["syn1"]    # GOT-10k's metrics: one pass only
    assert (tmp_path / "ml" / "tre" / "syn1.npz").is_file()
    r2 = run_in(*args)                   # --force is checked in test_benchmark (cached_run)
    assert r2.returncode == 0 and "from the cache" in r2.stdout
    assert "rdt eval: 1/1 syn1 (cached)" in r2.stderr
    assert json.loads((tmp_path / "ml" / "summary_tre.json").read_text())["auc"] == s["auc"]


def test_track_video_file_needs_init_and_saves_video(seqdir, tmp_path):
    seq = datasets.load_sequence(seqdir / "syn1")
    vid = tmp_path / "clip.avi"
    vw = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"MJPG"), 10, (160, 120))
    for i in range(10):
        vw.write(seq.frame(i)[:, :, ::-1])
    vw.release()
    r = run_in("track", vid, "--output", tmp_path / "v.txt", "--matcher", "ncc")
    assert r.returncode == 2 and "--init" in r.stderr and "Traceback" not in r.stderr
    x, y, w, h = seq.gt[0]
    video = vid.read_bytes()
    for flag in ("--output", "--save-video"):       # the video it reads is never replaced
        r = run_in("track", vid, "--output", tmp_path / "v.txt", "--matcher", "ncc",
                   "--init", f"{x},{y},{w},{h}", flag, vid)
        assert r.returncode == 2 and "would replace the video this run reads" in r.stderr, r.stderr
    assert vid.read_bytes() == video
    r = run_in("track", vid, "--output", tmp_path / "v.txt", "--matcher", "ncc", "--variant", "ml",
            "--init", f"{x},{y},{w},{h}", "--save-video", tmp_path / "o.mp4")
    assert r.returncode == 0, r.stderr
    assert np.loadtxt(tmp_path / "v.txt", delimiter=",").shape == (10, 4)
    assert (tmp_path / "o.mp4").stat().st_size > 1000
    video = (tmp_path / "o.mp4").read_bytes()   # demo's video would be written over the one it reads
    r = run_in("demo", "--seq", tmp_path / "o.mp4", "--init", f"{x},{y},{w},{h}", "--output-dir", tmp_path,
               "--matcher", "ncc")
    assert r.returncode == 2 and "o.mp4 would replace the video this run reads" in r.stderr, r.stderr
    assert (tmp_path / "o.mp4").read_bytes() == video


@pytest.mark.parametrize("args,needle", [
    (["track", "/no/such/dir", "--output", "x.txt"], "no such"),
    (["track", "{seq}", "--output", "x.txt", "--init", "1,2,3"], "4 numbers"),
    (["track", "{seq}", "--output", "x.txt", "--init", "1,2,0,4", "--matcher", "ncc"], "positive"),
    (["track", "{seq}", "--output", "x.txt", "--init", "900,900,5,5", "--matcher", "ncc"], "outside"),
    (["track", "{seq}", "--output", "x.txt", "--matcher", "bogus"], "unknown matcher"),
    (["track", "{seq}", "--output", "x.txt", "--variant", "best", "--matcher", "ncc"], "unknown variant"),
    (["track", "{seq}", "--output", "x.txt", "--matcher", "ncc", "--template-mix", "1.5"], "template_mix"),
    (["eval", "/no/such", "--output-dir", "o"], "no such"),
    (["eval", "{seq}", "--output-dir", "o", "--protocol", "xyz", "--matcher", "ncc"], "invalid choice: 'xyz'"),
    (["track", "{seq}", "--output", "x.txt", "--interval", "0", "--matcher", "ncc"], "interval must be in [1,"),
    (["track", "{seq}", "--output", "x.txt", "--interval", "2147483648", "--matcher", "ncc"], "interval must be in [1,"),
    (["track", "{seq}", "--output", "x.txt", "--pool-size", "100000", "--matcher", "ncc"], "pool_size must be in [1, 64]"),
    (["track", "{seq}", "--output", "x.txt", "--seed", "99999999999999999999", "--matcher", "ncc"], "seed must be an integer"),
    (["track", "{seq}", "--output", "/proc/x.txt", "--matcher", "ncc"], "cannot write --output /proc/x.txt"),
    (["track", "{seq}", "--output", "{seq}/groundtruth_rect.txt/x.txt", "--matcher", "ncc"], "is a file, not a folder"),
    (["track", "{seq}", "--output", "{seq}", "--matcher", "ncc"], "is a folder; give a file name"),
    (["demo", "--seq", "{seq}", "--output-dir", "/proc/d"], "cannot write --output-dir /proc/d"),
    (["eval", "{seq}", "--output-dir", "/proc/d", "--matcher", "ncc"], "cannot write --output-dir /proc/d"),
    (["track", "{seq}", "--output", "x.txt", "--matcher", "ycnn", "--weights", "/no/w.npz"], "not found"),
    (["track", "{seq}", "--output", "x.txt", "--matcher", "ncc", "--save-video", "/proc/no/v.mp4"], "--save-video"),
    (["track", "{seq}"], "required: --output"),                       # usage errors: one line too
    (["track", "{seq}", "--output", "x.txt", "--scale-from", "bogus"], "invalid choice"),
    (["track", "{seq}", "--output", "x.txt", "--scale-lr", "abc"], "invalid float"),
    (["bogus"], "invalid choice"),
    (["--bogus"], "unrecognized arguments: --bogus (before the command"),
    (["--weights", "x.npz", "track", "{seq}"], "unrecognized arguments: --weights"),
    (["track", "{seq}", "--output", "x.txt", "--matcher", "ncc", "--scale-lr", "nan"], "scale_lr must be in [0, 1]"),
    (["track", "{seq}", "--output", "x.txt", "--matcher", "ncc", "--scale-penalty", "-1"], "scale_penalty must be"),
    (["eval", "{seq}", "--output-dir", "o", "--matcher", "ncc", "--limit", "-1"], "--limit must be a positive"),
    (["eval", "{seq}", "--output-dir", "o", "--matcher", "ncc", "--jobs", "0"], "--jobs must be a positive"),
    (["eval", "{seq}", "--output-dir", "o", "--matcher", "ncc", "--name", "/tmp/x"], "--name is a folder name"),
    (["eval", "{seq}", "--output-dir", "o", "--matcher", "ncc", "--name", ".."], "--name is a folder name"),
    (["track", "{seq}", "--output", "x.txt", "--matcher", "ncc", "--save-video", "v.txt"], "writes an .mp4"),
    (["track", "{seq}", "--output", "x.txt", "--weights", "{seq}/groundtruth_rect.txt"], "corrupt or not an .npz file (not a NumPy archive)"),
    (["track", "{seq}", "--output", "x.txt", "--weights", "{seq}/../plain.npy"], "a single .npy array, not an .npz archive"),
    (["track", "{seq}", "--output", "x.txt", "--weights", "{seq}/../foreign.npz"], "does not say which matcher"),
    (["track", "{seq}", "--output", "x.txt", "--weights", "nope.npz"], "shipped weights go by file name: "),
    (["demo", "--seq", "/no/such/clip.mp4"], "no such"),
    (["track", "{seq}", "--output", "x.txt", "--matcher", "ncc", "--init", "5,5,20,20", "--init", "900,9,5,5"],
     "--init 2: box (900, 9, 5, 5) lies outside"),
    (["track", "{seq}", "--output", "x.txt", "--matcher", "ncc", "--variant", "oracle", "--init", "5,5,20,20",
      "--init", "9,9,20,20"], "oracle reads one target's ground truth"),
    # oracle steering by the ground truth of another object than --init's
    (["track", "{seq}", "--output", "x.txt", "--matcher", "ncc", "--variant", "oracle", "--init", "5,5,20,20"],
     "--init is not the ground truth's target (IoU 0.00"),
    (["demo", "--seq", "{seq}", "--output-dir", "d", "--matcher", "ncc", "--variant", "oracle", "--init", "5,5,20,20"],
     "--init is not the ground truth's target (IoU 0.00"),
    # an output that would replace what the run reads
    (["track", "{seq}", "--output", "{seq}/groundtruth_rect.txt", "--matcher", "ncc"],
     "would replace an annotation or label file this run reads"),
    (["track", "{seq}", "--output", "{seq}/groundtruth_rect.3.txt", "--matcher", "ncc"],   # a new target's name
     "would replace an annotation or label file"),
    (["track", "{seq}", "--output", "{seq}/img/../img/0003.jpg", "--matcher", "ncc"], "would replace a frame"),
    (["track", "{seq}/groundtruth_rect.txt", "--output", "{seq}/img/0001.jpg", "--matcher", "ncc"],
     "would replace a frame"),
    (["track", "{seq}", "--output", "{seq}/../foreign.npz", "--weights", "{seq}/../foreign.npz"],
     "would replace the weights"),
    (["track", "{seq}", "--output", "v.mp4", "--save-video", "v.mp4", "--matcher", "ncc"], "are the same file"),
])
def test_errors_are_one_line_exit_2(seqdir, tmp_path, args, needle):
    before = {f: f.read_bytes() for f in (seqdir / "syn1").rglob("*") if f.is_file()}
    _check_one_line_error(run_in, seqdir, tmp_path, args, needle)
    assert {f: f.read_bytes() for f in (seqdir / "syn1").rglob("*") if f.is_file()} == before


@pytest.mark.parametrize("args,needle", [
    (["track", "{seq}", "--output", "x.txt", "--matcher", "ncc", "--save-video", "/proc/no/v.mp4"], "--save-video"),
    (["track", "{seq}"], "required: --output"),
    (["track", "{seq}/../broken.mp4", "--init", "1,1,5,5", "--output", "x.txt"], "cannot open video"),
    (["track", "{seq}/../broken.avi", "--init", "1,1,5,5", "--output", "x.txt"], "cannot open video"),
])
def test_errors_are_one_line_exit_2_in_a_real_process(seqdir, tmp_path, args, needle):
    """As above through a subprocess: also nothing that C code writes to fd 2."""
    _check_one_line_error(run, seqdir, tmp_path, args, needle)


@pytest.mark.parametrize("args,needle", [
    (["{seq}", "--output", "{seq}/groundtruth_rect.txt"], "would replace an annotation"),
    (["{seq}", "--output", "x.txt", "--init", "900,900,5,5"], "lies outside the 160x120 image"),
    (["{seq}/img", "--output", "x.txt"], "has no ground truth"),
])
def test_track_reports_a_bad_input_before_importing_jax(seqdir, tmp_path, args, needle):
    """The error line comes before JAX's import (2.5 s here), in a fraction of a second."""
    args = [a.replace("{seq}", str(seqdir / "syn1")) for a in args]
    code = ("import sys; from rdt_jax import cli; c = cli.main(['track', *sys.argv[1:]]); "
            "print(c, 'jax' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                       cwd=tmp_path, timeout=120)
    assert r.stdout.split() == ["2", "False"], (r.stdout, r.stderr)
    assert r.stderr.startswith("rdt: error: ") and needle in r.stderr, r.stderr


def _check_one_line_error(runner, seqdir, tmp_path, args, needle):
    args = [a.replace("{seq}", str(seqdir / "syn1")) for a in args]
    r = runner(*args, cwd=tmp_path)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()     # the error is the only line: no usage block,
    assert len(lines) == 1 and lines[0].startswith("rdt: error: "), r.stderr   # no info line
    assert needle in lines[0], r.stderr


def test_version():
    from rdt_jax import __version__
    r = run("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"rdt-jax {__version__}", (r.stdout, r.stderr)
    r = run_in("--vers")                          # a prefix, as argparse takes it
    assert r.returncode == 0 and r.stdout.strip() == f"rdt-jax {__version__}", (r.stdout, r.stderr)


def test_empty_folder_is_a_clear_error(tmp_path):
    (tmp_path / "empty").mkdir()
    r = run_in("track", tmp_path / "empty", "--output", tmp_path / "x.txt", "--init", "1,1,5,5")
    assert r.returncode == 2 and "Traceback" not in r.stderr and "rdt: error" in r.stderr


def test_config_args_parse_to_tracker_config_overrides():
    """Every ``CONFIG_ARGS`` flag is a ``TrackerConfig`` field; unset flags stay out."""
    import argparse
    import dataclasses
    from rdt_jax.cli import CONFIG_ARGS, add_config_args, config_overrides
    from rdt_jax.config import TrackerConfig
    assert set(CONFIG_ARGS) <= {f.name for f in dataclasses.fields(TrackerConfig)}
    p = argparse.ArgumentParser()
    add_config_args(p)
    assert config_overrides(p.parse_args([])) == {}
    over = config_overrides(p.parse_args(["--interval", "20", "--admit-from", "initial", "--template-mix", "0.5"]))
    assert over == {"interval": 20, "admit_from": "initial", "template_mix": 0.5}
    assert TrackerConfig().replace(**over).template_mix == 0.5


def test_weights_files_name_their_matcher_and_policy(seqdir, tmp_path, capsys):
    """``--weights`` takes any shipped file: the matcher it was saved for (no --matcher
    needed; variant ml), a policy file with the policy network it was trained with
    (variant rdt unless --variant says otherwise); a file for another matcher is one error
    line. One run end to end, the others through the parser and ``main`` in-process."""
    from rdt_jax import cli
    w = Path(__file__).resolve().parents[1] / "rdt_jax" / "weights"
    r = run("track", seqdir / "syn1", "--output", tmp_path / "b.txt", "--weights", w / "policy_ncc.npz")
    assert r.returncode == 0, r.stderr
    assert "matcher=ncc variant=rdt" in r.stderr and "policy_ncc.npz" in r.stderr   # a policy file: rdt

    def tracker_for(*flags):
        return cli._make_tracker(cli.build_parser().parse_args(["track", "x", "--output", "y", *flags]))
    t = tracker_for("--weights", str(w / "xcorr.npz"))
    assert (t.matcher.name, t.config.variant) == ("xcorr", "ml")
    assert tracker_for("--variant", "single", "--weights", str(w / "policy_ncc.npz")).config.variant == "single"
    rc = cli.main(["track", str(seqdir / "syn1"), "--output", str(tmp_path / "c.txt"), "--matcher", "ncc",
                   "--weights", str(w / "xcorr.npz")])
    err = capsys.readouterr().err
    assert rc == 2 and "is for matcher 'xcorr', not 'ncc'" in err and len(err.strip().splitlines()) == 1, err


def test_interrupt_before_any_sequence_exits_130(seqdir, tmp_path, monkeypatch):
    """Ctrl-C during the first sequence is an interrupt (130), not 'no sequence could be
    evaluated' (2); the warning format main sets is restored when it returns."""
    import warnings
    from rdt_jax import benchmark, cli
    before = warnings.formatwarning

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(benchmark, "cached_run", interrupted)
    rc = cli.main(["eval", str(seqdir / "syn1"), "--matcher", "ncc", "--variant", "ml",
                   "--output-dir", str(tmp_path / "o")])
    assert rc == 130
    assert warnings.formatwarning is before


def test_interrupt_after_a_failure_and_a_result_exits_130_and_writes_the_summary(seqdir, tmp_path,
                                                                                  monkeypatch, capsys):
    import shutil
    from rdt_jax import benchmark, cli
    from rdt_jax.errors import InputError
    root = tmp_path / "data"
    for n in ("a_bad", "b_good", "c_cut"):
        shutil.copytree(seqdir / "syn1", root / n)
    real = benchmark.cached_run

    def run_one(cache, make, seq, *a, **k):
        if seq.name == "a_bad":
            raise InputError("a_bad: broken")
        if seq.name == "c_cut":
            raise KeyboardInterrupt
        return real(cache, make, seq, *a, **k)
    monkeypatch.setattr(benchmark, "cached_run", run_one)
    rc = cli.main(["eval", str(root), "--matcher", "ncc", "--variant", "ml", "--output-dir", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 130, err
    assert "interrupted after 1 sequence;" in err and "rdt: error: a_bad: broken (skipped)" in err
    s = json.loads((tmp_path / "o" / "ml" / "summary.json").read_text())
    assert list(s["sequences"]) == ["b_good"] and list(s["failed"]) == ["a_bad"]
    assert s["interrupted"] is True and s["not_run"] == ["c_cut"]       # it says it is partial
    assert "the summary covers 1 of 3 sequences (interrupted; not run: c_cut)" in err
    monkeypatch.setattr(benchmark, "cached_run", real)
    rc = cli.main(["eval", str(root / "b_good"), "--matcher", "ncc", "--variant", "ml",
                   "--output-dir", str(tmp_path / "o")])
    s = json.loads((tmp_path / "o" / "ml" / "summary.json").read_text())
    assert rc == 0 and s["interrupted"] is False and s["not_run"] == []


def test_eval_skips_a_second_sequence_of_the_same_name(seqdir, tmp_path, capsys):
    """Results, boxes and the summary are keyed by sequence name: a second sequence of a
    name already evaluated (another root) is reported and skipped, never scored with the
    first one's cached boxes."""
    import shutil
    from rdt_jax import cli
    shutil.copytree(seqdir / "syn1", tmp_path / "r1" / "syn1")
    shutil.copytree(seqdir / "syn2", tmp_path / "r2" / "syn1")
    rc = cli.main(["eval", str(tmp_path / "r1"), str(tmp_path / "r2"), "--matcher", "ncc",
                   "--variant", "ml", "--output-dir", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "rdt: error: syn1: a second sequence of this name" in err and "Traceback" not in err
    s = json.loads((tmp_path / "o" / "ml" / "summary.json").read_text())
    assert list(s["sequences"]) == ["syn1"]
    assert list(s["failed"]) == [str(tmp_path / "r2" / "syn1")]


def test_nanotrack_takes_its_converted_file_as_weights():
    from rdt_jax import Tracker
    w = Path(__file__).resolve().parents[1] / "rdt_jax" / "weights" / "nanotrack_v2.npz"
    t = Tracker(matcher="nanotrack", variant="single", weights=str(w))
    ref = Tracker(matcher="nanotrack", variant="single")
    assert t.fingerprint() == ref.fingerprint()          # the same parameters, bit for bit


def test_eval_reports_a_bad_sequence_and_scores_the_others(seqdir, tmp_path):
    import shutil
    root = tmp_path / "data"
    shutil.copytree(seqdir / "syn1", root / "syn1")
    shutil.copytree(seqdir / "syn1", root / "bad")
    (root / "bad" / "groundtruth_rect.txt").write_text("nan,nan,nan,nan\n" * 25)
    shutil.copytree(seqdir / "syn1", root / "Jog")            # two targets, the second bad
    (root / "Jog" / "groundtruth_rect.txt").rename(root / "Jog" / "groundtruth_rect.1.txt")
    (root / "Jog" / "groundtruth_rect.2.txt").write_text("nan,nan,nan,nan\n" * 25)
    shutil.copytree(seqdir / "syn1", root / "short")          # a loader warning is shown
    gt = (root / "short" / "groundtruth_rect.txt").read_text().splitlines()
    (root / "short" / "groundtruth_rect.txt").write_text("\n".join(gt[:10]) + "\n")
    r = run_in("eval", root, "--matcher", "ncc", "--variant", "ml", "--output-dir", tmp_path / "o")
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    assert any(ln.startswith("rdt: error: bad:") and ln.endswith("(skipped)") for ln in r.stderr.splitlines()), r.stderr
    assert any(ln.startswith("rdt: error: Jog.2:") for ln in r.stderr.splitlines()), r.stderr
    assert "rdt: warning: short: 25 frames but 10 ground-truth lines; using the first 10" in r.stderr.splitlines()
    s = json.loads((tmp_path / "o" / "ml" / "summary.json").read_text())
    assert set(s["sequences"]) == {"syn1", "short", "Jog.1"} and set(s["failed"]) == {"bad", "Jog.2"}
    assert 0.0 < s["auc"] <= 1.0


def test_eval_of_sequences_with_nothing_to_score(seqdir, tmp_path):
    """A sequence annotated on its first frame only is tracked and left out of the mean:
    ``n/a`` in the table, ``null`` in summary.json (strict JSON: no NaN), one warning; when
    no sequence can be scored (GOT-10k's test split: init-only annotations), the boxes and
    one warning saying nothing was scored, exit 0."""
    import shutil
    root = tmp_path / "data"
    shutil.copytree(seqdir / "syn1", root / "syn1")
    one = root / "one"
    (one / "img").mkdir(parents=True)
    shutil.copy(seqdir / "syn1" / "img" / "0001.jpg", one / "img")
    (one / "groundtruth_rect.txt").write_text(
        (seqdir / "syn1" / "groundtruth_rect.txt").read_text().splitlines()[0] + "\n")

    def strict(path):           # json.loads would take NaN; a strict reader does not
        return json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in {path}"))
    r = run_in("eval", root, "--matcher", "ncc", "--variant", "ml", "--output-dir", tmp_path / "o")
    assert r.returncode == 0, r.stderr
    assert "nan" not in r.stdout.split("-> ")[0].lower() and any(      # the table, not the paths
        ln.split()[:4] == ["one", "1", "n/a", "n/a"] for ln in r.stdout.splitlines()), r.stdout
    assert "rdt: warning: not scored (no ground truth after the first frame), not in the mean: one" \
        in r.stderr.splitlines() and "aggregate:" not in r.stderr, r.stderr
    s = strict(tmp_path / "o" / "ml" / "summary.json")
    assert s["sequences"]["one"]["auc"] is None and s["sequences"]["one"]["fps"] is None
    assert s["auc"] == s["sequences"]["syn1"]["auc"] > 0.0
    # GOT-10k's test split: frames, a one-line groundtruth.txt, meta_info.ini
    got = tmp_path / "got" / "GOT-10k_Test_000001"
    got.mkdir(parents=True)
    for i in range(3):
        shutil.copy(seqdir / "syn1" / "img" / f"{i + 1:04d}.jpg", got / f"{i + 1:08d}.jpg")
    (got / "groundtruth.txt").write_text((one / "groundtruth_rect.txt").read_text())
    (got / "meta_info.ini").write_text("[METAINFO]\n")
    r = run_in("eval", got.parent, "--matcher", "ncc", "--variant", "ml", "--output-dir", tmp_path / "o1")
    assert r.returncode == 0 and r.stderr.strip().splitlines()[-1].startswith(
        "rdt: warning: no sequence has ground truth after its first frame, so nothing is scored "
        "(GOT-10k_Test_000001)"), r.stderr
    table = r.stdout.split("-> ")[0]
    assert "nan" not in table.lower() and "GOT-10k AO n/a  SR0.5 n/a  SR0.75 n/a" in table, r.stdout
    assert np.loadtxt(tmp_path / "o1" / "ml" / "GOT-10k_Test_000001.txt", delimiter=",").shape == (3, 4)
    s = strict(tmp_path / "o1" / "ml" / "summary.json")
    assert s["auc"] is None and s["ao"] is None and s["success_curve"] == []


def test_oracle_without_ground_truth_and_one_line_warnings(seqdir, tmp_path, capsys):
    import shutil
    frames = tmp_path / "frames"
    shutil.copytree(seqdir / "syn1" / "img", frames)
    from rdt_jax import cli
    rc = cli.main(["track", str(frames), "--output", str(tmp_path / "x.txt"), "--init", "10,10,20,20",
                   "--matcher", "ncc", "--variant", "oracle"])
    err = capsys.readouterr().err
    assert rc == 2 and "oracle picks templates by ground truth" in err, err
    short = tmp_path / "short"
    shutil.copytree(seqdir / "syn1", short)
    gt = (short / "groundtruth_rect.txt").read_text().splitlines()
    (short / "groundtruth_rect.txt").write_text("\n".join(gt[:10]) + "\n")
    r = run("track", short, "--output", tmp_path / "s.txt", "--matcher", "ncc", "--variant", "ml")
    assert r.returncode == 0, r.stderr
    warn = [ln for ln in r.stderr.splitlines() if "warning" in ln]
    assert warn and all(ln.startswith("rdt: warning: ") and ".py:" not in ln for ln in warn), r.stderr
    assert "tracking all 25, scoring the first 10" in r.stderr
    boxes = np.loadtxt(tmp_path / "s.txt", delimiter=",")      # every frame is tracked
    assert boxes.shape == (25, 4) and np.all(np.isfinite(boxes))
    assert "AUC" in r.stdout                                    # scored on the annotated 10
    r = run("demo", "--seq", short, "--output-dir", tmp_path / "demo", "--matcher", "ncc", "--variant", "ml")
    assert r.returncode == 0 and "tracking all 25, scoring the first 10" in r.stderr, r.stderr
    assert np.loadtxt(tmp_path / "demo" / "short_boxes.txt", delimiter=",").shape == (25, 4)
    assert "AUC" in r.stdout


def test_demo_on_a_video_with_init(seqdir, tmp_path):
    seq = datasets.load_sequence(seqdir / "syn1")
    vid = tmp_path / "clip.avi"
    vw = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"MJPG"), 10, (160, 120))
    for i in range(8):
        vw.write(seq.frame(i)[:, :, ::-1])
    vw.release()
    r = run_in("demo", "--seq", vid, "--output-dir", tmp_path / "d", "--matcher", "ncc", "--variant", "ml")
    assert r.returncode == 2 and "--init" in r.stderr, r.stderr
    x, y, w, h = seq.gt[0]
    r = run_in("demo", "--seq", vid, "--output-dir", tmp_path / "d", "--matcher", "ncc", "--variant", "ml",
            "--init", f"{x},{y},{w},{h}")
    assert r.returncode == 0, r.stderr
    assert "no ground truth" in r.stdout
    assert (tmp_path / "d" / "clip_strip.png").is_file() and (tmp_path / "d" / "clip.mp4").is_file()
    assert np.loadtxt(tmp_path / "d" / "clip_boxes.txt", delimiter=",").shape == (8, 4)


def test_eval_workers_stop_at_once_on_an_interrupt():
    """``rdt eval --jobs``: after Ctrl-C the parent terminates its workers (they ignore the
    signal) instead of waiting for their sequences; its wait on a result is interruptible."""
    import multiprocessing
    import time
    from concurrent.futures import ProcessPoolExecutor
    from rdt_jax import cli
    pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
    assert cli._result(pool.submit(abs, -3)) == 3
    busy = pool.submit(time.sleep, 60)
    deadline = time.time() + 60
    while not busy.running() and time.time() < deadline:
        time.sleep(0.05)
    assert busy.running()
    procs = list(pool._processes.values())
    t0 = time.time()
    cli._stop_workers(pool)
    pool.shutdown(wait=True)
    # poll rather than join: the pool's manager thread reaps the workers too, and the
    # loser of that race reads "alive" until the winner has stored the exit code
    while any(p.is_alive() for p in procs) and time.time() - t0 < 10:
        time.sleep(0.05)
    assert time.time() - t0 < 10 and not any(p.is_alive() for p in procs)
    assert not busy.done() or busy.exception() is not None     # the task never finished


def test_an_interrupted_jobs_eval_keeps_the_sequences_its_workers_finished_ahead():
    """``rdt eval --jobs`` collects results in order; after Ctrl-C the ones its workers had
    already finished further on are kept too (in order), but not a failed, cancelled,
    unfinished or unloadable one."""
    from concurrent.futures import Future
    from rdt_jax import cli

    def fut(value=None, exc=None, done=True, cancel=False):
        f = Future()
        if cancel:
            f.cancel()
        elif exc is not None:
            f.set_exception(exc)
        elif done:
            f.set_result(value)
        return f
    pending = {"a": ("A", fut(("ra", False, None))),
               "b": ("B", fut(done=False)),
               "c": ("C", fut(("rc", True, None))),
               "d": ("D", fut((None, False, "d: bad frame"))),
               "e": ("E", fut(exc=RuntimeError("boom"))),
               "f": ("F", fut(cancel=True)),
               "g": (None, ("g", "no frames", "g: no frames")),
               "h": ("H", fut(("rh", False, None)))}
    assert cli._done_ahead(["b", "c", "d", "e", "f", "g", "h", "zz"], pending) == [
        ("C", "rc", True), ("H", "rh", False)]
    assert cli._done_ahead(["a"], pending) == [("A", "ra", False)]
    assert cli._done_ahead([], pending) == []


def test_a_failed_check_creates_no_folder(seqdir, tmp_path):
    """Output folders are created when something is written, not by the checks before it."""
    r = run_in("eval", seqdir / "syn1", "--output-dir", tmp_path / "new" / "o", "--matcher", "bogus")
    assert r.returncode == 2 and "unknown matcher" in r.stderr
    r = run_in("track", seqdir / "syn1", "--output", tmp_path / "new2" / "b.txt", "--matcher", "ncc",
               "--save-video", tmp_path / "new3" / "v.txt")
    assert r.returncode == 2 and "writes an .mp4" in r.stderr
    assert not any((tmp_path / d).exists() for d in ("new", "new2", "new3"))


def test_policy_weights_with_another_variant_warn_once(seqdir, tmp_path):
    from rdt_jax.api import default_policy
    pw = str(default_policy("ncc"))
    r = run_in("track", seqdir / "syn1", "--output", tmp_path / "b.txt", "--matcher", "ncc",
               "--variant", "ml", "--policy-weights", pw)
    assert r.returncode == 0, r.stderr
    warn = [ln for ln in r.stderr.splitlines() if "warning" in ln]
    assert warn == [f"rdt: warning: --policy-weights {pw} is read by variant rdt only; "
                    "--variant ml ignores it"], r.stderr


def test_eval_of_a_got10k_folder_prints_its_ao_and_success_rates(seqdir, tmp_path):
    import shutil
    d = tmp_path / "GOT-10k_Val_000001"
    d.mkdir()
    for k, f in enumerate(sorted((seqdir / "syn1" / "img").iterdir())):
        shutil.copy(f, d / f"{k + 1:08d}.jpg")
    shutil.copy(seqdir / "syn1" / "groundtruth_rect.txt", d / "groundtruth.txt")
    (d / "cover.label").write_text("8\n" * 25)
    r = run_in("eval", d, "--matcher", "ncc", "--variant", "single", "--output-dir", tmp_path / "o")
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "o" / "single" / "summary.json").read_text())
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("GOT-10k AO")]
    assert line == [f"GOT-10k AO {s['ao']:.3f}  SR0.5 {s['sr50']:.3f}  SR0.75 {s['sr75']:.3f} "
                    "(1 GOT-10k sequence, every tracked frame pooled)"], r.stdout
    assert s["sequences"]["GOT-10k_Val_000001"]["ao"] == pytest.approx(s["ao"])   # one sequence


def test_pool_options_on_single_warn_once(seqdir, tmp_path):
    r = run_in("track", seqdir / "syn1", "--output", tmp_path / "b.txt", "--matcher", "ncc",
               "--variant", "single", "--interval", "5", "--pool-size", "2", "--scale-lr", "0.5")
    assert r.returncode == 0, r.stderr
    warn = [ln for ln in r.stderr.splitlines() if "warning" in ln]
    assert warn == ["rdt: warning: variant single tracks with the initial template alone (a pool of "
                    "one): --interval, --pool-size change nothing; give --variant ml or rdt to use a pool"]
    r = run_in("track", seqdir / "syn1", "--output", tmp_path / "d.txt", "--matcher", "ncc",
               "--variant", "single", "--scale-lr", "0.5")           # a setting single reads
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr
    import warnings
    from rdt_jax import cli
    args = cli.build_parser().parse_args(["track", "x", "--output", "x.txt", "--matcher", "ncc", "--variant", "ml",
                                         "--interval", "5"])
    with warnings.catch_warnings(record=True) as rec:         # another variant reads them
        warnings.simplefilter("always")
        assert cli._make_tracker(args).config.interval == 5
    assert not rec, [str(w.message) for w in rec]


def test_eval_warns_before_replacing_another_trackers_results(seqdir, tmp_path):
    out = tmp_path / "o"
    base = ("eval", seqdir / "syn1", "--output-dir", out, "--matcher", "ncc")
    r = run_in(*base, "--variant", "single")
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr
    r = run_in(*base, "--variant", "single")                              # the same tracker: cached
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr
    r = run_in(*base, "--variant", "single", "--scale-lr", "0.5")         # another one, same folder
    assert r.returncode == 0, r.stderr
    warn = [ln for ln in r.stderr.splitlines() if "warning" in ln]
    assert len(warn) == 1 and "holds the results of another tracker (scale_lr 1.0 -> 0.5)" in warn[0], warn
    assert "--name N keeps both" in warn[0]
    r = run_in(*base, "--variant", "single", "--scale-lr", "0.5", "--seed", "3")   # the seed named
    assert "another tracker (seed 0 -> 3)" in r.stderr, r.stderr
    assert json.loads((out / "single" / "summary.json").read_text())["config"]["scale_lr"] == 0.5
    r = run_in(*base, "--variant", "single", "--name", "single")           # named: the other hint
    assert "another --name keeps both" in r.stderr
    # the variant named once, and the other tracker's boxes files go with its results
    two = ("eval", seqdir / "syn1", seqdir / "syn2", "--output-dir", out, "--matcher", "ncc", "--name", "t")
    assert run_in(*two, "--variant", "single").returncode == 0
    assert sorted(p.name for p in (out / "t").glob("*.txt")) == ["syn1.txt", "syn2.txt"]
    r = run_in(*two, "--variant", "ml", "--limit", "1")
    assert r.returncode == 0 and r.stderr.count("variant single -> ml") == 1, r.stderr
    assert sorted(p.name for p in (out / "t").glob("*.txt")) == ["syn1.txt"]
    # another protocol's summary of another tracker goes too (it described another tracker),
    # but not this tracker's OPE boxes, which a TRE summary does not own
    (out / "t" / "summary_tre.json").write_text(json.dumps(
        {"protocol": "tre", "fingerprint": "other", "variant": "single", "sequences": {"syn1": {}}}))
    r = run_in(*two, "--variant", "ml", "--limit", "1")                   # cached, this tracker's
    assert r.returncode == 0 and "(summary_tre.json too)" in r.stderr, r.stderr
    assert sorted(p.name for p in (out / "t").glob("summary*.json")) == ["summary.json"]
    assert (out / "t" / "syn1.txt").is_file()


def test_a_backend_jax_cannot_start_is_one_line(seqdir, tmp_path, monkeypatch):
    """``JAX_PLATFORMS=cuda`` on a machine without CUDA: JAX fails with an empty
    AssertionError deep inside; ``rdt`` says which setting in one line, exit 2."""
    import jax
    from rdt_jax import cli

    def no_backend(*a, **k):
        raise AssertionError()
    monkeypatch.setattr(jax, "devices", no_backend)
    monkeypatch.setenv("JAX_PLATFORMS", "cuda")
    r = call_main(cli.main, ["rdt", "track", seqdir / "syn1", "--output", tmp_path / "b.txt", "--matcher", "ncc"])
    assert r.returncode == 2 and not (tmp_path / "b.txt").exists()
    assert r.stderr.strip().splitlines() == [
        "rdt: error: JAX cannot start a device for JAX_PLATFORMS=cuda (unset it to run on the CPU); "
        "AssertionError"]


def test_track_scores_only_the_ground_truths_own_target(seqdir, tmp_path):
    """One --init on another object than the ground truth's: not scored against it (an AUC
    near 0 would read as a failure); the ground truth's own first box, or one close to it,
    is scored."""
    gt0 = datasets.load_sequence(seqdir / "syn1").gt[0]
    box = lambda b: ",".join(f"{v:g}" for v in b)
    base = ("track", seqdir / "syn1", "--output", tmp_path / "b.txt", "--matcher", "ncc", "--variant", "single")
    other = run_in(*base, "--init", "2,2,20,20")
    assert other.returncode == 0, other.stderr
    assert "(not scored: --init is not the ground truth's target (IoU 0.00 with its first box))" in other.stdout
    assert "AUC" not in other.stdout
    near = run_in(*base, "--init", box(gt0 + np.array([1.0, 1.0, 0.0, 0.0])))
    assert "AUC" in near.stdout and "not scored" not in near.stdout, near.stdout


def test_demo_runs_the_oracle_on_the_ground_truth(seqdir, tmp_path):
    """``rdt demo --variant oracle`` picks templates by the sequence's ground truth (as
    ``rdt track`` does), instead of failing inside the tracker."""
    r = run_in("demo", "--seq", seqdir / "syn1", "--output-dir", tmp_path, "--matcher", "ncc",
               "--variant", "oracle", "--interval", "5")
    assert r.returncode == 0, r.stderr
    t = run_in("track", seqdir / "syn1", "--output", tmp_path / "t.txt", "--matcher", "ncc",
               "--variant", "oracle", "--interval", "5")
    assert t.returncode == 0, t.stderr
    np.testing.assert_allclose(np.loadtxt(tmp_path / "syn1_boxes.txt", delimiter=","),
                               np.loadtxt(tmp_path / "t.txt", delimiter=","), atol=1e-3)
