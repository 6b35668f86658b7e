from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from aod_lerobot.avdb import ACTIONS, MOVES, find_scans, load_scene
from aod_lerobot.cmg import CMGAgent, CMGFileError, ContextualizedMemoryGraph, gfe, graph_feature, iou, next_pose
from aod_lerobot.eval import make_agent, run_long_term
from aod_lerobot.eval.agents import ExpertAgent


def test_eq6_agrees_with_the_scan_poses(synth_root: Path, synth_root8: Path) -> None:
    for scan in find_scans([synth_root, synth_root8]):
        s = load_scene(scan)
        d, alpha = s.translation_step, s.rotation_step
        for k, move in enumerate(MOVES):
            src = np.nonzero(s.pointers[:, k] >= 0)[0]
            for i in src:
                x, y, b = next_pose(tuple(s.poses[i]), move, d, alpha)
                j = s.pointers[i, k]
                # Headings are exact; positions agree within half a grid step (diagonal moves are longer than d).
                assert abs(math.remainder(b - s.poses[j, 2], 2 * math.pi)) < 1e-6, (scan.name, move)
                assert math.hypot(x - s.poses[j, 0], y - s.poses[j, 1]) < 0.15, (scan.name, move)
    assert next_pose((0.0, 0.0, 0.0), "left", 1.0, 0.5)[:2] == pytest.approx((0.0, 1.0))
    assert next_pose((0.0, 0.0, 0.0), "rotate_cw", 1.0, 0.5) == pytest.approx((0.0, 0.0, -0.5))
    assert next_pose((1.0, 2.0, 0.3), "done", 1.0, 0.5) == (1.0, 2.0, 0.3)


def test_gfe_matches_a_hand_computed_example() -> None:
    # Path graph 0 - 1 - 2, features 1-d, created at t = 0, 1, 2, now t = 2.
    A = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=float)
    H = np.array([[1.0], [2.0], [-4.0]])
    # A~ row sums (degrees) 2, 3, 2; normalised entries 1/sqrt(d_i d_j).
    n = np.array([[1 / 2, 1 / math.sqrt(6), 0], [1 / math.sqrt(6), 1 / 3, 1 / math.sqrt(6)], [0, 1 / math.sqrt(6), 1 / 2]])
    w = np.array([math.exp(-2), math.exp(-1), 1.0])
    expected = max(0.0, float(w @ n @ H[:, 0]))
    assert gfe(A, H, np.array([0, 1, 2]), 2)[0] == pytest.approx(expected)
    assert gfe(A, -H, np.array([0, 1, 2]), 2)[0] == pytest.approx(max(0.0, -float(w @ n @ H[:, 0])))


def test_graph_feature_has_a_fixed_size() -> None:
    from aod_lerobot.cmg import GFE_DIM

    g = ContextualizedMemoryGraph(0.3, math.pi / 6)
    f = np.zeros(GFE_DIM - 4, np.float32)
    a = g.locate((0, 0, 0), f, 0)
    b = g.locate((0.3, 0, 0), f + 0.5, 1)
    g.add_edge(a, ACTIONS.index("forward"), b)
    assert graph_feature(g, a, 1, n_step=1).shape == (GFE_DIM,) == graph_feature(g, b, 5, n_step=3).shape


def test_iou_threshold_is_strict() -> None:
    g = ContextualizedMemoryGraph(0.3, math.pi / 6)
    node = g.locate((0, 0, 0), np.zeros(4), 0)
    g.commit(12, [(node, (0.0, 0.0, 0.5, 1.0), ACTIONS.index("forward"))])
    current = (0.0, 0.0, 0.25, 1.0)  # IoU = 0.5 exactly
    assert iou(current, g.remembered(node, 12).box) == pytest.approx(0.5)

    class Stub:
        name = "stub"

        def act(self, obs, env):  # noqa: ANN001, ANN202
            return ACTIONS.index("rotate_cw")

    from aod_lerobot.cmg.tracker import TaskTracker

    agent = CMGAgent(Stub(), u_th=0.5)
    agent.cmg, agent.target, agent.plan, agent.expected = g, 12, [], None
    agent.tracker = TaskTracker(g, (0.0, 0.0, 0.0))
    agent.tracker.node = node
    obs = {"pixels": np.zeros((9, 16, 3), np.uint8)}
    assert agent._decide(obs, None, current) == (ACTIONS.index("rotate_cw"), "policy")
    assert agent._decide(obs, None, (0.0, 0.0, 0.26, 1.0)) == (ACTIONS.index("forward"), "memory")
    agent.u_th = 0.49
    assert agent._decide(obs, None, current) == (ACTIONS.index("forward"), "memory")


def test_failed_tasks_leave_memory_unchanged(synth_root: Path) -> None:
    agent = CMGAgent(make_agent("forward"))
    summary, results = run_long_term(agent, [synth_root / "Home_001_2"], tasks_per_scene=15, seed=0, progress=False)
    assert summary["successes"] == 0
    assert agent.cmg.memory == {} and agent.cmg.end_states == {}
    assert len(agent.cmg) > 0  # the graph itself still grows from what the robot saw


def test_memory_plans_replay_to_success_and_help(synth_root: Path) -> None:
    scans = [synth_root / "Home_001_2", synth_root / "Home_002_1"]
    agent = CMGAgent(ExpertAgent())
    summary, results = run_long_term(agent, scans, tasks_per_scene=40, seed=3, progress=False)
    assert summary["sr"] == 1.0
    planned = [r for r in results if r.branches and r.branches[0] == "plan"]
    assert planned, "a later task should start on a remembered path"
    assert all(r.success for r in planned)
    assert summary["memory_share"] > 0
    hits = summary["memory_hit_rate_by_task_index"]
    assert np.mean(hits[len(hits) // 2 :]) >= np.mean(hits[: len(hits) // 2])  # memory grows with the task index


def test_memory_is_reset_between_scans(synth_root: Path) -> None:
    agent = CMGAgent(ExpertAgent())
    run_long_term(agent, [synth_root / "Home_001_2"], tasks_per_scene=10, progress=False)
    first = agent.cmg
    run_long_term(agent, [synth_root / "Home_002_1"], tasks_per_scene=1, progress=False)
    assert agent.cmg is not first and agent.cmg.scene == "Home_002_1"


def test_save_load_gives_identical_decisions(synth_root: Path, tmp_path: Path) -> None:
    import copy

    scan = synth_root / "Home_002_1"
    warm = CMGAgent(ExpertAgent(), memory_dir=tmp_path / "mem")
    run_long_term(warm, [scan], tasks_per_scene=20, seed=5, progress=False)
    saved = tmp_path / "mem" / "Home_002_1.cmg.json"
    assert saved.is_file() and not list((tmp_path / "mem").glob(".*.tmp"))
    assert ContextualizedMemoryGraph.load(saved, scene="Home_002_1").to_json() == warm.cmg.to_json()

    class InMemory(CMGAgent):
        def reset_scan(self, env) -> None:  # noqa: ANN001 - keeps the warm graph, as if never restarted
            self.cmg = copy.deepcopy(warm.cmg)
            self.inner.reset_scan(env)

    restarted = CMGAgent(ExpertAgent(), memory_dir=tmp_path / "mem")  # loads the file at reset_scan
    _, a = run_long_term(InMemory(ExpertAgent()), [scan], tasks_per_scene=10, seed=9, progress=False)
    _, b = run_long_term(restarted, [scan], tasks_per_scene=10, seed=9, progress=False)
    assert [r.branches for r in a] == [r.branches for r in b]
    assert [r.path for r in a] == [r.path for r in b]
    assert any(x != "policy" for r in a for x in r.branches)


def test_bad_memory_files(tmp_path: Path) -> None:
    g = ContextualizedMemoryGraph(0.3, math.pi / 6, "Home_001_1")
    path = g.save(tmp_path / "m.json")
    with pytest.raises(CMGFileError, match="not of 'Home_002_1'"):
        ContextualizedMemoryGraph.load(path, scene="Home_002_1")
    data = json.loads(path.read_text())
    data["version"] = 99
    path.write_text(json.dumps(data))
    with pytest.raises(CMGFileError, match="version 99"):
        ContextualizedMemoryGraph.load(path)
    path.write_text('{"format": "aod_lerobot.cmg", "version": 1, "scene": "x"')
    with pytest.raises(CMGFileError, match="not a readable CMG file"):
        ContextualizedMemoryGraph.load(path)
    data["version"] = 1
    data["created"] = [1, 2]
    path.write_text(json.dumps(data))
    with pytest.raises(CMGFileError, match="differ in length"):
        ContextualizedMemoryGraph.load(path)


@pytest.mark.parametrize("spec", ["random", "forward", "expert"])
def test_wraps_every_harness_policy(spec: str, synth_root: Path) -> None:
    summary, results = run_long_term(CMGAgent(make_agent(spec, seed=1)), [synth_root / "Home_002_1"], tasks_per_scene=5, progress=False)
    assert summary["tasks"] == 5 and all(set(r.branches) <= {"plan", "memory", "policy"} for r in results)


def test_wraps_a_lerobot_policy(bc_checkpoint: Path, synth_root: Path) -> None:
    agent = make_agent(str(bc_checkpoint))
    summary, _ = run_long_term(CMGAgent(agent), [synth_root / "Home_002_1"], tasks_per_scene=4, resolution=agent.resolution, progress=False)
    assert summary["tasks"] == 4


def test_bc_g_dataset_feature_and_policy(synth_root: Path, tmp_path: Path) -> None:
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from aod_lerobot.cmg import GFE_DIM
    from aod_lerobot.datasets import export_dataset
    from aod_lerobot.eval.agents import LeRobotAgent
    from aod_lerobot.expert import generate, write_trajectories
    from aod_lerobot.expert.generate import write_trajectory_meta
    from aod_lerobot.policies.aod_bc.configuration_aod_bc import AODBCConfig

    report = generate([synth_root / "Home_001_1"], "optimal", max_tasks=40, seed=2, progress=False)
    traj = tmp_path / "opt.jsonl"
    write_trajectories(traj, report.trajectories)
    write_trajectory_meta(traj, [synth_root / "Home_001_1"], report, 1.0)
    root = Path(export_dataset(traj, "local/bcg", tmp_path / "ds", resolution=(80, 45), cmg_feature=True, progress=False)["root"])
    ds = LeRobotDataset("local/bcg", root=root)
    feats = torch.stack([ds[i]["observation.cmg"] for i in range(len(ds))])
    assert feats.shape == (len(ds), GFE_DIM) and torch.isfinite(feats).all() and (feats.abs().sum(1) > 0).any()

    cfg = AODBCConfig(device="cpu")
    policy = make_policy(cfg, ds_meta=ds.meta)
    assert "observation.cmg" in cfg.input_features and policy.cmg_mlp is not None
    pre, post = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    batch = pre(next(iter(torch.utils.data.DataLoader(ds, batch_size=32))))
    loss, _ = policy.forward(batch)
    loss.backward()
    out = tmp_path / "bcg"
    policy.save_pretrained(out)
    pre.save_pretrained(out)
    post.save_pretrained(out)

    agent = LeRobotAgent(out)
    assert agent.uses_cmg_feature
    summary, _ = run_long_term(CMGAgent(agent), [synth_root / "Home_002_1"], tasks_per_scene=3, resolution=agent.resolution, progress=False)
    assert summary["tasks"] == 3
    with pytest.raises(ValueError, match="wrapped in the CMG"):
        run_long_term(agent, [synth_root / "Home_002_1"], tasks_per_scene=1, resolution=agent.resolution, progress=False)
