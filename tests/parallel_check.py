"""Run by tests/test_parallel.py in a fresh process with 4 simulated CPU devices
(``XLA_FLAGS`` must be set before jax is imported): the same training on one device and
split over several. Prints one JSON line of results; the test asserts on them."""
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                           " --xla_force_host_platform_device_count=4").strip()
ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "experiments"), str(ROOT / "tests")]


import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from common import load_config  # noqa: E402
from conftest import load_module, synthetic_sequences  # noqa: E402
from rdt_jax import parallel, reinforce, train_matching, train_policy, weights  # noqa: E402
from rdt_jax.errors import InputError  # noqa: E402


def max_diff(a, b):
    return max(float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
               for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


def matching_config():
    return load_module(ROOT / "experiments/configs/matching_smoke.py").get_config()


def main():
    t0 = time.time()
    out = {"devices": jax.local_device_count()}
    seen = []                         # every rollout the training loops make
    rollout = reinforce.rollout

    def spy(*a, **k):
        r = rollout(*a, **k)
        seen.append(r)
        return r

    train_policy.reinforce.rollout = spy
    try:
        reinforce.rollout(*(jnp.zeros(1),) * 5, None, None, None, 8,
                          mesh=parallel.mesh(4))
        out["indivisible_error"] = ""
    except ValueError as e:
        out["indivisible_error"] = str(e)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = synthetic_sequences(tmp / "data", n_frames=24)
        # policy: one update of 4 episodes, on one device and one episode per device
        params = {}
        for n in (1, 4):
            cfg = load_config(str(ROOT / "experiments/configs/policy_smoke.py"),
                              [f"devices={n}", "batch=4", "episodes=4"])
            r = train_policy.train(cfg, str(tmp / f"policy{n}"), str(data), progress=False)
            out[f"policy_updates_{n}"] = r["updates"]
            params[n] = weights.load(r["weights"])[2]
        out["policy_spread"] = [len(r.maps.sharding.device_set) for r in seen]
        # the same episodes, tracked on one device and split over four: the same rollout
        out["rollout_identical"] = len(seen) == 2 and all(
            np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
            for x, y in zip(jax.tree_util.tree_leaves(seen[0]), jax.tree_util.tree_leaves(seen[1])))
        # a batch that does not split: refused before the run writes anything
        errors = []
        cfg = load_config(str(ROOT / "experiments/configs/policy_smoke.py"), ["devices=4", "batch=6", "episodes=6"])
        try:
            train_policy.train(cfg, str(tmp / "odd_policy"), str(data), progress=False)
        except InputError as e:
            errors.append(str(e))
        mcfg = matching_config()
        mcfg.devices, mcfg.batch_size = 4, 6
        try:
            train_matching.train(mcfg, tmp / "odd_matching", progress=False)
        except InputError as e:
            errors.append(str(e))
        out["odd_batch_errors"] = errors
        out["odd_batch_wrote"] = [(tmp / d).exists() for d in ("odd_policy", "odd_matching")]
        out["policy_diff"] = max_diff(params[1], params[4])
        fresh = reinforce.init_train_state(jax.random.PRNGKey(cfg.seed), reinforce.make_optimizer(),
                                           cfg.pool_size, 1, 1, train_policy.policy_net(cfg)).params
        out["policy_moved"] = max_diff(params[1], fresh)   # the update did something
        out["t_policy"] = time.time() - t0
        # matching: 3 steps of 8 pairs, on one device and 2 pairs per device
        res = {}
        for n in (1, 4):
            cfg = matching_config()
            cfg.val_every, cfg.val_batches, cfg.num_steps, cfg.devices = 0, 0, 3, n
            res[n] = train_matching.train(cfg, tmp / f"match{n}", progress=False)
            out[f"matching_steps_{n}"] = res[n]["step"]
        out["matching_diff"] = max_diff(res[1]["params"], res[4]["params"])
        out["matching_scale"] = max(float(np.max(np.abs(x)))
                                    for x in jax.tree_util.tree_leaves(res[1]["params"]))
    out["t_all"] = time.time() - t0
    print(json.dumps(out))


if __name__ == "__main__":
    main()
