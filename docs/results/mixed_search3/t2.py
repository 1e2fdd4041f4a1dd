"""Idea 1b: marauders charge the objective O through the allies' spawn S; marines charge O from far away.
Holding S alone loses O by capture; going to O with everyone meets both squads at once."""
import sys, json, time
from harness import *
import plans


def cfg2(nm=16, mx=5.0, my=40.0, mcols=4, nr=44, rx=50.0, ry=58.0, rcols=11, ax=20.0, ay=40.0, ox=46.0, oy=24.0, orad=4.0,
         cap=2.0, time_s=90.0, zshare=0.4, runit="marine", munit="marauder", mgoal=None, rgoal=None):
    return {"zshare": zshare, "time": time_s, "size": [64.0, 64.0], "ally": [ax, ay], "cols": 5,
            "objective": [ox, oy, orad], "capture_s": cap,
            "squads": [{"form": {"kind": "block", "center": [mx, my], "cols": mcols}, "stance": "attack_move",
                        "goal": mgoal or [ox, oy], "n": nm, "unit": munit},
                       {"form": {"kind": "block", "center": [rx, ry], "cols": rcols}, "stance": "attack_move",
                        "goal": rgoal or [ox, oy], "n": nr, "unit": runit}]}


def run(cfg, n=64, triv=False, which=("blob", "type", "typept", "band_p", "seqA_p", "seqB_p", "point_p")):
    t0 = time.time()
    print(json.dumps(cfg), flush=True)
    ox, oy = cfg["objective"][:2]
    if "blob" in which:
        print("  blob", fmt(blob(cfg, n)), flush=True)
    else:
        register(cfg)
    if triv:
        for k, v in trivials(cfg, n).items():
            print("  ", k, fmt(v), flush=True)
    envf, envp = make_env("kmeans_features", 2), make_env("kmeans", 2)
    table = {"type": (envf, plans.typeplan, [0.0]), "swap": (envf, plans.typeplan, [1.0]),
             "type_p": (envp, plans.typeplan, [0.0]),
             "typept": (envf, plans.typepoint, [ox, oy, 0.0, 10.0]), "typept0": (envf, plans.typepoint, [ox, oy, 0.0, 0.0]), "typept_p": (envp, plans.typepoint, [ox, oy, 0.0, 10.0]),
             "band_f": (envf, plans.bandplan, [0.0]), "band_p": (envp, plans.bandplan, [0.0]), "band1_p": (envp, plans.bandplan, [1.0]),
             "seqA_p": (envp, plans.seqplan, [0.0]), "seqB_p": (envp, plans.seqplan, [1.0]),
             "point_p": (envp, plans.pointplan, [ox, oy]),
             "bandpt_p": (envp, plans.bandpoint, [ox, oy, 0.0, 10.0]), "bandpt0_p": (envp, plans.bandpoint, [ox, oy, 0.0, 0.0]), "bandpt1_p": (envp, plans.bandpoint, [ox, oy, 1.0, 0.0]),
             "bandpt_f": (envf, plans.bandpoint, [ox, oy, 0.0, 10.0])}
    players = {}
    for name in which:
        if name in table:
            env, pol, th = table[name]
            key = (id(env), pol)
            if key not in players:
                players[key] = make_player(env, pol, n)
            print("  ", name, fmt(players[key](th)), flush=True)
    print(f"  {time.time()-t0:.0f}s", flush=True)


if __name__ == "__main__":
    n = int(sys.argv[3]) if len(sys.argv) > 3 else 64
    which = tuple(sys.argv[2].split(",")) if len(sys.argv) > 2 and sys.argv[2] not in ("full", "-") else None
    for a in json.loads(sys.argv[1]):
        print(a)
        if which: run(cfg2(**a), n=n, which=which)
        else: run(cfg2(**a), n=n, triv=len(sys.argv) > 2 and sys.argv[2] == "full")
