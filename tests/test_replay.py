"""The replay CLI: `python -m experiments.replay hill --policy blob --out x.gif` writes an animated
GIF of one scripted battle (here one frame every 96 ticks, to keep it short)."""

from __future__ import annotations

import re

import numpy as np
import pytest
from PIL import Image

from experiments import replay
from marl_cluster.sim.render import OUTCOME_NAMES
from marl_cluster.sim.types import TIMEOUT


def test_replay_writes_a_gif_of_the_battle(tmp_path, capsys):
    out = tmp_path / "x.gif"
    assert replay.main(["hill", "--policy", "blob", "--out", str(out), "--every", "96"]) == 0
    printed = capsys.readouterr().out.strip().splitlines()[-1]
    m = re.fullmatch(rf"wrote {re.escape(str(out))}: (\d+) frames, outcome ([\w-]+)", printed)
    assert m, printed
    n, outcome = int(m.group(1)), m.group(2)
    # a frame at ticks 0, 96, ... up to a second (16 ticks) after the end, and the last tick: a
    # battle that runs to the 90 s limit (1440 ticks) has 1440 / 96 + 1 = 16, a shorter one fewer
    assert outcome in OUTCOME_NAMES.values()
    assert 2 <= n <= 16 and (n == 16 or outcome != OUTCOME_NAMES[TIMEOUT])
    with Image.open(out) as gif:
        assert gif.format == "GIF" and gif.is_animated and gif.n_frames == n
        assert gif.size == (480, 360)  # 6 x 4.5 inches at 80 dpi: hill is 64 x 48
        first = np.asarray(gif.convert("RGB"))
        gif.seek(n - 1)
        last = np.asarray(gif.convert("RGB"))
    assert (first != last).any()  # the units moved (and some died)


def test_replay_draws_a_group_policy_with_its_groups(tmp_path, capsys):
    """--policy all_centroid (k = 4, through the env): the allies are drawn in their groups'
    colours, so group 1's orange is in the first frame, and --k is refused for a unit-level army."""
    from marl_cluster.sim.render import GROUP_COLORS

    out = tmp_path / "g.gif"
    assert replay.main(["skirmish", "--policy", "all_centroid", "--out", str(out), "--every", "96"]) == 0
    assert capsys.readouterr().out.startswith(f"wrote {out}:")
    with Image.open(out) as gif:
        rgb = np.asarray(gif.convert("RGB")).reshape(-1, 3).astype(int)
    orange = np.array([int(GROUP_COLORS[1][i:i + 2], 16) for i in (1, 3, 5)])
    assert (np.abs(rgb - orange).sum(1) < 40).any()
    with pytest.raises(SystemExit):
        replay.main(["hill", "--policy", "blob", "--k", "3", "--out", str(tmp_path / "z.gif")])
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--k is for a group-level policy" in err, err


def test_replay_refuses_a_policy_the_map_does_not_have(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        replay.main(["skirmish", "--policy", "reference", "--out", str(tmp_path / "y.gif")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "reference" in err and "Traceback" not in err
    assert not (tmp_path / "y.gif").exists()
