"""A long run: 3,000 frames keep memory, compilation and per-frame time flat.

Frames are a 16-frame synthetic clip (64x64, NCC matcher, no weights) played forwards and
backwards, so the target keeps moving smoothly without rendering 5,000 frames. A pool of
two templates refreshed every 10 frames exercises template replacement ~300 times.
"""
import gc
import time

import numpy as np
import psutil
import pytest

from rdt_jax import Tracker, metrics, synthetic
from rdt_jax import tracker as core

pytestmark = pytest.mark.exact        # per-frame time as users get it

N_FRAMES = 3_000
WARMUP = 100


@pytest.fixture(scope="module")
def run():
    seq = synthetic.make_sequence(4, n_frames=16, size=(64, 64), target_size=(20, 20),
                                  motion="walk", speed=1.0)
    frames = [seq.frame(i) for i in range(len(seq))]
    order = list(range(len(seq))) + list(range(len(seq) - 2, 0, -1))  # ping-pong, period 30
    proc = psutil.Process()
    trk = Tracker(matcher="ncc", variant="ml", pool_size=2, interval=10)
    trk.init(frames[0], seq.gt[0])
    times = np.zeros(N_FRAMES)   # CPU seconds of this process (all threads) per update
    walls = np.zeros(N_FRAMES)
    boxes = np.zeros((N_FRAMES, 4))
    rss = {}
    caches = {}
    t_start = time.perf_counter()
    for i in range(1, N_FRAMES):
        f = frames[order[i % len(order)]]
        c0, t0 = time.process_time(), time.perf_counter()
        boxes[i] = trk.update(f)
        times[i], walls[i] = time.process_time() - c0, time.perf_counter() - t0
        if i == WARMUP:
            gc.collect()
            rss["start"] = proc.memory_info().rss
            caches["start"] = (core.step._cache_size(), core.init_state._cache_size())
    gc.collect()
    rss["end"] = proc.memory_info().rss
    caches["end"] = (core.step._cache_size(), core.init_state._cache_size())
    gt = np.stack([seq.gt[order[i % len(order)]] for i in range(N_FRAMES)])

    def more(n):
        """CPU seconds of ``n`` more updates of the same tracker, later still."""
        out = np.zeros(n)
        for k in range(n):
            f = frames[order[(N_FRAMES + k) % len(order)]]
            c0 = time.process_time()
            trk.update(f)
            out[k] = time.process_time() - c0
        return out
    return dict(times=times, walls=walls, boxes=boxes, gt=gt, rss=rss, caches=caches,
                total=time.perf_counter() - t_start, more=more)


def test_no_recompiles_after_the_first_frames(run):
    assert run["caches"]["end"] == run["caches"]["start"], run["caches"]


def test_memory_flat(run):
    growth = (run["rss"]["end"] - run["rss"]["start"]) / 2**20
    assert growth < 50, f"RSS grew {growth:.1f} MB over {N_FRAMES - WARMUP} frames"


def test_per_frame_time_flat(run):
    """CPU time, not wall time: other jobs on a shared machine make wall time swing by 2x
    within a minute, while this process's CPU time per frame stays put."""
    t, wall = run["times"], run["walls"]
    # the 10th percentile of each block: the frames other processes left alone (when the
    # test suite's other session shares the cores, a block's median swung by 1.5x), which a
    # real slowdown (work that grows with the frames tracked) moves with the rest
    early = np.percentile(t[100:1100], 10)
    late = np.percentile(t[-1000:], 10)
    print(f"\nlong run: {N_FRAMES} frames in {run['total']:.1f} s; frame CPU "
          f"{1e3 * early:.2f} ms (frames 100-1100, 10th percentile), {1e3 * late:.2f} ms (last 1000); wall "
          f"{1e3 * np.median(wall[100:1100]):.2f} / {1e3 * np.median(wall[-1000:]):.2f} ms; "
          f"RSS {(run['rss']['end'] - run['rss']['start']) / 2**20:+.1f} MB; "
          f"compiled steps {run['caches']['end']}")
    if late >= 1.5 * early:
        # the other session of `make test` can load the cores for a minute at a time, and a
        # contended core costs CPU time too (XLA's threads spin). Measure again, later still:
        # a real slowdown grows with the frames tracked and fails this block as well
        later = np.percentile(run["more"](1000), 10)
        print(f"last 1000 frames {1e3 * late:.2f} ms; 1000 more {1e3 * later:.2f} ms")
        late = min(late, later)
    assert late < 1.5 * early, (early, late)


def test_still_tracking_at_the_end(run):
    b, gt = run["boxes"][1:], run["gt"][1:]
    assert np.all(np.isfinite(b)) and np.all(b[:, 2:] > 0)
    iou = metrics.iou(b[-300:], gt[-300:])
    assert np.mean(iou) > 0.5, np.mean(iou)
