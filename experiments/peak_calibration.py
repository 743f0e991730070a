"""Do a matcher's peaks rank templates by quality? (what ``ml`` relies on)

    python experiments/peak_calibration.py --weights rdt_jax/weights/xcorr_nano.npz [W2 ...]
        [--batches 8] [--shift 0.5]

On the validation sequences, pairs whose template is cut from a box shifted by up to
``--shift`` target sides (``PairOptions.p_misalign``; no other augmentation) are scored by
each weights file; the output is how often, of two templates whose IoU with the true box
differs by more than 0.2, the better one gives the higher peak, and the correlation of
peak and IoU (``train_matching.peak_ranking``).
"""
import argparse
import dataclasses
import sys

from common import ROOT, load_config  # noqa: F401

import numpy as np

from rdt_jax import pairs, train_matching, weights
from rdt_jax.api import matcher_for


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", nargs="+", required=True)
    ap.add_argument("--batches", type=int, default=8)
    ap.add_argument("--shift", type=float, default=0.5)
    ap.add_argument("--max-region", type=int, default=384)
    a = ap.parse_args()
    cfg = load_config(str(ROOT / "experiments/configs/matching.py"), [])
    rows = []
    for w in a.weights:
        meta, params, _ = weights.load(w)
        m = matcher_for(meta["matcher"], w)
        geo = pairs.Geometry.from_matcher(m)
        opts = dataclasses.replace(
            train_matching.pair_options(cfg), p_still=0.0, p_sequence=1.0, p_negative=0.0,
            p_misalign=1.0, misalign_shift=a.shift, colour_jitter=0.0, p_gray=0.0, p_flip=0.0,
            p_blur=0.0, p_erase=0.0, p_distractor=0.0)
        cache, _ = pairs.load_sources(
            train_matching.sequence_paths(cfg.data_root, cfg.val_sequences), geo, opts,
            max_region=a.max_region, extra_stills=False, threads=1, seed=cfg.seed + 1000,
            cache_dir=cfg.cache_dir)
        smp = pairs.PairSampler(geo, opts, cache, None, seed=7)
        predict = train_matching.make_predict(m)
        maps, hs = [], []
        for i in range(a.batches):
            b = smp.batch(i, 64)
            maps.append(np.asarray(predict(params, b.templates, b.searches)))
            hs.append(b.heights)
        r = train_matching.peak_ranking(np.concatenate(maps), np.concatenate(hs))
        rows.append((w, r))
        print(f"{w}: better template has the higher peak in {100 * r['rank_agreement']:.1f} % "
              f"of {r['pairs']} comparisons; corr(peak, IoU) {r['corr']:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
