"""Data parallelism (rdt_jax/parallel.py): one device here, four simulated in a subprocess."""
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

from rdt_jax import parallel

ROOT = Path(__file__).resolve().parents[1]


def test_one_device_needs_no_mesh_and_leaves_arrays_alone():
    assert parallel.mesh(1) is None and parallel.size(None) == 1
    assert parallel.device_count(0) == jax.local_device_count()
    x = {"a": jnp.arange(6.0).reshape(3, 2)}
    assert parallel.replicate(x, None) is x and parallel.shard(x, None) is x
    parallel.check_divisible(7, None)          # anything splits over one device


@pytest.mark.parametrize("n", [-1, 10_000])
def test_more_devices_than_the_machine_has_is_a_clear_error(n):
    with pytest.raises(ValueError, match="device"):
        parallel.mesh(n)


def test_split_over_simulated_devices_matches_one_device():
    """Four CPU devices in a fresh process: policy training with its episodes split over
    them tracks the same rollout as one device, bit for bit, and ends with its parameters
    (to float round-off, far below the step); matching training with its pairs split ends
    with one device's parameters to round-off; a batch that does not split is refused.
    The process inherits the compile mode (``make test``: optimisations off, which builds in
    half the time); both modes give a bit-identical rollout."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("XLA_FLAGS", None)
    r = subprocess.run([sys.executable, str(ROOT / "tests" / "parallel_check.py")],
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["devices"] == 4
    assert "does not split over 4 devices" in out["indivisible_error"]
    # policy: one update of 4 episodes; the 4-device rollout's maps lie on all 4 devices
    assert out["policy_updates_1"] == out["policy_updates_4"] == 1
    assert out["policy_spread"] == [1, 4]
    assert out["rollout_identical"]                          # bit for bit (map mode, a CPU)
    assert len(out["odd_batch_errors"]) == 2 and not any(out["odd_batch_wrote"])
    assert all("does not split over 4 devices" in e for e in out["odd_batch_errors"])
    assert out["policy_moved"] > 1e-5                        # the update moved the weights
    assert out["policy_diff"] < 1e-3 * out["policy_moved"]   # ... and the same way on both
    # matching: 3 steps of 8 pairs, 2 per device
    assert out["matching_steps_1"] == out["matching_steps_4"] == 3
    assert out["matching_diff"] < 1e-5 * max(1.0, out["matching_scale"])


def test_training_loops_refuse_a_device_count_before_writing_anything(tmp_path):
    sys.path.insert(0, str(ROOT / "experiments"))
    from common import load_config
    from rdt_jax import train_matching, train_policy
    from rdt_jax.errors import InputError
    too_many = jax.local_device_count() + 1
    cfg = load_config(str(ROOT / "experiments/configs/policy_smoke.py"), [f"devices={too_many}"])
    with pytest.raises(InputError, match=f"devices={too_many}: this machine has"):
        train_policy.train(cfg, str(tmp_path / "policy"), str(tmp_path), progress=False)
    from conftest import load_module
    mcfg = load_module(ROOT / "experiments/configs/matching_smoke.py").get_config()
    mcfg.devices = too_many
    with pytest.raises(InputError, match="devices="):
        train_matching.train(mcfg, tmp_path / "matching", progress=False)
    assert not (tmp_path / "policy").exists() and not (tmp_path / "matching").exists()
