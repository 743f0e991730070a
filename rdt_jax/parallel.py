"""Data parallelism over the local devices: one 1-D mesh, the batch split along it.

- ``mesh(devices)``: a ``jax.sharding.Mesh`` over the first ``devices`` local devices
  (axis ``"batch"``), or ``None`` for one device: every caller then runs unchanged.
- ``replicate(tree, mesh)`` / ``shard(tree, mesh)``: place a pytree whole on every device,
  or split along its leading axis (which must divide by the device count).

Policy rollouts split their episodes over the mesh (``reinforce.rollout(mesh=...)``, a
``shard_map``: each device tracks its share of the episodes in its own loop) and the
update then reads them where they lie; matching training splits each batch of pairs, and
XLA's partitioner inserts the gradient all-reduce. On a CPU the devices can be simulated
for tests: ``XLA_FLAGS=--xla_force_host_platform_device_count=4`` before jax is imported.
"""
from __future__ import annotations

from typing import Any, Optional

import jax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from rdt_jax.errors import InputError

AXIS = "batch"


def device_count(devices: int = 1) -> int:
    """``devices`` checked against the local devices; 0 means all of them."""
    have = jax.local_device_count()
    n = have if int(devices) == 0 else int(devices)
    if n < 1 or n > have:
        raise InputError(f"devices={devices}: this machine has {have} "
                         f"{jax.default_backend()} device(s) (0 uses all)")
    return n


def mesh(devices: int = 1) -> Optional[Mesh]:
    """A 1-D mesh over the first ``devices`` local devices (0: all); ``None`` for one."""
    n = device_count(devices)
    if n == 1:
        return None
    return Mesh(jax.local_devices()[:n], (AXIS,))


def size(m: Optional[Mesh]) -> int:
    return 1 if m is None else m.devices.size


def check_divisible(n: int, m: Optional[Mesh], what: str = "batch") -> None:
    if n % size(m):
        raise InputError(f"{what} {n} does not split over {size(m)} devices; "
                         f"use a multiple of {size(m)}")


def replicate(tree: Any, m: Optional[Mesh]) -> Any:
    """The pytree on every device of ``m`` (unchanged without a mesh)."""
    if m is None:
        return tree
    return jax.device_put(tree, NamedSharding(m, PartitionSpec()))


def shard(tree: Any, m: Optional[Mesh]) -> Any:
    """Each leaf split along its leading axis over ``m`` (unchanged without a mesh)."""
    if m is None:
        return tree
    for leaf in jax.tree_util.tree_leaves(tree):
        check_divisible(leaf.shape[0], m, "leading axis")
    return jax.device_put(tree, NamedSharding(m, PartitionSpec(AXIS)))
