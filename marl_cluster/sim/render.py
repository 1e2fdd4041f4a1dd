"""Frames and GIFs of recorded battles, drawn with matplotlib on the host (never under jit).

A battle played by a group-level policy can carry its `GroupPlan`: the allies are then coloured by
the group they are in, and each group's order is drawn as a line from its centre to its target,
so one sees how the army was split and where each part was sent.
"""

from __future__ import annotations

import io

import numpy as np
from flax import struct

from marl_cluster.sim.maps import Scenario
from marl_cluster.sim.types import LOSS, RUNNING, TIMEOUT, WIN, BattleState, TickInfo

OUTCOME_NAMES = {RUNNING: "running", WIN: "win", LOSS: "loss", TIMEOUT: "time-out"}
ALLY, ENEMY = "#1f77b4", "#d62728"
# group colours: tab10 without its red (the enemy's) and grey (hard to see on the ground)
GROUP_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf")


@struct.dataclass
class GroupPlan:
    """The groups and their orders over a recorded episode, one row per world tick like `TickInfo`
    (tick t is stepped under the decision made at tick `t - t % frame_skip`)."""

    labels: np.ndarray  # [T, A] int32 group of each ally, -1 for the dead
    centers: np.ndarray  # [T, G, 2] float32 centre of each group when its order was given
    targets: np.ndarray  # [T, G, 2] float32 where each group was sent
    alive: np.ndarray  # [T, G] bool the group had members


def _to_numpy(tree):
    import jax

    return jax.tree_util.tree_map(np.asarray, tree)


def draw_frame(ax, scenario: Scenario, state: BattleState, info: TickInfo | None, title: str = "",
               plan: GroupPlan | None = None) -> None:
    """Draw one battle state (unbatched, NumPy or JAX leaves) onto a matplotlib axis; with `plan`
    (one tick's row: labels [A], centers / targets [G, 2], alive [G]) the allies take their group's
    colour and each living group's order is drawn from its centre to its target."""
    from matplotlib.collections import EllipseCollection, LineCollection
    from matplotlib.colors import to_rgba
    from matplotlib.patches import Circle, Rectangle

    state, info = _to_numpy(state), _to_numpy(info) if info is not None else None
    plan = _to_numpy(plan) if plan is not None else None
    p = scenario.params
    w, h = np.asarray(p.size)
    na = scenario.n_allies
    ax.clear()
    ax.set_xlim(0, w)
    ax.set_ylim(0, h)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_facecolor("#f4f1e8")
    for x0, y0, x1, y1 in np.asarray(p.terrain):
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="#6b5a45"))
    ox, oy, orad = np.asarray(p.objective)
    if orad > 0:
        ax.add_patch(Circle((ox, oy), orad, fill=False, ls="--", color="#444444"))
    u = p.units
    frac = (state.health + state.shield) / (np.asarray(u.max_health) + np.asarray(u.max_shield))
    alive = state.health > 0
    diam = 2 * np.asarray(u.radius)
    team = np.arange(len(alive)) >= na
    color = np.array([ENEMY if t else ALLY for t in team], dtype=object)
    if plan is not None:
        lab = np.asarray(plan.labels)
        live = lab >= 0
        color[:na][live] = [GROUP_COLORS[g % len(GROUP_COLORS)] for g in lab[live]]
        for g in np.flatnonzero(plan.alive):
            c, (tx, ty) = GROUP_COLORS[g % len(GROUP_COLORS)], plan.targets[g]
            ax.plot(*np.stack([plan.centers[g], plan.targets[g]]).T, ls=":", lw=1.0, color=c, alpha=0.9)
            ax.scatter([tx], [ty], marker="x", s=28, linewidths=1.5, color=c, zorder=3)
    if info is not None and info.fired.any():
        src = np.flatnonzero(info.fired)
        segs = np.stack([state.pos[src], state.pos[info.shot_target[src]]], axis=1)
        ax.add_collection(LineCollection(segs, colors=list(color[src]), linewidths=0.6, alpha=0.7))
    dead = ~alive
    if dead.any():
        ax.scatter(state.pos[dead, 0], state.pos[dead, 1], marker="x", s=6, alpha=0.25,
                   c=list(color[dead]))
    if alive.any():
        rgba = np.array([to_rgba(c) for c in color[alive]])
        rgba[:, 3] = 0.3 + 0.7 * frac[alive]  # fainter as health + shield drop
        ax.add_collection(EllipseCollection(diam[alive], diam[alive], np.zeros(alive.sum()), units="xy",
                                            offsets=state.pos[alive], offset_transform=ax.transData,
                                            facecolors=rgba, edgecolors="none"))
    t = int(state.tick) * float(p.dt)
    n_a, n_e = int(alive[:na].sum()), int(alive[na:].sum())
    status = OUTCOME_NAMES[int(state.outcome)]
    ax.set_title(f"{title}  t={t:5.1f}s  allies {n_a}  enemies {n_e}  {status}", fontsize=9)


def save_gif(
    path: str,
    scenario: Scenario,
    states: BattleState,
    infos: TickInfo,
    every: int = 4,
    fps: int = 12,
    title: str = "",
    plan: GroupPlan | None = None,
) -> int:
    """Render a recorded episode (states [T+1], infos [T], optionally its `GroupPlan` [T]) to a GIF,
    one frame per `every` ticks, stopping a second after the outcome. Returns the number of frames
    written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    states, infos = _to_numpy(states), _to_numpy(infos)
    plan = _to_numpy(plan) if plan is not None else None
    outcome = states.outcome
    done = np.flatnonzero(outcome != RUNNING)
    end = int(done[0]) if len(done) else len(outcome) - 1
    last = min(end + 16, len(outcome) - 1)
    w, h = np.asarray(scenario.params.size)
    fig, ax = plt.subplots(figsize=(6, 6 * h / w), dpi=80)
    frames = []
    for t in list(range(0, last, every)) + [last]:
        s = _index(states, t)
        info = _index(infos, t) if t < len(infos.fired) else None
        # frame t shows the state after t ticks and the order that is moving it (the last one at the end)
        row = _index(plan, min(t, len(plan.labels) - 1)) if plan is not None else None
        draw_frame(ax, scenario, s, info, title, row)
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        buf.seek(0)
        frames.append(Image.open(buf).convert("P", palette=Image.ADAPTIVE))
    plt.close(fig)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)
    return len(frames)


def _index(tree, t: int):
    import jax

    return jax.tree_util.tree_map(lambda a: a[t], tree)
