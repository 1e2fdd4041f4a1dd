"""The defense lane analysis (marl_cluster.lanes) on a hand-built trajectory, and its CLI's bad input."""

from __future__ import annotations

import numpy as np
import pytest

from experiments import lanes as lanes_cli
from marl_cluster import lanes


def _trajectory():
    """3 allies, 2 enemies (e0 from the left lane, e1 from the right), 4 sampled states, 1 battle."""
    pos = np.zeros((4, 1, 5, 2), np.float32)
    hp = np.full((4, 1, 5), 160.0, np.float32)
    enemies = [(10.0, 50.0), (54.0, 50.0)]
    pos[0, 0] = [(32, 10), (32, 12), (30, 14)] + enemies
    pos[1, 0] = [(25, 18), (32, 11), (34, 16)] + [(15, 35), (54, 45)]
    # state 2: ally 0 (left lane) meets e0 and someone is hit: contact
    pos[2, 0] = [(20, 22), (32, 10), (40, 20)] + [(20, 26), (54, 40)]
    hp[2:, 0, 3] = 150.0
    # state 3: ally 1, free at contact, reaches e1 (right side); ally 2 stays out of reach
    pos[3, 0] = [(20, 22), (50, 40), (40, 20)] + [(20, 26), (54, 40)]
    return pos, hp


def test_hand_built_episode():
    pos, hp = _trajectory()
    reach2 = np.full((3, 2), (6.0 + 1.25) ** 2, np.float32)
    m = lanes.episode_metrics(pos, hp, 3, reach2, left_x=27.0, right_x=37.0, mid_x=32.0, lookahead=1)
    assert m["enemy_left"][0] == pytest.approx(0.5)
    assert m["contact_decision"][0] == 2
    assert m["ally_left"][0] == pytest.approx(0.5)  # one ally left of the divider, one right of it
    assert m["in_centre"][0] == pytest.approx(1 / 3)
    assert m["reserve"][0] == pytest.approx(2 / 3)  # at contact only ally 0 is within reach of an enemy
    # at contact the left side has 1 enemy per (1 engaged ally + 1), the right 1 per (0 + 1): the
    # right side is the weaker one, and ally 1 (one of the two free allies) joins it
    assert m["reserve_to_weaker"][0] == pytest.approx(0.5)
    assert m["reserve_to_other"][0] == pytest.approx(0.0)
    s = lanes.summarize(m, np.array([1]))
    assert s["win_rate"] == 1.0 and s["contact_rate"] == 1.0 and s["allocation_corr"] is None


def test_no_contact_gives_nan_not_numbers():
    pos, hp = _trajectory()
    hp[:] = 160.0
    reach2 = np.full((3, 2), 1.0, np.float32)
    m = lanes.episode_metrics(pos, hp, 3, reach2, 27.0, 37.0, 32.0, lookahead=1)
    assert m["contact_decision"][0] == -1
    assert np.isnan(m["ally_left"][0]) and np.isnan(m["reserve"][0])


def test_bad_input(tmp_path, capsys):
    with pytest.raises(SystemExit):
        lanes_cli.main([str(tmp_path)])
    assert "no config.json" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        lanes_cli.main([str(tmp_path), "--episodes", "0"])
    assert "--episodes" in capsys.readouterr().err


def test_lane_geometry_finds_the_divider_among_the_lanes_walls():
    """defense has five rectangles (the divider and the lanes' walls beside their gaps): the divider
    is the one across the map's middle; a map without exactly one such rectangle is refused."""
    from marl_cluster.sim import maps

    assert lanes.lane_geometry(maps.make_scenario("defense")) == (27.0, 37.0, 32.0)
    with pytest.raises(ValueError, match="one divider across its middle"):
        lanes.lane_geometry(maps.make_scenario("hill"))  # its two ridge pieces both span x = 32
    with pytest.raises(ValueError, match="0 of its"):
        lanes.lane_geometry(maps.make_scenario("flat"))


def test_episodes_csv_round_trips_and_replot_draws_from_it(tmp_path, capsys):
    """lanes_episodes.csv holds every episode's measures (NaN where undefined) and
    `experiments.lanes --replot DIR` draws lanes.png from it and lanes.json alone."""
    from marl_cluster import runs

    pos, hp = _trajectory()
    reach2 = np.full((3, 2), (6.0 + 1.25) ** 2, np.float32)
    m = lanes.episode_metrics(pos, hp, 3, reach2, 27.0, 37.0, 32.0, lookahead=1)
    hp[:] = 160.0
    quiet = lanes.episode_metrics(pos, hp, 3, reach2, 27.0, 37.0, 32.0, lookahead=1)  # no contact
    per_policy = {"kmeans k=2 (seed 0)": m, "kmeans k=2 (seed 1)": quiet}
    lanes.write_episodes(str(tmp_path / "lanes_episodes.csv"), per_policy)
    back = lanes.read_episodes(str(tmp_path / "lanes_episodes.csv"))
    assert list(back) == list(per_policy)
    for label, got in back.items():
        for k in lanes.EPISODE_KEYS:
            np.testing.assert_allclose(got[k], per_policy[label][k].astype(float), rtol=1e-5, equal_nan=True)
    assert lanes.configuration("kmeans k=2 (seed 1)") == "kmeans k=2"
    summaries = {lab: lanes.summarize(v, np.array([1])) for lab, v in per_policy.items()}
    runs.write_json(str(tmp_path / "lanes.json"), {"policies": summaries})
    assert lanes_cli.main(["--replot", str(tmp_path)]) == 0
    assert (tmp_path / "lanes.png").stat().st_size > 0
    with pytest.raises(SystemExit):
        lanes_cli.main(["--replot", str(tmp_path / "nowhere")])
    assert "--replot" in capsys.readouterr().err
