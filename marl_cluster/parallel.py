"""Spreading battles over devices and over the cache: the 1-D battle mesh and chunked maps.

XLA's CPU backend runs one device's program on one thread, so on a CPU the way to use every core
is to expose each core as a device (`use_host_devices`, before JAX is imported) and shard the
battle axis over a 1-D mesh (`over_devices`). Within a device, `in_chunks` walks the battles a
cache-sized chunk at a time, so a chunk's ticks run while its state stays in cache.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

BATTLE_AXIS = "battles"


def usable_cores() -> int:
    """The cores this process may run on: its CPU affinity (`taskset`, a container's cpuset), not
    the machine's count, so that a process pinned to one core gets one device and not a device
    per core of the machine all sharing that one core."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):  # no affinity on this platform
        return os.cpu_count() or 1


def use_host_devices(n: int | None = None) -> None:
    """Ask XLA for `n` CPU devices (default: one per usable core, `usable_cores`). Must run before
    JAX is imported; does nothing if the user already set the device count in XLA_FLAGS."""
    if "jax" in sys.modules:
        return
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" in flags:
        return
    n = n or usable_cores()
    os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


def resolve_devices(n: int | None) -> list:
    """The first `n` local devices (all if None), with a clear error when there are too few."""
    import jax

    devices = jax.local_devices()
    if n is None:
        return devices
    if not isinstance(n, int) or n < 1 or n > len(devices):
        raise ValueError(
            f"devices must be an integer in [1, {len(devices)}] (local devices: {len(devices)}), got {n!r}; "
            "on a CPU, XLA_FLAGS=--xla_force_host_platform_device_count=N gives N devices"
        )
    return devices[:n]


def check_divisible(field: str, n_battles: int, n_devices: int) -> None:
    """Raise unless the battles split evenly over the devices."""
    if n_battles % n_devices:
        raise ValueError(f"{field}={n_battles} must be divisible by the number of devices ({n_devices})")


# A battle's collision pass works on [U, U] float32 pair arrays, and XLA materialises each one for
# the whole batch of battles it is handed; past the caches the tick turns memory-bound. On one
# device of the AMD EPYC (2026-12-25, docs/performance.md) the tick ran fastest at about 1M pairs
# a chunk: 180 v 180 (U = 360) 1.4-1.8x faster in chunks of 8 battles than of 32, 90 v 90 1.7-2.9x
# in chunks of 32 than of 128, while 45 v 45 ran alike (within the drift) at 64, 128 and 256. The
# budget is set a little above 1M so that the 45-v-45 maps' 128 battles a device (up to U = 110)
# stay one chunk, as they were measured and trained before it.
PAIR_BUDGET = 3 * 2**19


def cache_battles(n_units: int) -> int:
    """Battles per cache chunk for battles of `n_units` units: about `PAIR_BUDGET` unit pairs
    (at least 1)."""
    return max(1, PAIR_BUDGET // max(1, n_units) ** 2)


def chunk_size(n: int, chunk: int) -> int:
    """The largest divisor of `n` that is at most `chunk` (so chunks tile the batch exactly)."""
    c = max(1, min(chunk, n))
    while n % c:
        c -= 1
    return c


def in_chunks(fn: Callable, tree, chunk: int):
    """Apply `fn` (a function of a [C, ...] batch) to `tree`'s leading [B] axis, `chunk` battles
    at a time, with `lax.map`; returns the outputs concatenated back to [B]."""
    import jax

    b = jax.tree_util.tree_leaves(tree)[0].shape[0]
    c = chunk_size(b, chunk)
    if c == b:
        return fn(tree)
    split = jax.tree_util.tree_map(lambda a: a.reshape((b // c, c) + a.shape[1:]), tree)
    out = jax.lax.map(fn, split)
    return jax.tree_util.tree_map(lambda a: a.reshape((b,) + a.shape[2:]), out)


def over_devices(fn: Callable, devices: list, n_args: int = 1):
    """Run `fn` on every device with its share of the battle axis of each of its `n_args`
    arguments (`shard_map` over a 1-D mesh). One device: `fn` itself."""
    import jax
    from jax.sharding import Mesh, PartitionSpec

    if len(devices) == 1:
        return fn
    mesh = Mesh(devices, (BATTLE_AXIS,))
    spec = PartitionSpec(BATTLE_AXIS)
    # check_vma=False: per-battle code starts scans from constants (zeros), which is fine here
    return jax.shard_map(fn, mesh=mesh, in_specs=(spec,) * n_args, out_specs=spec, check_vma=False)
