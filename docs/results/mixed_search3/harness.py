"""Harness for the mixed-army map search: build a MapSpec from a dict, play blob (unit level),
trivial group policies (env, kmeans) and parametrised reference policies (env, kmeans_features / kmeans)."""
import json, sys, time
import jax, jax.numpy as jnp, numpy as np
from marl_cluster import evaluation
from marl_cluster.config import EnvConfig, SimConfig, Stance
from marl_cluster.env import ClusterEnv
from marl_cluster.sim import maps, rollout, scripted
from marl_cluster.sim.formations import Arc, Block
from marl_cluster.sim.maps import MapSpec, Squad
from marl_cluster.control.group_scripted import TRIVIAL_GROUP_POLICIES
from marl_cluster.sim.types import WIN, LOSS, TIMEOUT


def form(d):
    d = dict(d)
    kind = d.pop("kind")
    if "center" in d:
        d["center"] = tuple(d["center"])
    return Block(**d) if kind == "block" else Arc(**d)


def make_spec(cfg):
    """cfg: {"zshare", "squads": [{"form": {...}, "stance", "goal", "n", "unit"}], "terrain", "time", "ally": [x,y]}"""
    sq = cfg["squads"]
    ne = sum(s["n"] for s in sq)
    squads = tuple(Squad(form(s["form"]), s.get("stance", "attack_move"), tuple(s["goal"]) if s.get("goal") else None,
                         share=s["n"] / ne, unit=s["unit"]) for s in sq)
    z = cfg.get("zshare", 0.4)
    ax, ay = cfg.get("ally", (12.0, 24.0))
    au = tuple(tuple(x) for x in cfg["ally_units"]) if "ally_units" in cfg else (("stalker", 1 - z), ("zealot", z))
    au = tuple((a, b) for a, b in au if b > 0)
    return MapSpec(name="mixed", size=tuple(cfg.get("size", (64.0, 48.0))), allies=Block(center=(ax, ay), cols=cfg.get("cols", 5)),
                   ally_units=au if len(au) > 1 else (), unit=au[0][0] if len(au) == 1 else "stalker",
                   n_allies=cfg.get("na", 45), squads=squads, n_enemies=ne,
                   objective=tuple(cfg["objective"]) if cfg.get("objective") else None, capture_s=cfg.get("capture_s", 2.0),
                   gates=tuple(tuple(g) for g in cfg.get("gates", ())),
                   terrain=tuple(tuple(t) for t in cfg.get("terrain", ())), time_limit_s=cfg.get("time", 60.0))


def register(cfg):
    sp = make_spec(cfg)
    maps.MAPS["mixed"] = sp
    return sp


def blob(cfg, n=64, seed=0):
    sp = register(cfg)
    sc = maps.make_scenario("mixed")
    play = rollout.make_play(sc, scripted.blob, n, 8)
    b = play(jax.random.PRNGKey(seed))
    na = sc.n_allies
    return stats(np.asarray(b.outcome), np.asarray(b.alive[:, :na].sum(1)), np.asarray(b.alive[:, na:].sum(1)))


def stats(outcome, aa, ea, tick=None):
    out = {"win": float((outcome == WIN).mean()), "loss": float((outcome == LOSS).mean()),
           "to": float((outcome == TIMEOUT).mean()), "aa": float(aa.mean()), "ea": float(ea.mean())}
    if tick is not None and (outcome == WIN).any():
        out["t_win50"] = float(np.median(tick[outcome == WIN])) * 0.0625
        out["t_win90"] = float(np.quantile(tick[outcome == WIN], 0.9)) * 0.0625
    return out


def make_env(decomp, k, stance="attack_move", hw=0.0, tw=10.0):
    return ClusterEnv(EnvConfig(sim=SimConfig(map="mixed", n_battles=1), decomposition=decomp, k=k, resolution=8,
                                stance=stance, kmeans_health_weight=hw, kmeans_type_weight=tw))


def make_player(env, policy, n):
    """policy(groups, battle, scenario, scale, theta) with theta a traced array: one compile per env."""
    params = env.evaluation_params()
    na = env.scenario.n_allies
    reset = jax.vmap(env.reset, in_axes=(0, None))
    step = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))

    def run(theta, key):
        k_reset, key = jax.random.split(key)
        obs, state = reset(jax.random.split(k_reset, n), params)

        def body(carry, k):
            obs, state = carry
            k_act, k_env = jax.random.split(k)
            actions = jax.vmap(lambda s: policy(s.groups, s.battle, env.scenario, env.config.action_scale, theta))(state)
            obs, state, _, _, _ = step(jax.random.split(k_env, n), state, actions, params)
            return (obs, state), None

        (_, final), _ = jax.lax.scan(body, (obs, state), jax.random.split(key, env.n_decisions))
        b = final.battle
        return b.outcome, b.alive[:, :na].sum(1), b.alive[:, na:].sum(1), b.tick

    f = jax.jit(run)
    return lambda theta, seed=0: stats(*[np.asarray(x) for x in f(jnp.asarray(theta, jnp.float32), jax.random.PRNGKey(seed))])


def trivials(cfg, n=64, seed=0):
    register(cfg)
    out = {}
    for name, (k, fn) in TRIVIAL_GROUP_POLICIES.items():
        env = make_env("kmeans", k)
        p = make_player(env, lambda g, b, s, a, th, fn=fn: fn(g, b, s, a), n)
        out[name] = p(np.zeros(1), seed)
    return out


def fmt(d):
    return " ".join(f"{k}={v:.2f}" for k, v in d.items())


def record(env, policy, theta, seed=0, n=4):
    """Per-decision positions [T+1, B, U, 2] and hp [T+1, B, U] of n battles."""
    params = env.evaluation_params()
    reset = jax.vmap(env.reset, in_axes=(0, None))
    step = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))
    theta = jnp.asarray(theta, jnp.float32)

    @jax.jit
    def run(key):
        k_reset, key = jax.random.split(key)
        obs, state = reset(jax.random.split(k_reset, n), params)

        def body(carry, k):
            obs, state = carry
            k_act, k_env = jax.random.split(k)
            actions = jax.vmap(lambda s: policy(s.groups, s.battle, env.scenario, env.config.action_scale, theta))(state)
            obs, state, _, _, _ = step(jax.random.split(k_env, n), state, actions, params)
            b = state.battle
            return (obs, state), (b.pos, b.health + b.shield, state.groups.labels)

        (_, final), seen = jax.lax.scan(body, (obs, state), jax.random.split(key, env.n_decisions))
        return seen, final.battle.outcome
    (pos, hp, lab), out = run(jax.random.PRNGKey(seed))
    return np.asarray(pos), np.asarray(hp), np.asarray(lab), np.asarray(out)


def timeline(env, pos, hp, b=0, every=8):
    comp = env.scenario.composition
    types = sorted(set(comp))
    arr = np.asarray(comp)
    lines = []
    for t in range(0, pos.shape[0], every):
        alive = hp[t, b] > 0
        if not alive[:env.scenario.n_allies].any() or not alive[env.scenario.n_allies:].any():
            lines.append(f"t={t*0.5:5.1f}s end"); break
        parts = []
        for ty in types:
            m = (arr == ty) & alive
            if m.any():
                c = pos[t, b][m].mean(0)
                parts.append(f"{ty[:4]} {m.sum():2d} hp{hp[t, b][m].sum():6.0f} @({c[0]:4.1f},{c[1]:4.1f})")
        lines.append(f"t={t*0.5:5.1f}s " + " | ".join(parts))
    return "\n".join(lines)


def frames(env, pos, hp, b, ts, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    comp = np.asarray(env.scenario.composition)
    col = {"stalker": "tab:blue", "zealot": "tab:cyan", "marine": "tab:red", "marauder": "darkred"}
    w, h = np.asarray(env.scenario.params.size)
    fig, axes = plt.subplots(1, len(ts), figsize=(4 * len(ts), 3.2))
    for ax, t in zip(axes, ts):
        alive = hp[t, b] > 0
        for ty, c in col.items():
            m = (comp == ty) & alive
            ax.scatter(pos[t, b][m, 0], pos[t, b][m, 1], s=12, c=c)
        for x0, y0, x1, y1 in np.asarray(env.scenario.params.terrain):
            ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, color="#6b5a45"))
        ax.set_xlim(0, w); ax.set_ylim(0, h); ax.set_aspect("equal"); ax.set_title(f"t={t*0.5:.1f}s")
    fig.tight_layout(); fig.savefig(path, dpi=70); plt.close(fig)
