"""`make test` compiles most of the suite with XLA's backend (LLVM) optimisations off
(``JAX_DISABLE_MOST_OPTIMIZATIONS=1``): the same programs, built faster. This checks that
such a build tracks as the optimised one does, to float rounding, so the tests read the
tracker users run. The tests marked ``exact`` run optimised."""
import jax
import numpy as np
import pytest

from rdt_jax import Tracker, synthetic

pytestmark = pytest.mark.exact


def _track(make, frames, box, unoptimised):
    saved = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", unoptimised)
    jax.clear_caches()        # compiled programs are cached regardless of the setting
    try:
        return make().track(frames, box)
    finally:
        jax.config.update("jax_disable_most_optimizations", saved)
        jax.clear_caches()


def test_unoptimised_build_tracks_as_the_optimised_one():
    make = Tracker.from_pretrained         # the shipped tracker: matcher, policy, rdt
    seq = synthetic.make_sequence(3, n_frames=12, size=(160, 120), target_size=(24, 20),
                                  motion="walk", speed=2.0)
    frames = [seq.frame(i) for i in range(len(seq))]
    fast = _track(make, frames, seq.gt[0], unoptimised=False)
    slow = _track(make, frames, seq.gt[0], unoptimised=True)
    assert fast.shape == (12, 4) and np.isfinite(fast).all()
    assert np.abs(fast[1:] - seq.gt[1:]).max() < 10           # both track the target
    # rounding, which a trajectory carries on: measured 5e-3 px at most on these 12 frames
    np.testing.assert_allclose(slow, fast, rtol=0, atol=0.05)
