"""Counter matrix: n allies of one type (blob) vs a charging / holding block of one enemy type."""
import os, sys, json, time
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness import *

def run(at, na, et, ne, stance):
    sp = MapSpec(name="mixed", size=(64.0, 48.0), allies=Block(center=(12.0, 24.0), cols=5), ally_units=((at, 1.0),),
                 n_allies=na, squads=(Squad(Block(center=(44.0, 24.0), cols=5), stance, (12.0, 24.0) if stance != "hold" else None, unit=et),),
                 n_enemies=ne, time_limit_s=60.0)
    maps.MAPS["mixed"] = sp
    sc = maps.make_scenario("mixed")
    b = rollout.make_play(sc, scripted.blob, 64, 8)(jax.random.PRNGKey(0))
    return stats(np.asarray(b.outcome), np.asarray(b.alive[:, :na].sum(1)), np.asarray(b.alive[:, na:].sum(1)))

for at, na in (("zealot", 18), ("stalker", 27)):
    for et, ns in (("marine", (30, 45)), ("marauder", (15, 22))):
        for st in ("attack_move", "hold"):
            for ne in ns:
                print(at, na, "vs", et, ne, st, fmt(run(at, na, et, ne, st)), flush=True)
