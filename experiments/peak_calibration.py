"""Do a matcher's peaks rank templates by quality? (what ``ml`` relies on)

    python experiments/peak_calibration.py --weights rdt_jax/weights/xcorr_nano.npz [W2 ...]
        [--batches 8] [--shift 0.5]

On the validation sequences, two measures per weights file:

- *paired* (the ``ml`` decision): one search crop around frame u's target, and two
  templates from frame t (|t - u| <= 100): one cut from the true box, one from a box
  shifted by 0.25 to ``--shift`` target sides. How often the true template gives the
  higher peak (``ml`` would pick it). With ``--recent G`` the shifted template is cut
  from a frame within G of u instead, as in tracking: a template added a few frames ago
  from a drifted box, against the initial template from long ago.
- *pooled*: pairs with misaligned templates (``PairOptions.p_misalign``; no other
  augmentation); of two templates whose IoU with the true box differs by more than 0.2,
  how often the better one gives the higher peak, across different search crops, and the
  correlation of peak and IoU (``train_matching.peak_ranking``).

- *scale*: the tracker's scale search in isolation. The true template from frame t, and
  frame u's target seen through 3 search windows around its centre (off by up to 0.1 of
  its side), sized from a previous box ``r`` times the true size (r log-uniform within
  ±``--size-error``) times the tracker's scales 1/1.05, 1 and 1.05: how often the highest
  peak is the window whose size is nearest the true one (the paper's rule reads that
  choice; a third of the time by chance, and a coin flip between 1 and the right side).

A matcher that scores templates against the pool's initial one (``ref_quality``) reads
the true template as the reference in *paired*, and a true-box crop from another frame
of the sequence in *pooled*.
"""
import argparse
import dataclasses
import sys

from common import ROOT, load_config, one_line_errors  # noqa: F401

import numpy as np

from rdt_jax import pairs, train_matching, weights
from rdt_jax.api import matcher_for


def frame_pair(rng, c, gap: int = 100):
    """A sequence ``s`` of the cache ``c`` (its length ``n``), frames t and u within
    ``gap`` of each other: ``(s, n, u, k_t, k_u)``, the k's indices into the cache."""
    s = int(rng.integers(len(c.seq_len)))
    n = int(c.seq_len[s])
    t = int(rng.integers(n))
    u = int(np.clip(t + rng.integers(-gap, gap + 1), 0, n - 1))
    return s, n, u, int(c.seq_start[s] + t), int(c.seq_start[s] + u)


def paired(smp, predict, params, batches: int, shift: float, recent: int = 0):
    """Per search crop: is the true template's peak above a shifted template's?"""
    c, g = smp.cache, smp.geo
    rng = np.random.default_rng(11)
    wins, ious = [], []
    for _ in range(batches):
        ta, tb, ss = [], [], []
        for _ in range(32):
            s, n, u, kt, ku = frame_pair(rng, c)
            bt = c.boxes[kt]
            ang = rng.uniform(0, 2 * np.pi)
            rel = rng.uniform(0.25, shift) * np.array([np.cos(ang), np.sin(ang)])
            ks = kt
            if recent > 0:
                ks = int(c.seq_start[s] + np.clip(u + rng.integers(-recent, recent + 1), 0, n - 1))
            bs = c.boxes[ks]
            shifted = np.concatenate([bs[:2] + rel * bs[2:], bs[2:]])
            ious.append(pairs.box_iou_np(shifted, bs))
            ta.append(c.crop(kt, g.template_window(bt), g.template_size))
            tb.append(c.crop(ks, g.template_window(shifted), g.template_size))
            ss.append(c.crop(ku, smp._search_window(rng, c.boxes[ku]), g.search_size))
        ss, ta, tb = np.stack(ss), np.stack(ta), np.stack(tb)
        # the true template plays the pool's initial one (the reference of both; only
        # ``ref_quality`` matchers read it)
        pa = np.asarray(predict(params, ta, ss, ta)).reshape(len(ss), -1).max(-1)
        pb = np.asarray(predict(params, tb, ss, ta)).reshape(len(ss), -1).max(-1)
        wins.append(pa > pb)
    return np.concatenate(wins), np.asarray(ious)


def scale_choice(smp, predict, params, batches: int, size_error: float = 0.1,
                 scales=(1 / 1.05, 1.0, 1.05)):
    """Per search: does the highest of the 3 scales' peaks pick the window nearest the
    true size? Returns ``(correct (N,), nearest index (N,))``."""
    c, g = smp.cache, smp.geo
    rng = np.random.default_rng(13)
    sc = np.asarray(scales, np.float64)
    right, near = [], []
    for _ in range(batches):
        ts, ss, idx = [], [[] for _ in sc], []
        for _ in range(32):
            s, n, u, kt, ku = frame_pair(rng, c)
            bu = c.boxes[ku]
            r = float(np.exp(rng.uniform(-1, 1) * np.log(1 + size_error)))
            prev = np.concatenate([bu[:2] + rng.uniform(-0.1, 0.1, 2) * bu[2:], bu[2:] * r])
            idx.append(int(np.argmin(np.abs(np.log(r * sc)))))
            ts.append(c.crop(kt, g.template_window(c.boxes[kt]), g.template_size))
            for j, f in enumerate(sc):
                ss[j].append(c.crop(ku, g.search_window(prev, float(f)), g.search_size))
        ts = np.stack(ts)
        peaks = np.stack([np.asarray(predict(params, ts, np.stack(x), ts)).reshape(len(ts), -1).max(-1)
                          for x in ss], 1)
        right.append(peaks.argmax(1) == np.asarray(idx))
        near.append(np.asarray(idx))
    return np.concatenate(right), np.concatenate(near)


@one_line_errors
def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", nargs="+", required=True)
    ap.add_argument("--batches", type=int, default=8)
    ap.add_argument("--shift", type=float, default=0.5)
    ap.add_argument("--recent", type=int, default=0,
                    help="cut the shifted template within this many frames of the search frame")
    ap.add_argument("--size-error", type=float, default=0.1,
                    help="scale: the previous box's size is off by up to this fraction")
    ap.add_argument("--max-region", type=int, default=384)
    a = ap.parse_args()
    cfg = load_config(str(ROOT / "experiments/configs/matching.py"), [])
    opts = dataclasses.replace(
        train_matching.pair_options(cfg), p_still=0.0, p_sequence=1.0, p_negative=0.0,
        p_misalign=1.0, misalign_shift=a.shift, colour_jitter=0.0, p_gray=0.0, p_flip=0.0,
        p_blur=0.0, p_erase=0.0, p_distractor=0.0, with_ref=True)
    caches = {}                       # validation regions, loaded once per crop geometry
    for w in a.weights:
        meta, params, _ = weights.load(w)
        m = matcher_for(meta["matcher"], w)
        geo = pairs.Geometry.from_matcher(m)
        if geo not in caches:
            caches[geo] = pairs.load_sources(
                train_matching.sequence_paths(cfg.data_root, cfg.val_sequences), geo, opts,
                max_region=a.max_region, extra_stills=False, threads=1, seed=cfg.seed + 1000,
                cache_dir=cfg.cache_dir)[0]
        smp = pairs.PairSampler(geo, opts, caches[geo], None, seed=7)
        predict = train_matching.make_predict(m)
        maps, hs = [], []
        for i in range(a.batches):
            b = smp.batch(i, 64)
            maps.append(np.asarray(predict(params, b.templates, b.searches, b.refs)))
            hs.append(b.heights)
        r = train_matching.peak_ranking(np.concatenate(maps), np.concatenate(hs))
        wins, ious = paired(smp, predict, params, a.batches, a.shift, a.recent)
        print(f"{w}: paired: the true template's peak is higher in {100 * wins.mean():.1f} % of "
              f"{len(wins)} searches (shifted templates' IoU {ious.mean():.2f}); pooled: "
              f"{100 * r['rank_agreement']:.1f} % of {r['pairs']} comparisons, corr(peak, IoU) "
              f"{r['corr']:.3f}", flush=True)
        ok, near = scale_choice(smp, predict, params, a.batches, a.size_error)
        print(f"{w}: scale: the highest of 3 scales' peaks is the nearest size in "
              f"{100 * ok.mean():.1f} % of {len(ok)} searches (always 1.0 would be "
              f"{100 * (near == 1).mean():.1f} %)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
