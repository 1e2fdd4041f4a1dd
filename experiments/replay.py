"""Render one battle to a GIF: terrain, units by team and health, shots, time and outcome.

    python -m experiments.replay hill --policy blob --out hill.gif
"""

from __future__ import annotations

import os
import sys

from marl_cluster import cli
from marl_cluster.sim import scripted
from marl_cluster.sim.maps import MAPS
from marl_cluster.sim.scripted import POLICIES


def main(argv: list[str] | None = None) -> int:
    ap = cli.ArgumentParser(prog="python -m experiments.replay", description=__doc__.splitlines()[0])
    ap.add_argument("map", help=f"map name ({', '.join(sorted(MAPS))})")
    ap.add_argument("--policy", default="blob", help=f"scripted army ({', '.join(POLICIES)})")
    ap.add_argument("--out", default=None, help="GIF path (default: MAP_POLICY.gif)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frame-skip", type=int, default=8)
    ap.add_argument("--every", type=int, default=4, help="world ticks per GIF frame")
    args = ap.parse_args(argv)
    if args.map not in MAPS:
        ap.error(f"map {args.map!r} is unknown; known maps: {', '.join(sorted(MAPS))}")
    try:
        controller = scripted.get_controller(args.policy, args.map)  # names the policies the map has
    except ValueError as e:
        ap.error(str(e))
    if args.frame_skip < 1 or args.every < 1:
        ap.error(f"--frame-skip and --every must be >= 1, got {args.frame_skip} and {args.every}")
    out = args.out or f"{args.map}_{args.policy}.gif"
    if os.path.dirname(out) and not os.path.isdir(os.path.dirname(out)):
        ap.error(f"--out {out}: the directory {os.path.dirname(out)} does not exist")

    import jax

    from marl_cluster.sim import maps, render, rollout
    from marl_cluster.sim.render import OUTCOME_NAMES

    scenario = maps.make_scenario(args.map)
    record = jax.jit(lambda k: rollout.record_episode(k, scenario, controller, args.frame_skip))
    states, infos = record(jax.random.PRNGKey(args.seed))
    n = render.save_gif(out, scenario, states, infos, every=args.every, title=f"{args.map} / {args.policy}")
    final = int(states.outcome[-1])
    print(f"wrote {out}: {n} frames, outcome {OUTCOME_NAMES[final]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
