"""Where one PPO update's time goes: the trainer's own stages, each jitted alone and timed in turn.

    python -m benchmarks.update_profile                      # hill, fast, k = 4, 256 battles
    python -m benchmarks.update_profile --k 45               # the independent decomposition
    python -m benchmarks.update_profile --map flat --repeats 7 --json

One update is a rollout (`n_steps` decisions in every battle) and `n_epochs` x `n_minibatches`
optimiser steps over it (`agents.train.update`). This tool compiles the whole update, the whole
rollout, the whole learning phase, and each part of them on its own, then times them all in turn,
round after round with the order reversed every other round, so drift falls on every part alike:

  rollout   physics (frame_skip ticks), clustering (warm-started K-means), rasterising (the
            observation the buffer stores and loads), the shaping potential (twice per decision),
            the auto-reset's fresh battle, the network's forward pass and the action sampling;
  learning  GAE, the minibatch shuffle, the epochs' forward passes alone, the optimiser (global
            norm clip and Adam) alone, and the whole of the epochs (forward, backward, optimiser).

The rollout's parts are run over `n_steps` real mid-training states (a short rollout is played
first and its states stacked), scanned so that no part can be hoisted out of the loop, each part's
outputs summed so none is dropped. The backward pass is what the epochs take beyond their forward
passes, the optimiser and the shuffle. Parts are timed apart, so they need not sum to the whole:
the whole update fuses across their borders; the table gives both.

Beside each time, the part's work counted from its jaxpr (`count_ops`: the FLOPs of its matrix
products, and one op per output element of every other arithmetic primitive, loops multiplied
out) gives the rates it achieves, and three probes give this CPU's practical ceilings in the same
process: a 1024 x 1024 f32 matrix product (GFLOP/s), a long fused chain of multiply-adds on an
array that fits in cache (Gop/s), and a pass over an array far larger than the caches (GB/s).
One device: the parts of the program one device runs (the trainer shards battles over
devices; XLA may still use several threads for a large product).
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import sys
import time

COLUMNS = [
    ("part", ""), ("ms_per_update", ",.1f"), ("share_of_update", ".1%"), ("matmul_gflop", ".2f"),
    ("matmul_gflop_per_s", ".1f"), ("other_gop", ".2f"), ("other_gop_per_s", ".2f"),
]


def _total(tree):
    """The sum of every leaf of `tree` as one f32 scalar: keeps every output alive under jit."""
    import jax
    import jax.numpy as jnp

    return sum(jnp.sum(x.astype(jnp.float32)) for x in jax.tree_util.tree_leaves(tree))


# primitives that move or reshape data without arithmetic: not counted as operations
_STRUCTURAL = {
    "reshape", "broadcast_in_dim", "transpose", "slice", "dynamic_slice", "dynamic_update_slice", "gather",
    "scatter", "scatter-add", "scatter_add", "concatenate", "squeeze", "expand_dims", "convert_element_type",
    "copy", "copy_p", "iota", "pad", "rev", "select_and_gather_add", "device_put", "pjit", "closed_call",
    "custom_jvp_call", "custom_vjp_call", "custom_vjp_call_jaxpr", "random_bits", "random_wrap", "random_unwrap",
    "random_seed", "threefry2x32", "sharding_constraint", "split", "stop_gradient",
}


def count_ops(jaxpr, mult: float = 1.0) -> tuple[float, float]:
    """(matrix-product FLOPs, other arithmetic ops) of a jaxpr, loops multiplied out.

    A `dot_general` costs 2 x (output elements) x (contracted size); every other arithmetic
    primitive counts one op per output element (data movement is not counted). A `scan` multiplies
    its body by its length; a `while` body (trip count unknown when traced) is counted once, and
    `cond` counts its costliest branch. XLA's own cost analysis counts every loop body once, which
    is why it is not used here.
    """
    import math

    dots, other = 0.0, 0.0
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        subs = []
        if name == "scan":
            subs = [(eqn.params["jaxpr"].jaxpr, mult * eqn.params["length"])]
        elif name == "while":
            subs = [(eqn.params["body_jaxpr"].jaxpr, mult), (eqn.params["cond_jaxpr"].jaxpr, mult)]
        elif name == "cond":
            costs = [count_ops(b.jaxpr, mult) for b in eqn.params["branches"]]
            d, o = max(costs, key=lambda c: c[0] + c[1])
            dots, other = dots + d, other + o
            continue
        else:
            for v in eqn.params.values():  # pjit, custom_jvp/vjp, remat: one inner jaxpr
                inner = getattr(v, "jaxpr", None)
                if inner is not None and hasattr(inner, "eqns"):
                    subs.append((inner, mult))
                elif hasattr(v, "eqns"):
                    subs.append((v, mult))
        if subs:
            for sub, m in subs:
                d, o = count_ops(sub, m)
                dots, other = dots + d, other + o
            continue
        if name == "dot_general":
            (lc, _), _ = eqn.params["dimension_numbers"]
            lhs = eqn.invars[0].aval.shape
            contracted = math.prod(lhs[i] for i in lc)
            out = math.prod(eqn.outvars[0].aval.shape)
            dots += mult * 2.0 * out * contracted
        elif name not in _STRUCTURAL:
            other += mult * sum(math.prod(getattr(v.aval, "shape", ())) for v in eqn.outvars)
    return dots, other


def build_parts(map_name: str, preset: str, k: int, battles: int, warmup_updates: int):
    """{part: (compiled fn, args)} for one configuration, and its TrainConfig."""
    import jax
    import jax.numpy as jnp
    import optax

    from marl_cluster.agents import train as T
    from marl_cluster.env import default_train_config
    from marl_cluster.sim import rollout as sim_rollout

    decomposition = "independent" if k == 45 else "kmeans"
    cfg = default_train_config(map_name, preset, n_battles=battles, decomposition=decomposition,
                               k=4 if k == 45 else k)
    trainer = T.make_train(cfg)
    P = trainer.parts
    env, prm = P.env, P.env_params
    n_t, n_b = cfg.n_steps, P.n_battles

    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    update = jax.jit(trainer.update)
    for _ in range(warmup_updates):  # mid-training battles and a trained-a-little policy
        state, _ = update(state)

    # the states of one rollout, stacked [T, B, ...], and the actions the policy took in them
    variables = T.variables_of(P, state.params, state.batch_stats)

    def play(env_state, key):
        def step(c, k):
            es, = c
            k_act, k_env = jax.random.split(k)
            logits, _, _ = T.forward(P, variables, jax.vmap(P.buffer.load)(jax.vmap(P.buffer.store)(es)), False)
            act = P.dist.postprocess(P.dist.sample_no_postprocessing(logits, k_act))
            _, nxt, _, _, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(jax.random.split(k_env, n_b), es, act, prm)
            return (nxt,), (es, act)

        return jax.lax.scan(step, (env_state,), jax.random.split(key, n_t))[1]

    states, actions = jax.jit(play)(state.env_state, jax.random.PRNGKey(1))
    ro = jax.jit(functools.partial(T.rollout, P))(state)
    batch = jax.jit(functools.partial(T.advantages, P))(ro)
    keys = jax.random.split(jax.random.PRNGKey(2), n_t)

    def over_steps(fn):
        """fn(state [B], action [B], key) -> outputs, scanned over the T stacked states."""

        def run(states, actions, keys):
            def body(acc, x):
                s, a, k = x
                return acc + _total(fn(s, a, k)), None

            return jax.lax.scan(body, jnp.float32(0.0), (states, actions, keys))[0]

        return run

    def physics(s, a, k):
        return jax.vmap(lambda b: sim_rollout.run_ticks(b, prm.scenario, cfg.env.sim.frame_skip))(s.battle)

    def clustering(s, a, k):
        return jax.vmap(env.cluster)(jax.random.split(k, n_b), s.battle, s.groups)

    def rasterising(s, a, k):
        return jax.vmap(lambda e: P.buffer.load(P.buffer.store(e)))(s)

    def potential(s, a, k):  # twice per decision: before and after its ticks
        return 2.0 * jax.vmap(env.potential)(s.battle)

    def reset(s, a, k):
        return jax.vmap(env._fresh, in_axes=(0, None))(jax.random.split(k, n_b), prm)

    def env_step(s, a, k):
        return jax.vmap(env.step, in_axes=(0, 0, 0, None))(jax.random.split(k, n_b), s, a, prm)

    def network(s, a, k):  # on the observations the rollout stored: forward, sample, log-prob
        logits, value, _ = T.forward(P, variables, jax.vmap(P.buffer.load)(s), False)
        raw = P.dist.sample_no_postprocessing(logits, k)
        return value, P.dist.log_prob(logits, raw)

    stored = ro.traj.source  # [T, B] what the buffer kept: the network's inputs

    def learner_of(st):
        return T.LearnerState(params=st.params, batch_stats=st.batch_stats, opt_state=st.opt_state, key=st.key)

    def epochs(st, batch):
        out, _ = jax.lax.scan(lambda ls, _: T.epoch(P, ls, batch), learner_of(st), None, length=cfg.n_epochs)
        return out.params

    def shuffle(st, batch):
        return [T.minibatches(P, batch, k) for k in jax.random.split(st.key, cfg.n_epochs)]

    def forward_only(st, batch):  # the epochs' loss evaluations without their gradients
        def one(acc, mb):
            mb = mb.replace(advantage=(mb.advantage - mb.advantage.mean()) / (mb.advantage.std() + 1e-8))
            total, _ = T.loss(P, st.params, st.batch_stats, mb, st.key)
            return acc + total, None

        mbs = T.minibatches(P, batch, st.key)
        acc = jnp.float32(0.0)
        for _ in range(cfg.n_epochs):
            acc = jax.lax.scan(one, acc, mbs)[0]
        return acc

    def optimiser(st, batch):  # n_epochs x n_minibatches clip + Adam steps on a fixed gradient
        grads = jax.tree_util.tree_map(lambda p: jnp.full_like(p, 1e-3), st.params)

        def one(c, _):
            params, opt = c
            upd, opt = P.tx.update(grads, opt, params)
            return (optax.apply_updates(params, upd), opt), None

        return jax.lax.scan(one, (st.params, st.opt_state), None, length=cfg.n_epochs * cfg.n_minibatches)[0][0]

    def gae(ro):
        return T.advantages(P, ro)

    def compile_(fn, *args):
        dots, other = count_ops(jax.make_jaxpr(fn)(*args).jaxpr)
        return jax.jit(fn).lower(*args).compile(), args, (dots, other)

    ro_args = (states, actions, keys)
    parts = {
        "update (whole)": compile_(trainer.update, state),
        "rollout (whole)": compile_(functools.partial(T.rollout, P), state),
        "  env.step (all of it)": compile_(over_steps(env_step), *ro_args),
        "    physics": compile_(over_steps(physics), *ro_args),
        "    clustering": compile_(over_steps(clustering), *ro_args),
        "    rasterising": compile_(over_steps(rasterising), *ro_args),
        "    shaping potential": compile_(over_steps(potential), *ro_args),
        "    auto-reset battle": compile_(over_steps(reset), *ro_args),
        "  network forward + sampling": compile_(over_steps(network), stored, actions, keys),
        "learning (GAE + epochs)": compile_(lambda st, r: epochs(st, T.advantages(P, r)), state, ro),
        "  GAE": compile_(gae, ro),
        "  minibatch shuffle": compile_(shuffle, state, batch),
        "  epochs' forward passes": compile_(forward_only, state, batch),
        "  optimiser (clip + Adam)": compile_(optimiser, state, batch),
    }
    return cfg, parts


def ceilings(repeats: int) -> dict:
    """This CPU's practical ceilings in this process: f32 matmul GFLOP/s, in-cache elementwise
    Gop/s and out-of-cache GB/s (read plus write)."""
    import jax
    import jax.numpy as jnp

    n = 1024
    a = jnp.ones((n, n), jnp.float32)
    mm = jax.jit(lambda x: x @ x).lower(a).compile()
    small = jnp.ones((2**18,), jnp.float32)  # 1 MiB: stays in cache

    def chain(x):  # 32 multiply-adds per element, fused into one loop
        for _ in range(32):
            x = x * 0.999 + 0.001
        return x

    ops = jax.jit(chain).lower(small).compile()
    big = jnp.ones((16 * 2**20,), jnp.float32)  # 64 MiB, far beyond the caches
    ew = jax.jit(lambda x: x * 1.0001 + 1.0).lower(big).compile()
    out = {}
    for name, fn, arg, work in (("matmul_gflop_per_s", mm, a, 2 * n**3 / 1e9),
                                ("elementwise_gop_per_s", ops, small, 64 * small.size / 1e9),
                                ("memory_gb_per_s", ew, big, 2 * big.size * 4 / 1e9)):
        jax.block_until_ready(fn(arg))
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(arg))
            ts.append(time.perf_counter() - t0)
        out[name] = work / statistics.median(ts)
    return out


def profile(map_name: str, preset: str, k: int, battles: int, repeats: int, warmup_updates: int) -> dict:
    from marl_cluster import parallel

    parallel.use_host_devices(1)
    import jax

    print(f"  compiling the parts of {map_name}, {preset}, k={k}, {battles} battles ...", file=sys.stderr,
          flush=True)
    cfg, parts = build_parts(map_name, preset, k, battles, warmup_updates)
    for fn, args, _ in parts.values():  # warm-up
        jax.block_until_ready(fn(*args))
    times = {name: [] for name in parts}
    order = list(parts)
    print(f"  timing {len(parts)} parts, {repeats} rounds ...", file=sys.stderr, flush=True)
    for r in range(repeats):
        for name in order if r % 2 == 0 else order[::-1]:
            fn, args, _ = parts[name]
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            times[name].append(time.perf_counter() - t0)
    whole = statistics.median(times["update (whole)"])
    rows = []
    for name, (_, _, (dots, other)) in parts.items():
        med = statistics.median(times[name])
        rows.append({
            "part": name, "ms_per_update": 1e3 * med, "share_of_update": med / whole,
            "matmul_gflop": dots / 1e9, "matmul_gflop_per_s": dots / 1e9 / med,
            "other_gop": other / 1e9, "other_gop_per_s": other / 1e9 / med, "times_s": times[name],
        })
    by = {r["part"].strip(): r for r in rows}
    rest = (by["learning (GAE + epochs)"]["ms_per_update"] - by["GAE"]["ms_per_update"]
            - by["epochs' forward passes"]["ms_per_update"] - by["optimiser (clip + Adam)"]["ms_per_update"]
            - by["minibatch shuffle"]["ms_per_update"])
    rows.append({"part": "  backward passes (the remainder)", "ms_per_update": rest,
                 "share_of_update": rest / (1e3 * whole), "matmul_gflop": float("nan"),
                 "matmul_gflop_per_s": float("nan"), "other_gop": float("nan"), "other_gop_per_s": float("nan"),
                 "times_s": []})
    return {
        "map": map_name, "preset": preset, "k": k, "battles": battles, "n_steps": cfg.n_steps,
        "n_epochs": cfg.n_epochs, "n_minibatches": cfg.n_minibatches, "head": cfg.head,
        "decisions_per_update": cfg.steps_per_update,
        "decisions_per_s": cfg.steps_per_update / whole, "rows": rows, "ceilings": ceilings(repeats),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.update_profile", description=__doc__.splitlines()[0])
    ap.add_argument("--map", default="hill")
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--k", type=int, default=4, help="groups; 45 = the independent decomposition")
    ap.add_argument("--battles", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5, help="timing rounds (the median is reported)")
    ap.add_argument("--warmup-updates", type=int, default=3,
                    help="updates trained before profiling, so battles are mid-episode")
    ap.add_argument("--json", action="store_true", help="one JSON object")
    args = ap.parse_args(argv)
    from marl_cluster.config import PRESETS
    from marl_cluster.sim.maps import MAPS

    if args.map not in MAPS:
        ap.error(f"--map {args.map!r} is unknown; known maps: {', '.join(sorted(MAPS))}")
    if args.preset not in PRESETS:
        ap.error(f"--preset {args.preset!r} is unknown; known presets: {', '.join(PRESETS)}")
    for name in ("k", "battles", "repeats"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be positive, got {getattr(args, name)}")
    if args.warmup_updates < 0:
        ap.error(f"--warmup-updates must be 0 or more, got {args.warmup_updates}")
    out = profile(args.map, args.preset, args.k, args.battles, args.repeats, args.warmup_updates)
    if args.json:
        print(json.dumps(out))
        return 0
    from benchmarks.common import emit

    print(f"{out['map']}, {out['preset']}, k={out['k']}, {out['battles']} battles, one device: "
          f"{out['decisions_per_update']:,} decisions per update, {out['decisions_per_s']:,.0f} decisions/s")
    emit(out["rows"], COLUMNS, False)
    c = out["ceilings"]
    print(f"this CPU in this process: f32 matmul {c['matmul_gflop_per_s']:.1f} GFLOP/s, in-cache elementwise "
          f"{c['elementwise_gop_per_s']:.2f} Gop/s, memory {c['memory_gb_per_s']:.1f} GB/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
