"""The scaling study's arithmetic (`benchmarks.scaling`) on hand-made rows: the scaled map for each
N, the k values, the fitted exponents and the report it writes (no benchmark runs here)."""

from __future__ import annotations

import os

import pytest

from benchmarks import scaling
from marl_cluster.sim import maps


def test_each_n_gets_the_flat_that_holds_it():
    assert scaling.map_for(45) == "flat"
    for n in (15, 90, 180, 360):
        sc = maps.make_scenario(maps.get_map(scaling.map_for(n)))
        assert (sc.n_allies, sc.n_enemies) == (n, n), n
    assert scaling.kmeans_ks(45) == [4] and scaling.kmeans_ks(90) == [4, 8] and scaling.kmeans_ks(15) == [1, 4]


def test_exponents_of_exact_power_laws():
    ns = [15, 45, 90, 180]
    assert scaling.fit_exponent(ns, [3.0 * n**2 for n in ns]) == pytest.approx(2.0)
    assert scaling.fit_exponent(ns, [0.5 * n for n in ns]) == pytest.approx(1.0)
    assert scaling.fit_exponent([45], [1.0]) != scaling.fit_exponent([45], [1.0])  # nan: one point


def test_the_report_has_every_series_and_its_exponent(tmp_path):
    rows = []
    for n in (15, 45, 90):
        rows.append({"n": n, "part": "simulator", "series": "blob", "map": scaling.map_for(n), "batch": 64,
                     "world_steps_per_s": 1e6 / n**2, "state_mb": 0.01 * n, "peak_rss_mb": 500.0})
        for series, groups in (("kmeans k=4", 4), ("independent", n)):
            rows.append({"n": n, "part": "trainer", "series": series, "groups": groups, "battles": 64,
                         "decisions_per_s": 1e4 / (n if series == "independent" else n**0.5),
                         "peak_rss_mb": 1000.0 + n, "buffer_bytes_per_decision": 100.0 * groups})
    scaling.write_report(rows, str(tmp_path))
    md = open(os.path.join(tmp_path, "scaling.md")).read()
    assert "| simulator: seconds per world step (1 / world steps/s) | blob | 15, 45, 90 | 2.00 |" in md
    assert "| trainer: seconds per decision (1 / decisions/s) | independent | 15, 45, 90 | 1.00 |" in md
    assert "| trainer: seconds per decision (1 / decisions/s) | kmeans k=4 | 15, 45, 90 | 0.50 |" in md
    assert "| trainer: rollout buffer bytes per decision | kmeans k=4 | 15, 45, 90 | 0.00 |" in md
    assert os.path.getsize(os.path.join(tmp_path, "scaling.png")) > 0
