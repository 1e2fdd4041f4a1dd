"""Idea 1: two squads charge the allies from top and bottom at once.
argv: json kwargs for cfg1, optional 'full' to add trivials, n episodes"""
import sys, json, time
from harness import *
import plans


def cfg1(na_top=16, top="marauder", tcols=8, nb=40, bot="marine", bcols=10, dt=20.0, db=20.0, zshare=0.4, cols=5,
         time_s=90.0, ax=32.0, ay=32.0, tgoal=None, bgoal=None, tstance="attack_move", bstance="attack_move", tx=32.0, bx=32.0):
    return {"zshare": zshare, "time": time_s, "size": [64.0, 64.0], "ally": [ax, ay], "cols": cols,
            "squads": [{"form": {"kind": "block", "center": [tx, ay + dt], "cols": tcols}, "stance": tstance,
                        "goal": tgoal or [ax, ay], "n": na_top, "unit": top},
                       {"form": {"kind": "block", "center": [bx, ay - db], "cols": bcols}, "stance": bstance,
                        "goal": bgoal or [ax, ay], "n": nb, "unit": bot}]}


def run(cfg, n=64, triv=False, which=("blob", "type", "swap", "band_f", "band_p", "seqA_p", "seqB_p")):
    t0 = time.time()
    print(json.dumps(cfg), flush=True)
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
             "band_f": (envf, plans.bandplan, [0.0]), "band_p": (envp, plans.bandplan, [0.0]),
             "seqA_p": (envp, plans.seqplan, [0.0]), "seqB_p": (envp, plans.seqplan, [1.0])}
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
    a = json.loads(sys.argv[1])
    n = int(sys.argv[3]) if len(sys.argv) > 3 else 64
    run(cfg1(**a), n=n, triv=len(sys.argv) > 2 and sys.argv[2] == "full")
