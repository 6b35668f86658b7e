"""The known-environment memory protocol: `aod eval --memory-from`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from aod_lerobot.avdb.scene import load_scene
from aod_lerobot.cmg import CMGAgent, CMGFileError, ContextualizedMemoryGraph
from aod_lerobot.errors import AODInputError
from aod_lerobot.eval import make_agent, run_long_term
from aod_lerobot.eval.known_env import carry_memories


def test_ke_scan_goes_on_from_the_memory_of_scan_1(synth_root: Path, tmp_path: Path) -> None:
    agent = CMGAgent(make_agent("expert"))
    ke = [synth_root / "Home_001_2"]
    report = carry_memories(agent, ke, synth_root, tasks_per_scene=12, seed=0, resolution=(80, 45), save_to=tmp_path, progress=False)
    r = report["Home_001_2"]
    assert r["from"] == "Home_001_1" and r["nodes"] > 0 and r["remembered"] > 0 and r["frame_overlap"] == 1.0
    carried = agent.memory.carried["Home_001_2"]
    assert carried.tasks == 12 and (tmp_path / "Home_001_1.cmg.json").is_file() and (tmp_path / "Home_001_1" / "results.json").is_file()
    run_long_term(agent, ke, tasks_per_scene=5, seed=0, resolution=(80, 45), progress=False)
    graph = agent.memory.graphs["Home_001_2"]
    # The KE run continued scan 1's graph (its tasks counted on) and left the carried one as it was.
    assert graph.scene == "Home_001_2" and graph.tasks == 17 and len(graph) >= r["nodes"]
    assert carried.tasks == 12 and carried.scene == "Home_001_1"
    # A saved scan-1 memory is read instead of building one.
    again = CMGAgent(make_agent("expert"))
    r2 = carry_memories(again, ke, tmp_path, tasks_per_scene=12, seed=0, resolution=(80, 45), progress=False)["Home_001_2"]
    assert r2["origin"] == str(tmp_path / "Home_001_1.cmg.json") and r2["nodes"] == r["nodes"]


def test_cli_memory_from_records_where_the_memory_came_from(synth_root: Path, tmp_path: Path) -> None:
    from aod_lerobot.cli import main

    args = ["eval", "--policy", "expert", "--cmg", "--scenes", str(synth_root / "Home_001_2"), "--tasks-per-scene", "6", "--out", str(tmp_path / "run")]
    assert main([*args, "--memory-from", str(synth_root)]) == 0
    saved = json.loads((tmp_path / "run" / "results.json").read_text())
    assert saved["memory_from"]["Home_001_2"]["from"] == "Home_001_1" and saved["sr"] == 1.0
    assert (tmp_path / "run" / "memory_from" / "Home_001_1.cmg.json").is_file()
    # Without --cmg there is no memory to carry: one line naming the flag, exit code 2.
    assert main(["eval", "--policy", "expert", "--scenes", str(synth_root / "Home_001_2"), "--out", str(tmp_path / "x"), "--memory-from", str(synth_root)]) == 2


def test_memory_from_refuses_what_it_cannot_carry(synth_root: Path, tmp_path: Path) -> None:
    agent = CMGAgent(make_agent("expert"))
    with pytest.raises(AODInputError, match="Home_002_1 is the first scan of its home"):
        carry_memories(agent, [synth_root / "Home_002_1"], synth_root, tasks_per_scene=3, seed=0, resolution=(80, 45), progress=False)
    with pytest.raises(AODInputError, match="neither Home_001_1.cmg.json nor a scan folder Home_001_1"):
        carry_memories(agent, [synth_root / "Home_001_2"], tmp_path, tasks_per_scene=3, seed=0, resolution=(80, 45), progress=False)
    # A memory whose poses are not in the KE scan's frame (shifted half a step along both axes, off every grid point) is refused.
    scene = load_scene(synth_root / "Home_001_2")
    g = ContextualizedMemoryGraph(scene.translation_step, scene.rotation_step, "Home_001_1")
    xs = np.unique(np.round(scene.poses[:, 0], 3))
    half = float(np.diff(xs).min()) / 2  # half the spacing of neighbouring positions
    g.poses = [(float(x) + half, float(y) + half, float(b)) for x, y, b in scene.poses[:40]]
    with pytest.raises(CMGFileError, match="do not share a frame"):
        agent.memory.carry(g, scene)


def test_another_homes_memory_is_refused_even_when_its_grid_overlaps(synth_root: Path, tmp_path: Path) -> None:
    """Home 2's memory with its `scene` field edited to read Home_001_1: its positions may fall on Home 1's
    grid, but its views are another home's (scan 2 of the same home, objects moved, still passes)."""
    from aod_lerobot.cli import main

    assert main(["eval", "--policy", "expert", "--cmg", "--scenes", str(synth_root / "Home_002_1"), "--tasks-per-scene", "12", "--memory-dir",
                 str(tmp_path / "m"), "--out", str(tmp_path / "e")]) == 0  # fmt: skip
    data = json.loads((tmp_path / "m" / "Home_002_1.cmg.json").read_text())
    other = ContextualizedMemoryGraph.from_json({**data, "scene": "Home_001_1"}, "edited")
    ke = load_scene(synth_root / "Home_001_2")
    home1 = ContextualizedMemoryGraph.from_json(data, "x")
    home1.poses = [tuple(float(v) for v in p) for p in load_scene(synth_root / "Home_001_1").poses[: len(home1)]]
    other.poses = list(home1.poses)  # the grid overlap the edited file had, at its best
    agent = CMGAgent(make_agent("expert"))
    with pytest.raises(CMGFileError, match="not the same home"):
        agent.memory.carry(other, ke)
