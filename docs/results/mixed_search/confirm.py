"""1,000-episode check of the best candidate (run3 geometry, 40 marines / 28 marauders holding, 90 s)."""
import os, sys, json
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness import *
import policies as P
from run3 import cfg3
from run2 import PLANS
from marl_cluster.sim.types import WIN

cfg = cfg3(nr=40, nm=28, rcols=20, time_s=90.0)
register(cfg)
print(maps.MAPS["mixed"], flush=True)
N, B = 1000, 500

def agg(rs):
    return {k: float(np.mean([r[k] for r in rs])) for k in ("win", "loss", "to", "aa", "ea")}

sc = maps.make_scenario("mixed")
play = rollout.make_play(sc, scripted.blob, B, 8)
rs = []
for s in range(N // B):
    b = play(jax.random.PRNGKey(s)); na = sc.n_allies
    rs.append(stats(np.asarray(b.outcome), np.asarray(b.alive[:, :na].sum(1)), np.asarray(b.alive[:, na:].sum(1))))
print("blob", N, fmt(agg(rs)), flush=True)
for name, (k, fn) in TRIVIAL_GROUP_POLICIES.items():
    p = make_player(make_env("kmeans", k), lambda g, b, s, a, th, fn=fn: fn(g, b, s, a), B)
    print(name, k, N, fmt(agg([p(np.zeros(1), s) for s in range(N // B)])), flush=True)
for dec in ("kmeans_features", "kmeans"):
    p = make_player(make_env(dec, 2), P.plan, B)
    for n in ("split_z_mar", "all_mar_first"):
        print(dec, n, N, fmt(agg([p(PLANS[n], s) for s in range(N // B)])), flush=True)
