"""The defense lane analysis: does an army size its groups to the lanes, keep a reserve, and
reinforce the weaker side? (`experiments.lanes` is its command line; the module docstring there
defines each measure.)

Trajectories (`sim.rollout.Trajectory`: every battle sampled once per decision) of trained policies
(`play_runs`) and of the scripted armies (`play_scripted`) go through `episode_metrics` per episode
and `summarize` per policy; `plot` draws allocation against the enemy split, and the reserve.
"""

from __future__ import annotations

import os

import numpy as np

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
    # the share of the enemies alive at the start (defense spawns those beyond its random total dead)
    e_alive0 = hp[0, :, na:] > 0
    enemy_left = (e_from_left & e_alive0).sum(1) / np.maximum(e_alive0.sum(1), 1)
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


def lane_geometry(scenario) -> tuple[float, float, float]:
    """(left_x, right_x, mid_x): the divider's faces and the map's middle.

    The divider is the one terrain rectangle across the map's middle x (defense's other rectangles,
    the lanes' walls, lie left or right of it)."""
    t = np.asarray(scenario.params.terrain).reshape(-1, 4)
    mid = float(np.asarray(scenario.params.size)[0] / 2)
    across = t[(t[:, 0] < mid) & (t[:, 2] > mid)]
    if across.shape[0] != 1:
        raise ValueError(f"lane analysis needs a map with one divider across its middle x = {mid:g}; "
                         f"{scenario.name!r} has {across.shape[0]} of its {t.shape[0]} terrain rectangles there")
    return float(across[0, 0]), float(across[0, 2]), mid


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


#: the per-episode measures of `episode_metrics`, the columns of `write_episodes`' CSV
EPISODE_KEYS = ("enemy_left", "contact_decision", "ally_left", "in_centre", "reserve", "reserve_to_weaker",
                "reserve_to_other")


def write_episodes(path: str, per_policy: dict[str, dict[str, np.ndarray]]) -> None:
    """Every policy's per-episode measures as one CSV (policy, episode, then `EPISODE_KEYS`; empty
    where undefined), so that the figure can be drawn again (`read_episodes`) and any summary
    checked against its episodes."""
    import csv

    with open(path + ".tmp", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(("policy", "episode") + EPISODE_KEYS)
        for label, m in per_policy.items():
            for i in range(len(m["enemy_left"])):
                w.writerow([label, i] + ["" if not np.isfinite(m[k][i]) else f"{float(m[k][i]):.6g}"
                                         for k in EPISODE_KEYS])
    os.replace(path + ".tmp", path)


def read_episodes(path: str) -> dict[str, dict[str, np.ndarray]]:
    """`write_episodes`' CSV back as {policy: {key: [B] float array, NaN where undefined}}."""
    import csv

    rows: dict[str, list[dict]] = {}
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [k for k in ("policy",) + EPISODE_KEYS if k not in (reader.fieldnames or ())]
        if missing:
            raise ValueError(f"{path} lacks the columns {missing}: it is not a CSV experiments.lanes wrote")
        for r in reader:
            rows.setdefault(r["policy"], []).append(r)
    return {label: {k: np.array([float(r[k]) if r[k] != "" else np.nan for r in rs]) for k in EPISODE_KEYS}
            for label, rs in rows.items()}


def configuration(label: str) -> str:
    """'kmeans k=4' for 'kmeans k=4 (seed 3)': the seeds of one configuration share a colour."""
    return label.split(" (seed ")[0]


def plot(per_policy: dict[str, dict[str, np.ndarray]], summaries: dict[str, dict], path: str) -> None:
    """Left: each episode's allied split at contact against its enemy split, a colour per
    configuration (its seeds together), with the configuration's mean in bins of the enemy split.
    Right: per policy, the share at the point at contact, out of reach after it, and of those free
    at contact the shares that join the weaker and the other side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    configs = list(dict.fromkeys(configuration(lab) for lab in per_policy))
    colours = {c: plt.get_cmap("tab10")(i % 10) for i, c in enumerate(configs)}
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.6), gridspec_kw={"width_ratios": [1, 1.4]})
    edges = np.linspace(0.2, 0.8, 7)  # defense's split is uniform in 20-80 %
    for c in configs:
        split = np.concatenate([m["enemy_left"] for lab, m in per_policy.items() if configuration(lab) == c])
        ally = np.concatenate([m["ally_left"] for lab, m in per_policy.items() if configuration(lab) == c])
        ok = np.isfinite(ally)
        ax.scatter(split[ok], ally[ok], s=4, alpha=0.15, color=colours[c])
        which = np.clip(np.digitize(split[ok], edges) - 1, 0, len(edges) - 2)
        means = [ally[ok][which == b].mean() if (which == b).any() else np.nan for b in range(len(edges) - 1)]
        ax.plot((edges[:-1] + edges[1:]) / 2, means, marker="o", ms=3, lw=1.5, color=colours[c], label=c)
    ax.plot([0, 1], [0, 1], color="black", lw=0.8, ls="--")
    ax.set_xlabel("share of the enemies in the left lane")
    ax.set_ylabel("share of committed allies in the left lane, at contact")
    ax.set_xlim(0, 1)
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7, title="mean in bins of the split", title_fontsize=7)
    ax.set_title("allocation against the enemy split")
    labels = list(summaries)
    x = np.arange(len(labels))
    bars = (("in_centre_at_contact", "at the point at contact"),
            ("reserve_share", "out of reach after contact"),
            ("reserve_to_weaker", "of those free at contact: join the weaker side"),
            ("reserve_to_other", "... join the other side"))
    w = 0.8 / len(bars)
    for j, (key, name) in enumerate(bars):
        vals = [summaries[lab].get(key) or 0.0 for lab in labels]
        bx.bar(x + (j - (len(bars) - 1) / 2) * w, vals, w, label=name)
    bx.set_xticks(x)
    bx.set_xticklabels(labels, rotation=35, ha="right", fontsize=7)
    bx.set_ylim(0, 1)
    bx.legend(fontsize=7, ncol=2)
    bx.set_title("reserve and reinforcement")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
