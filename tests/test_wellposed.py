"""Every map stays winnable through the learner's interface, and not by a trivial policy (issue 13
items 1, 2 and 5).

Each row plays a group-level scripted policy (`control.group_scripted`) through `ClusterEnv` from
the usual spawn, exactly as a learner acts, on a small batch of seeded episodes (one compile per
row). The thresholds leave a margin below the 1,000-episode figures of docs/training.md
("Well-posedness"): a map's own group policy wins >= 90 % of 1,000 there, so it must win >= 80 %
here; a trivial one must win <= 40 % here (the issue's target is <= 30 % of 1,000). Adding a map is
one row in each table. The rows are marked slow: 8 of them took 92 s of CPU (333 s of wall-clock
on a loaded 2-core machine); `python -m pytest -m slow tests/test_wellposed.py` runs them.
"""

from __future__ import annotations

import pytest

from marl_cluster import evaluation

EPISODES = 48  # one batch: a single compiled player per row

# (map, k) of each map's own group policy (`GROUP_POLICIES[map]`, `--policy groups`)
WINNING = [
    ("flat", 4),
    ("hill", 3),
    ("defense", 8),  # whole groups hold the lanes' gaps by share: 8 groups to come close to the split
    ("crossfire", 2),  # through kmeans_features (GROUP_DECOMPOSITIONS): the Zealots' group and the Stalkers'
    ("flat_mixed", 4),  # flat's own plan, through position K-means
]

# (map, trivial policy) that must lose: `TRIVIAL_GROUP_POLICIES`, each with its own k
TRIVIAL = [
    (m, p)
    for m in ("flat", "hill", "defense", "crossfire", "flat_mixed")
    for p in ("stay", "k1_centroid", "all_centroid")
]

MIN_WIN = 0.8
MAX_TRIVIAL_WIN = 0.4


def _play(map_name: str, policy: str, k: int | None) -> dict:
    return evaluation.evaluate_groups(map_name, EPISODES, k, "attack_move", seed=0, chunk=EPISODES, policy=policy)


@pytest.mark.slow
@pytest.mark.parametrize("map_name, k", WINNING, ids=[m for m, _ in WINNING])
def test_map_is_won_by_its_group_policy(map_name, k):
    out = _play(map_name, "groups", k)
    assert out["episodes"] == EPISODES and out["unfinished_rate"] == 0.0
    assert out["win_rate"] >= MIN_WIN, out


@pytest.mark.slow
@pytest.mark.parametrize("map_name, policy", TRIVIAL, ids=[f"{m}-{p}" for m, p in TRIVIAL])
def test_map_is_not_won_by_a_trivial_group_policy(map_name, policy):
    out = _play(map_name, policy, None)
    assert out["episodes"] == EPISODES and out["unfinished_rate"] == 0.0
    assert out["win_rate"] <= MAX_TRIVIAL_WIN, out


@pytest.mark.slow
def test_crossfire_needs_groups_by_type():
    """The mixed map's point: its reference plan played on position K-means groups (two mixed halves
    instead of the Zealots and the Stalkers) loses (0.01 of 1,000 in docs/mixed.md)."""
    out = evaluation.evaluate_groups("crossfire", EPISODES, 2, "attack_move", seed=0, chunk=EPISODES,
                                     decomposition="kmeans")
    assert out["episodes"] == EPISODES and out["win_rate"] <= MAX_TRIVIAL_WIN, out


def test_trivial_policies_play_with_their_own_k():
    assert evaluation.resolve_group_policy("flat", "stay", None)[0] == 1
    assert evaluation.resolve_group_policy("flat", "k1_centroid", None)[0] == 1
    assert evaluation.resolve_group_policy("flat", "all_centroid", None)[0] == 4
    with pytest.raises(ValueError, match="plays with k = 1"):
        evaluation.resolve_group_policy("hill", "stay", 3)
    with pytest.raises(ValueError, match="unknown; allowed: groups, stay"):
        evaluation.resolve_group_policy("hill", "rush", None)
