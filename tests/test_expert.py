from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from aod_lerobot.avdb import load_scene
from aod_lerobot.avdb.tasks import SceneTasks
from aod_lerobot.expert import STRATEGIES, ExpertPlanner, StrategyFailed, TrajectoryFileError, generate, path_cost, read_trajectories, write_trajectories


@pytest.fixture(scope="module")
def planner(synth_root: Path) -> ExpertPlanner:
    return ExpertPlanner(SceneTasks(load_scene(synth_root / "Home_001_1")))


def _replay(planner: ExpertPlanner, start: int, actions: list[str]) -> int:
    from aod_lerobot.avdb import MOVES

    u = start
    for a in actions[:-1]:
        v = planner.scene.pointers[u, MOVES.index(a)]
        assert v >= 0, f"collision replaying {a}"
        u = int(v)
    return u


def test_task_definition(planner: ExpertPlanner) -> None:
    st = planner.tasks
    for iid, t in st.targets.items():
        goals = st.goals(iid)
        assert not (goals & ~t.in_view).any()
        assert np.all(t.distance[goals] <= 1.0)
        hops = st.hops_to_goal(iid)
        for task in st.tasks(iid)[:20]:
            i = planner.scene.index[task.start]
            assert t.in_view[i] and not goals[i] and hops[i] > 0


def test_every_strategy_reaches_a_goal(synth_root: Path) -> None:
    for strategy in STRATEGIES:
        report = generate([synth_root / "Home_001_1"], strategy, max_tasks=40, seed=1, progress=False)
        assert report.trajectories, strategy
        st = SceneTasks(load_scene(synth_root / "Home_001_1"))
        scene = st.scene
        for t in report.trajectories:
            assert t.actions[-1] == "done" and len(t.images) == len(t.actions)
            end = _replay(ExpertPlanner(st), scene.index[t.start], t.actions)
            assert scene.image_names[end] == t.images[-1]
            assert st.goals(t.target_id)[end]
        if strategy == "heuristic":  # keeps the target in view by construction
            assert report.in_view_share == 1.0


def test_optimal_never_worse_than_paper(planner: ExpertPlanner) -> None:
    st = planner.tasks
    compared = 0
    for iid in st.targets:
        for task in st.tasks(iid):
            start = planner.scene.index[task.start]
            opt = path_cost(st, iid, planner.optimal(start, iid))
            try:
                paper = path_cost(st, iid, planner.paper(start, iid))
            except StrategyFailed:
                continue
            assert opt <= paper, (task, opt, paper)  # (states out of view, steps), lexicographic
            astar = path_cost(st, iid, planner.astar(start, iid))
            assert opt[0] <= astar[0]
            compared += 1
    assert compared > 100


def test_optimal_is_exact_on_a_small_graph(planner: ExpertPlanner) -> None:
    # Brute force: BFS over (state) with lexicographic cost via Dijkstra on tuples, for a few starts.
    import heapq

    st = planner.tasks
    iid = next(iter(st.targets))
    goals = st.goals(iid)
    in_view = st.targets[iid].in_view
    for task in st.tasks(iid)[:15]:
        s = planner.scene.index[task.start]
        best = {s: (0, 0)}
        heap = [(0, 0, s)]
        found = None
        while heap:
            oov, steps, u = heapq.heappop(heap)
            if (oov, steps) > best.get(u, (1 << 30, 0)):
                continue
            if goals[u]:
                found = (oov, steps)
                break
            for v in planner.scene.pointers[u]:
                if v < 0:
                    continue
                c = (oov + int(not in_view[v]), steps + 1)
                if c < best.get(int(v), (1 << 30, 0)):
                    best[int(v)] = c
                    heapq.heappush(heap, (*c, int(v)))
        assert path_cost(st, iid, planner.optimal(s, iid)) == found


def test_paper_repair_keeps_the_target_where_astar_loses_it(detour_scan: Path) -> None:
    # The only shortest path S -> A -> G passes A, where the target is hidden; eq. (1) must detour.
    st = SceneTasks(load_scene(detour_scan))
    planner = ExpertPlanner(st)
    s = st.scene.index["000910000010101.jpg"]
    in_view = st.targets[12].in_view
    astar, paper = planner.astar(s, 12), planner.paper(s, 12)
    assert len(astar) == 3 and not in_view[astar].all()
    assert in_view[paper].all() and len(paper) == 5 and paper[-1] == astar[-1]
    assert path_cost(st, 12, paper) == (0, 4) == path_cost(st, 12, planner.optimal(s, 12))
    a = generate([detour_scan], "astar", progress=False)
    p = generate([detour_scan], "paper", progress=False)
    assert p.in_view_share == 1.0 > a.in_view_share


def test_unknown_target_lists_valid_names(synth_root: Path) -> None:
    with pytest.raises(KeyError, match="valid names: .*hunts_sauce"):
        generate([synth_root / "Home_001_1"], "optimal", targets=["no_such_thing"], progress=False)


def test_absent_target_is_skipped_and_counted(synth_root: Path) -> None:
    st = SceneTasks(load_scene(synth_root / "Home_001_1"))
    absent = next(n for n in st.scene.instance_map if n != "background" and n not in {t.name for t in st.targets.values()})
    r = generate([synth_root / "Home_001_1"], "optimal", targets=[absent], progress=False)
    assert r.tasks == 0 and r.skipped["target_not_in_scan"] == 1


def test_target_without_reachable_goal_is_reported(synth_root: Path) -> None:
    r = generate([synth_root / "Home_001_1"], "optimal", goal_distance=0.01, progress=False)
    assert r.tasks == 0 and r.skipped["target_without_reachable_goal"] == len(SceneTasks(load_scene(synth_root / "Home_001_1")).targets)


def test_trajectory_file_round_trip_and_errors(synth_root: Path, tmp_path: Path) -> None:
    r = generate([synth_root / "Home_002_1"], "optimal", max_tasks=5, progress=False)
    path = tmp_path / "t.jsonl"
    assert write_trajectories(path, r.trajectories) == 5
    back = list(read_trajectories(path))
    assert [t.images for t in back] == [t.images for t in r.trajectories]
    assert set(json.loads(path.read_text().splitlines()[0])) == {"scene", "target", "target_id", "start", "images", "actions"}
    lines = path.read_text().splitlines()
    lines[2] = lines[2][:-5]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(TrajectoryFileError, match="line 3"):
        list(read_trajectories(path))


def test_cli_expert_generate(synth_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from aod_lerobot.cli import main

    out = tmp_path / "opt.jsonl"
    assert main(["expert", "generate", "--scenes", str(synth_root), "--strategy", "optimal", "--out", str(out), "--max-tasks", "30"]) == 0
    text = capsys.readouterr().out
    assert "tasks: 30, trajectories: 30" in text and "skipped:" in text and "APL:" in text
    assert "strategy optimal: 30 trajectories in" in text and "trajectories/s)" in text
    assert len(out.read_text().splitlines()) == 30
    assert json.loads(Path(f"{out}.meta.json").read_text())["strategy"] == "optimal"
    assert main(["expert", "generate", "--scenes", str(synth_root), "--strategy", "optimal", "--out", str(out), "--targets", "bogus"]) == 2


def test_view_keeping_tasks_are_those_optimal_solves_in_view(planner: ExpertPlanner) -> None:
    st = planner.tasks
    keep = {(t.start, t.target_id) for t in st.tasks(keep_in_view=True)}
    assert keep and keep <= {(t.start, t.target_id) for t in st.tasks()}
    for t in st.tasks():
        path = planner.optimal(planner.scene.index[t.start], t.target_id)
        assert ((t.start, t.target_id) in keep) == (path_cost(st, t.target_id, path)[0] == 0)


def test_the_information_bound_of_the_image_free_inputs(synth_root: Path, synth_root8: Path) -> None:
    """The optimal actions are those of the exact expert's paths; finer observations never lower the bound
    (a finer partition can only separate states); the bound is exact on a group built by hand."""
    from aod_lerobot.avdb.scene import ACTIONS
    from aod_lerobot.expert.information import information_bound, optimal_actions
    from aod_lerobot.expert.trajectory import action_between

    for scan in (synth_root / "Home_001_1", synth_root8 / "Home_003_1"):
        tasks = SceneTasks(load_scene(scan))
        planner = ExpertPlanner(tasks)
        for task in tasks.tasks()[:40]:
            opt = optimal_actions(planner, task.target_id)
            path = planner.optimal(tasks.scene.index[task.start], task.target_id)
            for u, v in zip(path, path[1:], strict=False):
                assert opt[u, ACTIONS.index(action_between(tasks.scene, u, v))]
            assert opt[path[-1]].tolist() == [False] * 6 + [True]  # done, and only done, at the goal
    scans = [synth_root / "Home_001_1", synth_root / "Home_002_1"]
    coarse = information_bound(scans, box_bins=4)
    fine = information_bound(scans, box_bins=16)
    depth = information_bound(scans, box_bins=16, distance_step=0.25)
    assert 0.0 < coarse["bound"] <= fine["bound"] <= depth["bound"] <= 1.0
    assert coarse["states"] == fine["states"] == depth["states"] > 100 and coarse["ambiguous_states"] > 0
    assert depth["done_bound"] == 1.0  # with the distance on a grid finer than the goal radius, done is never ambiguous
    one = information_bound(scans, box_bins=1)  # every state with the same feasible moves in one group
    assert one["groups"] <= 64 and one["bound"] < fine["bound"]
    moved = information_bound([scans[0]], box_bins=4, transfer_to=[synth_root / "Home_001_2"])  # the same home, objects moved
    assert 0.0 < moved["transfer_coverage"] <= 1.0 and 0.0 <= moved["transfer_accuracy"] <= 1.0
