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

Writes `lanes.json` (per-policy summaries) and `lanes.png` (allocation against split; reserve and
reinforcement) into `--out`.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from marl_cluster import cli

LEFT, CENTRE, RIGHT = 0, 1, 2


def lanes_of(x: np.ndarray, left_x: float, right_x: float) -> np.ndarray:
    """Lane of each x: LEFT below `left_x`, RIGHT above `right_x`, CENTRE between."""
    return np.where(x < left_x, LEFT, np.where(x > right_x, RIGHT, CENTRE))


def engagement(pos: np.ndarray, hp: np.ndarray, n_allies: int, reach2: np.ndarray,
               enemy_left: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which allies are in the fight, and on which side, in each sampled state.

    pos: [T+1, B, U, 2], hp: [T+1, B, U], reach2: [A, E] squared centre distance within which an
    ally and an enemy can hit each other (either way), enemy_left: [B, E] bool, the enemy came down
    the left lane. Returns engaged [T+1, B, A] bool (alive with a living enemy within reach) and
    side [T+1, B, A] (LEFT / RIGHT: the lane of its nearest living enemy).
    """
    na = n_allies
    t1, b, _ = hp.shape
    engaged = np.zeros((t1, b, na), bool)
    side = np.zeros((t1, b, na), np.int8)
    for t in range(t1):  # one [B, A, E] slab at a time keeps memory small
        a, e = pos[t, :, :na], pos[t, :, na:]
        d2 = ((a[:, :, None, :] - e[:, None, :, :]) ** 2).sum(-1)
        d2 = np.where(hp[t, :, None, na:] > 0, d2, np.inf)
        nearest = d2.argmin(2)
        engaged[t] = (hp[t, :, :na] > 0) & (d2 <= reach2[None]).any(2)
        side[t] = np.where(np.take_along_axis(enemy_left, nearest, 1), LEFT, RIGHT)
    return engaged, side


def episode_metrics(pos: np.ndarray, hp: np.ndarray, n_allies: int, reach2: np.ndarray, left_x: float,
                    right_x: float, mid_x: float, lookahead: int) -> dict[str, np.ndarray]:
    """Per-episode lane metrics of a batch of trajectories (see the module docstring).

    pos: [T+1, B, U, 2], hp: [T+1, B, U] (allies first), reach2: [A, E]. Returns [B] arrays; NaN
    where a metric is undefined for an episode (no contact; nobody in a lane; no reserve).
    """
    na = n_allies
    t1, b, _ = hp.shape
    idx = np.arange(b)
    e_from_left = pos[0, :, na:, 0] < mid_x  # [B, E] the lane each enemy came down
    enemy_left = e_from_left.mean(1)
    lost = hp[:-1].sum(2) - hp[1:].sum(2) > 1e-3  # [T, B] someone lost health in decision t
    has_contact = lost.any(0)
    c = np.where(has_contact, lost.argmax(0) + 1, t1 - 1)  # state index just after first damage
    p_c, hp_c = pos[c, idx], hp[c, idx]  # [B, U, 2], [B, U]
    a_alive = hp_c[:, :na] > 0
    a_lane = lanes_of(p_c[:, :na, 0], left_x, right_x)
    n_left = (a_alive & (a_lane == LEFT)).sum(1)
    n_right = (a_alive & (a_lane == RIGHT)).sum(1)
    committed = n_left + n_right
    with np.errstate(invalid="ignore", divide="ignore"):
        ally_left = np.where(committed > 0, n_left / committed, np.nan)
        in_centre = np.where(a_alive.sum(1) > 0, (a_alive & (a_lane == CENTRE)).sum(1) / a_alive.sum(1), np.nan)

    engaged, side = engagement(pos, hp, na, reach2, e_from_left)
    alive = hp[:, :, :na] > 0  # [T+1, B, A]
    # reserve: the share of living allies out of reach of every enemy, over `lookahead` decisions
    # from contact (while both sides live)
    window = (np.arange(t1)[:, None] >= c[None]) & (np.arange(t1)[:, None] < (c + lookahead)[None])
    fighting = window & (alive.any(2)) & (hp[:, :, na:] > 0).any(2)
    with np.errstate(invalid="ignore", divide="ignore"):
        free = np.where(alive.sum(2) > 0, (alive & ~engaged).sum(2) / alive.sum(2), np.nan)
        reserve = np.where(fighting.any(0), np.nansum(np.where(fighting, free, 0.0), 0) / fighting.sum(0), np.nan)
    # the weaker side at contact: more living enemies per engaged ally (+1: an empty side is finite)
    e_alive = hp_c[:, na:] > 0
    e_l, e_r = (e_alive & e_from_left).sum(1), (e_alive & ~e_from_left).sum(1)
    eng_c, side_c = engaged[c, idx], side[c, idx]
    g_l, g_r = (eng_c & (side_c == LEFT)).sum(1), (eng_c & (side_c == RIGHT)).sum(1)
    weaker = np.where(e_l / (g_l + 1.0) >= e_r / (g_r + 1.0), LEFT, RIGHT)
    # reinforcement: allies free at contact that join the fight within `lookahead` decisions, and where
    free_c = a_alive & ~eng_c  # [B, A]
    joined = np.zeros((b, na), bool)
    joined_side = np.zeros((b, na), np.int8)
    for dt in range(1, lookahead + 1):
        t = np.minimum(c + dt, t1 - 1)
        new = free_c & ~joined & engaged[t, idx]
        joined_side = np.where(new, side[t, idx], joined_side)
        joined |= new
    n_free = free_c.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        to_weaker = np.where(n_free > 0, (joined & (joined_side == weaker[:, None])).sum(1) / n_free, np.nan)
        to_other = np.where(n_free > 0, (joined & (joined_side != weaker[:, None])).sum(1) / n_free, np.nan)
    nan = np.where(has_contact, 1.0, np.nan)
    return {
        "enemy_left": enemy_left,
        "contact_decision": np.where(has_contact, c, -1),
        "ally_left": ally_left * nan,
        "in_centre": in_centre * nan,
        "reserve": reserve * nan,
        "reserve_to_weaker": to_weaker * nan,
        "reserve_to_other": to_other * nan,
    }


def summarize(m: dict[str, np.ndarray], outcome: np.ndarray) -> dict:
    """Per-policy summary of `episode_metrics` plus the outcomes ([B] WIN/LOSS/... codes)."""
    from marl_cluster.sim.types import LOSS, WIN

    ok = np.isfinite(m["ally_left"])
    corr = float(np.corrcoef(m["enemy_left"][ok], m["ally_left"][ok])[0, 1]) if ok.sum() > 2 else float("nan")
    if not np.isfinite(corr):
        corr = None  # constant allocation (e.g. everyone in one lane): no correlation to speak of

    def mean(a):
        a = a[np.isfinite(a)]
        return float(a.mean()) if a.size else None

    return {
        "episodes": int(outcome.shape[0]),
        "win_rate": float((outcome == WIN).mean()),
        "loss_rate": float((outcome == LOSS).mean()),
        "contact_rate": float((m["contact_decision"] >= 0).mean()),
        "allocation_corr": corr,
        "allocation_error": mean(np.abs(m["ally_left"] - m["enemy_left"])),
        "in_centre_at_contact": mean(m["in_centre"]),
        "reserve_share": mean(m["reserve"]),
        "reserve_to_weaker": mean(m["reserve_to_weaker"]),
        "reserve_to_other": mean(m["reserve_to_other"]),
    }


def _geometry(scenario) -> tuple[float, float, float]:
    """(left_x, right_x, mid_x): the divider's faces and the map's middle."""
    t = np.asarray(scenario.params.terrain)
    size = np.asarray(scenario.params.size)
    if t.shape[0] != 1:
        raise ValueError(f"lane analysis needs a map with one divider; {scenario.name!r} has {t.shape[0]} rectangles")
    return float(t[0, 0]), float(t[0, 2]), float(size[0] / 2)


def play_runs(run_dirs: list[str], episodes: int, seed: int) -> list[tuple[str, object, object]]:
    """(label, scenario, Trajectory) for every seed of every run."""
    import jax

    from marl_cluster import evaluation, runs

    out = []
    for d in run_dirs:
        cfg, trainer, state, _ = runs.load_run(d)
        play = evaluation.make_trajectories(trainer, episodes)
        for s in range(cfg.n_seeds):
            variables = evaluation.seed_variables(state, s)
            tr = jax.device_get(play(variables, jax.random.PRNGKey(seed)))
            label = f"{cfg.env.decomposition}" + (f" k={cfg.env.k}" if cfg.env.decomposition != "independent" else "")
            out.append((f"{label} (seed {cfg.seed + s})", trainer.env.scenario, tr))
    return out


def play_scripted(map_name: str, episodes: int, seed: int) -> list[tuple[str, object, object]]:
    """(label, scenario, Trajectory) for the blob and reference armies."""
    import jax

    from marl_cluster.sim import maps, rollout, scripted

    scenario = maps.make_scenario(map_name)
    res = []
    for policy in ("blob", "reference"):
        play = rollout.make_trajectories(scenario, scripted.get_controller(policy, map_name), episodes)
        res.append((policy, scenario, jax.device_get(play(jax.random.PRNGKey(seed)))))
    return res


def plot(per_policy: dict[str, dict[str, np.ndarray]], summaries: dict[str, dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.4))
    for label, m in per_policy.items():
        ok = np.isfinite(m["ally_left"])
        ax.scatter(m["enemy_left"][ok], m["ally_left"][ok], s=6, alpha=0.4, label=label)
    ax.plot([0, 1], [0, 1], color="black", lw=0.8, ls="--")
    ax.set_xlabel("share of the enemies in the left lane")
    ax.set_ylabel("share of committed allies in the left lane, at contact")
    ax.set_xlim(0, 1)
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7, markerscale=2)
    ax.set_title("allocation against the enemy split")
    labels = list(summaries)
    x = np.arange(len(labels))
    w = 0.27
    for j, (key, name) in enumerate((("reserve_share", "allies out of reach after contact"),
                                     ("reserve_to_weaker", "of those free at contact: join the weaker side"),
                                     ("reserve_to_other", "... join the other side"))):
        vals = [summaries[lab][key] if summaries[lab][key] is not None else 0.0 for lab in labels]
        bx.bar(x + (j - 1) * w, vals, w, label=name)
    bx.set_xticks(x)
    bx.set_xticklabels(labels, rotation=30, ha="right", fontsize=7)
    bx.set_ylim(0, 1)
    bx.legend(fontsize=7)
    bx.set_title("reserve and reinforcement")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    from marl_cluster import parallel

    parallel.use_host_devices()
    ap = cli.ArgumentParser(prog="python -m experiments.lanes", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("runs", nargs="+", help="run directories of experiments.run / experiments.sweep (defense)")
    ap.add_argument("--episodes", type=int, default=300, help="episodes per policy and seed")
    ap.add_argument("--lookahead", type=int, default=20, help="decisions after contact to look for reinforcement")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=".", help="directory for lanes.json and lanes.png")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.lookahead < 1:
        ap.error(f"--lookahead must be >= 1, got {args.lookahead}")
    from marl_cluster import runs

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
        _geometry(maps.make_scenario(map_name))
    except ValueError as e:
        ap.error(str(e))
    try:
        played = play_runs(args.runs, args.episodes, args.seed)
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        return cli.fail(e)
    played += play_scripted(map_name, args.episodes, args.seed)
    per_policy, summaries = {}, {}
    for label, scenario, tr in played:
        left_x, right_x, mid_x = _geometry(scenario)
        reach2 = np.maximum(np.asarray(scenario.params.pairs.reach2_a), np.asarray(scenario.params.pairs.reach2_e))
        m = episode_metrics(np.asarray(tr.pos), np.asarray(tr.hp), scenario.n_allies, reach2, left_x, right_x,
                            mid_x, args.lookahead)
        per_policy[label] = m
        summaries[label] = summarize(m, np.asarray(tr.outcome))
        s = summaries[label]
        print(f"{label:28s} win {s['win_rate']:.2f}  corr {s['allocation_corr']}  "
              f"err {s['allocation_error']}  reserve {s['reserve_share']}  -> weaker {s['reserve_to_weaker']}",
              flush=True)
    os.makedirs(args.out, exist_ok=True)
    runs.write_json(os.path.join(args.out, "lanes.json"),
                    {"map": map_name, "episodes": args.episodes, "lookahead": args.lookahead, "seed": args.seed,
                     "runs": args.runs, "policies": summaries}, indent=1)
    plot(per_policy, summaries, os.path.join(args.out, "lanes.png"))
    print(f"wrote {os.path.join(args.out, 'lanes.json')} and lanes.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
