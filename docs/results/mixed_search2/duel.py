import os, sys, json, time
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness import *
def run(at, na, et, ne, stance, terrain=(), ecen=(44.0, 24.0), ecols=5, n=64, t=60.0):
    sp = MapSpec(name="mixed", size=(64.0, 48.0), allies=Block(center=(12.0, 24.0), cols=5), ally_units=((at, 1.0),),
                 n_allies=na, squads=(Squad(Block(center=ecen, cols=ecols), stance, None, unit=et),),
                 n_enemies=ne, terrain=terrain, time_limit_s=t)
    maps.MAPS["mixed"] = sp
    sc = maps.make_scenario("mixed")
    b = rollout.make_play(sc, scripted.blob, n, 8)(jax.random.PRNGKey(0))
    return stats(np.asarray(b.outcome), np.asarray(b.alive[:, :na].sum(1)), np.asarray(b.alive[:, na:].sum(1)))
for a in sys.argv[1:]:
    t0=time.time(); d = json.loads(a); print(a, fmt(run(**d)), f"{time.time()-t0:.0f}s", flush=True)
