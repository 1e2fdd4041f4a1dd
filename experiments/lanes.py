"""Does an army on defense size its groups to the lanes, keep a reserve, and reinforce the weaker side?

    python -m experiments.lanes sweeps/defense/kmeans_k2 sweeps/defense/kmeans_k4 --episodes 300 \\
        --out docs/results

The paper's fourth claim is behavioural: on defense the clustered agent "learns to keep a reserve
and reinforce the weaker side". This plays each run's policy (every seed; sampled actions, the
behaviour it was trained with) and the scripted blob and reference armies from the usual spawn,
samples every battle once per decision, and measures, per episode:

  * the enemy split: the share of the enemies that come down the left lane;
  * the moment of contact: the first decision in which either side loses health;
  * the allied allocation at contact: each living ally is in the left lane (left of the divider),
    the right lane, or the centre (below the divider, by the point: the reserve);
    `ally_left` = left / (left + right);
  * the reinforcement: where the allies that were in the centre at contact are `--lookahead`
    decisions later: in the weaker lane (the one with more enemies per committed ally at contact),
    the other lane, or still in the centre.

Writes `lanes.json` (per-policy summaries), `lanes_episodes.csv` (every episode's measures) and
`lanes.png` (allocation against split; reserve and reinforcement) into `--out`;
`python -m experiments.lanes --replot DIR` draws DIR's `lanes.png` again from its two files.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from marl_cluster import cli, lanes, runs


def main(argv: list[str] | None = None) -> int:
    from marl_cluster import parallel

    parallel.use_host_devices()
    ap = cli.ArgumentParser(prog="python -m experiments.lanes", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("runs", nargs="*", help="run directories of experiments.run / experiments.sweep (defense)")
    ap.add_argument("--replot", metavar="DIR", help="draw DIR/lanes.png again from its lanes.json and "
                    "lanes_episodes.csv, playing nothing")
    ap.add_argument("--episodes", type=int, default=300, help="episodes per policy and seed")
    ap.add_argument("--lookahead", type=int, default=20, help="decisions after contact to look for reinforcement")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=".", help="directory for lanes.json and lanes.png")
    args = ap.parse_args(argv)
    if args.replot:
        if args.runs:
            ap.error("--replot takes no run directories: it draws what DIR already holds")
        try:
            summaries = runs.read_json(os.path.join(args.replot, "lanes.json"))["policies"]
            per_policy = lanes.read_episodes(os.path.join(args.replot, "lanes_episodes.csv"))
        except (OSError, ValueError, KeyError) as e:
            ap.error(f"--replot {args.replot}: {e}")
        lanes.plot(per_policy, summaries, os.path.join(args.replot, "lanes.png"))
        print(f"wrote {os.path.join(args.replot, 'lanes.png')}")
        return 0
    if not args.runs:
        ap.error("give the run directories to play (or --replot DIR)")
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.lookahead < 1:
        ap.error(f"--lookahead must be >= 1, got {args.lookahead}")
    maps_seen = set()
    for d in args.runs:
        try:
            maps_seen.add(runs.load_config(d).env.sim.map)
        except ValueError as e:
            ap.error(str(e))
    if len(maps_seen) != 1:
        ap.error(f"every run must be on the same map, got {sorted(maps_seen)}")
    (map_name,) = maps_seen
    from marl_cluster.sim import maps

    try:
        lanes.lane_geometry(maps.make_scenario(map_name))
    except ValueError as e:
        ap.error(str(e))
    try:
        played = lanes.play_runs(args.runs, args.episodes, args.seed)
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        return cli.fail(e)
    played += lanes.play_scripted(map_name, args.episodes, args.seed)
    per_policy, summaries = {}, {}
    for label, scenario, tr in played:
        left_x, right_x, mid_x = lanes.lane_geometry(scenario)
        reach2 = np.maximum(np.asarray(scenario.params.pairs.reach2_a), np.asarray(scenario.params.pairs.reach2_e))
        m = lanes.episode_metrics(np.asarray(tr.pos), np.asarray(tr.hp), scenario.n_allies, reach2, left_x, right_x,
                            mid_x, args.lookahead)
        per_policy[label] = m
        summaries[label] = lanes.summarize(m, np.asarray(tr.outcome))
        s = summaries[label]
        print(f"{label:28s} win {s['win_rate']:.2f}  corr {s['allocation_corr']}  "
              f"err {s['allocation_error']}  reserve {s['reserve_share']}  -> weaker {s['reserve_to_weaker']}",
              flush=True)
    os.makedirs(args.out, exist_ok=True)
    runs.write_json(os.path.join(args.out, "lanes.json"),
                    {"map": map_name, "episodes": args.episodes, "lookahead": args.lookahead, "seed": args.seed,
                     "runs": args.runs, "policies": summaries}, indent=1)
    lanes.write_episodes(os.path.join(args.out, "lanes_episodes.csv"), per_policy)
    lanes.plot(per_policy, summaries, os.path.join(args.out, "lanes.png"))
    print(f"wrote {os.path.join(args.out, 'lanes.json')}, lanes_episodes.csv and lanes.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
