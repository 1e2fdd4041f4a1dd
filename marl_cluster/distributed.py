"""Many processes (machines) training one run, with `jax.distributed`.

Every process runs the same program. `initialize` joins them into one JAX system: afterwards
`jax.devices()` lists every process's devices, the trainer's battle mesh spans all of them (each
process simulates and learns from its share of the battles), and the compiler's collectives
average the gradients across processes (on CPUs through gloo). Only process 0 writes metrics,
plots and evaluations; every process takes part in checkpoints, which orbax coordinates.

Where the settings come from, first found wins: the flags, then the environment variables
`JAX_COORDINATOR_ADDRESS` (host:port of process 0), `JAX_NUM_PROCESSES`, `JAX_PROCESS_ID`.
"""

from __future__ import annotations

import dataclasses
import os

ENV_COORDINATOR = "JAX_COORDINATOR_ADDRESS"
ENV_NUM_PROCESSES = "JAX_NUM_PROCESSES"
ENV_PROCESS_ID = "JAX_PROCESS_ID"


@dataclasses.dataclass(frozen=True)
class DistConfig:
    """How this process joins a multi-process run. `num_processes == 1`: a single process."""

    coordinator: str | None = None
    num_processes: int = 1
    process_id: int = 0
    timeout_s: int = 120  # to connect at start, and to notice a process that died

    def __post_init__(self):
        c = "DistConfig"
        if not isinstance(self.num_processes, int) or self.num_processes < 1:
            raise ValueError(f"{c}.num_processes must be an integer >= 1, got {self.num_processes!r}")
        if not isinstance(self.process_id, int) or not 0 <= self.process_id < self.num_processes:
            raise ValueError(
                f"{c}.process_id must be in [0, {self.num_processes - 1}] for {self.num_processes} processes, "
                f"got {self.process_id!r}"
            )
        if self.num_processes > 1:
            if not self.coordinator:
                raise ValueError(
                    f"{c}.coordinator is missing: {self.num_processes} processes need the host:port of process 0 "
                    f"(--coordinator or {ENV_COORDINATOR})"
                )
            host, _, port = self.coordinator.rpartition(":")
            if not host or not port.isdigit():
                raise ValueError(f"{c}.coordinator must be host:port, got {self.coordinator!r}")
        if not isinstance(self.timeout_s, int) or self.timeout_s < 1:
            raise ValueError(f"{c}.timeout_s must be a positive integer, got {self.timeout_s!r}")

    @property
    def multi(self) -> bool:
        return self.num_processes > 1


def _int_env(name: str):
    text = os.environ.get(name)
    if text is None or text == "":
        return None
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"environment variable {name} must be an integer, got {text!r}") from None


def resolve(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None,
            timeout_s: int = 120) -> DistConfig:
    """The `DistConfig` from flags (None = unset) and the environment; raises ValueError naming
    the setting that is wrong."""
    n = num_processes if num_processes is not None else _int_env(ENV_NUM_PROCESSES)
    pid = process_id if process_id is not None else _int_env(ENV_PROCESS_ID)
    addr = coordinator or os.environ.get(ENV_COORDINATOR) or None
    n = 1 if n is None else n
    if n > 1 and pid is None:
        raise ValueError(f"process id is missing for a {n}-process run (--process-id or {ENV_PROCESS_ID})")
    return DistConfig(coordinator=addr, num_processes=n, process_id=0 if pid is None else pid, timeout_s=timeout_s)


SHUTDOWN_TIMEOUT_S = 4 * 3600


def initialize(dist: DistConfig) -> None:
    """Join the multi-process run (nothing for a single process). Must run before any JAX
    computation. A process that cannot reach the others within `timeout_s`, or whose peer stops
    sending heartbeats for that long, fails with JAX's error instead of waiting forever."""
    if not dist.multi:
        return
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        coordinator_address=dist.coordinator,
        num_processes=dist.num_processes,
        process_id=dist.process_id,
        initialization_timeout=dist.timeout_s,
        heartbeat_timeout_seconds=dist.timeout_s,
        # the other processes wait at JAX's shutdown barrier while process 0 evaluates alone (minutes
        # for 1,000 episodes), so the barrier gets hours; heartbeats still catch a dead peer
        shutdown_timeout_seconds=max(dist.timeout_s, SHUTDOWN_TIMEOUT_S),
    )


def is_primary() -> bool:
    """Whether this process writes the run's files (process 0)."""
    import jax

    return jax.process_index() == 0


def host_copy(tree):
    """A pytree of (replicated) global arrays as NumPy arrays on this host, so one process can
    use them alone (e.g. to evaluate) without a computation every process must join."""
    import jax
    import numpy as np

    def one(a):
        if isinstance(a, jax.Array) and not a.is_fully_addressable:
            return np.asarray(a.addressable_data(0))
        return np.asarray(a)

    return jax.tree_util.tree_map(one, tree)


SHARED_TOKEN = ".shared_dir_token"  # written by process 0 into the run directory


def check_shared_dir(out: str) -> None:
    """Every process of a multi-process run must be given the same run directory on a filesystem
    they all see: orbax's checkpoints wait for every process's part in that directory, so
    processes given different directories would wait for each other for good. Process 0 writes a
    random token into `out`; every process reads its own `out` and compares it with process 0's
    token (broadcast); if any process misses it, every process raises the same ValueError, before
    anything compiles. Nothing for a single process. Call after process 0 has prepared `out`."""
    import jax

    if jax.process_count() == 1:
        return
    import secrets

    import numpy as np
    from jax.experimental import multihost_utils

    path = os.path.join(out, SHARED_TOKEN)
    mine = np.zeros(16, np.uint8)
    if is_primary():
        token = secrets.token_bytes(16)
        with open(path + ".tmp", "wb") as f:
            f.write(token)
        os.replace(path + ".tmp", path)
        mine = np.frombuffer(token, np.uint8).copy()
    want = np.asarray(multihost_utils.broadcast_one_to_all(mine)).astype(np.uint8).tobytes()
    try:
        with open(path, "rb") as f:
            seen = f.read()
    except OSError:
        seen = b""
    ok = np.asarray(multihost_utils.process_allgather(np.int32(seen == want)))
    if not ok.all():
        lost = [int(i) for i in np.flatnonzero(ok == 0)]
        raise ValueError(
            f"the processes of this run do not share one run directory: process(es) {lost} of "
            f"{jax.process_count()} do not see process 0's files in their --out (this process: {out!r}). "
            "Give every process the same --out, on a filesystem they all see")
