"""Train a tiny run for a few updates and save the parameters: the worker of test_distributed.

    python tests/dist_worker.py OUT.npz DEVICES_PER_PROCESS [COORDINATOR NUM_PROCESSES PROCESS_ID [TIMEOUT_S]]

Run as its own process (XLA's device count is fixed when JAX starts), once per process of a
multi-process run. Writes OUT.npz with every parameter (flattened, in tree order) and the summed
episode counts of the updates.
"""

from __future__ import annotations

import sys


def main(argv: list[str]) -> int:
    out, per_process = argv[0], int(argv[1])
    from marl_cluster import distributed, parallel

    parallel.use_host_devices(per_process)
    dist = distributed.DistConfig()
    if len(argv) > 2:
        dist = distributed.DistConfig(coordinator=argv[2], num_processes=int(argv[3]), process_id=int(argv[4]),
                                      timeout_s=int(argv[5]) if len(argv) > 5 else 60)
    distributed.initialize(dist)
    import dataclasses

    import jax
    import numpy as np

    from marl_cluster.agents.train import compile_trainer, make_train
    from marl_cluster.env import default_train_config

    cfg = default_train_config("skirmish", "smoke", n_battles=8)
    cfg = dataclasses.replace(cfg, n_steps=4, n_minibatches=2, n_epochs=2, total_steps=8 * 4 * 3, seed=3)
    devices = [d for d in jax.devices()]  # every process's devices: the global battle mesh
    compiled = compile_trainer(make_train(cfg), devices)
    state = compiled.init()
    episodes = 0
    for _ in range(3):
        state, m = compiled.update(state)
        episodes += int(distributed.host_copy(m.episodes).sum())
    leaves = jax.tree_util.tree_leaves(distributed.host_copy(state.params))
    np.savez(out, *[np.asarray(a) for a in leaves], episodes=episodes, n_devices=len(devices),
             local=len(jax.local_devices()))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
