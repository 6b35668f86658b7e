from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from aod_lerobot.avdb import ACTIONS, MOVES, find_scans, load_scene
from aod_lerobot.avdb.poses import compose
from aod_lerobot.cmg import CMGAgent, CMGConfig, CMGFileError, ContextualizedMemoryGraph, GFEConfig, gfe, graph_feature, iou, next_pose
from aod_lerobot.cmg.graph import Memory
from aod_lerobot.cmg.tracker import TaskTracker
from aod_lerobot.envs import AODEnv
from aod_lerobot.eval import make_agent, run_long_term
from aod_lerobot.eval.agents import ExpertAgent

FORWARD, DONE, ROT_CW = ACTIONS.index("forward"), ACTIONS.index("done"), ACTIONS.index("rotate_cw")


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
    assert next_pose((1.0, 2.0, 0.3), "done", 1.0, 0.5) == pytest.approx((1.0, 2.0, 0.3))


def test_measured_odometry_follows_the_scan_poses_exactly(synth_root8: Path) -> None:
    # What odometry reports, composed from the start pose, is where the robot is: on any geometry.
    env = AODEnv(synth_root8, keep_in_view=False)
    obs, info = env.reset(seed=0)
    pose = tuple(env.scene.poses[env.current_image])
    rng = np.random.default_rng(0)
    for _ in range(60):
        feasible = np.nonzero(obs["agent_pos"][4:10] > 0)[0]
        obs, _, term, trunc, info = env.step(int(rng.choice(feasible)))
        pose = compose(pose, info["odometry"])
        np.testing.assert_allclose(pose[:2], env.scene.poses[env.current_image, :2], atol=1e-6)
        assert abs(math.remainder(pose[2] - env.scene.poses[env.current_image, 2], 2 * math.pi)) < 1e-6
        if term or trunc:
            break
    obs, _, _, _, info = env.step(DONE)
    assert np.all(info["odometry"] == 0)


def test_gfe_matches_a_hand_computed_example() -> None:
    # Path graph 0 - 1 - 2, features 1-d, created at t = 0, 1, 2, now t = 2.
    A = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=float)
    H = np.array([[1.0], [2.0], [-4.0]])
    # A~ row sums (degrees) 2, 3, 2; normalised entries 1/sqrt(d_i d_j).
    n = np.array([[1 / 2, 1 / math.sqrt(6), 0], [1 / math.sqrt(6), 1 / 3, 1 / math.sqrt(6)], [0, 1 / math.sqrt(6), 1 / 2]])
    for tau in (1.0, 4.0, math.inf):
        w = np.array([math.exp(-2 / tau), math.exp(-1 / tau), 1.0])
        expected = max(0.0, float(w @ n @ H[:, 0]))
        assert gfe(A, H, np.array([0, 1, 2]), 2, tau)[0] == pytest.approx(expected)
        assert gfe(A, -H, np.array([0, 1, 2]), 2, tau)[0] == pytest.approx(max(0.0, -float(w @ n @ H[:, 0])))
    assert GFEConfig.paper() == GFEConfig(time_unit="decision", tau=1.0)
    with pytest.raises(ValueError, match="tau"):
        GFEConfig(tau=0)


def test_graph_feature_has_a_fixed_size() -> None:
    from aod_lerobot.cmg import GFE_DIM

    g = ContextualizedMemoryGraph(0.3, math.pi / 6)
    f = np.zeros(GFE_DIM - 6, np.float32)
    a = g.locate((0, 0, 0), f)
    g.t += 1
    b = g.locate((0.3, 0, 0), f + 0.5)
    g.add_edge(a, FORWARD, b)
    assert graph_feature(g, a, GFEConfig(n_step=1)).shape == (GFE_DIM,) == graph_feature(g, b).shape


class _Recorder(CMGAgent):
    """Records, before each decision, whether the node is new and its graph feature under `gfe`."""

    def __init__(self, inner: object, gfe_config: GFEConfig) -> None:
        super().__init__(inner, use_memory=False)
        self.gfe_config = gfe_config
        self.rows: list[tuple[int, bool, np.ndarray]] = []

    def _decide(self, obs, env):  # noqa: ANN001, ANN202
        cmg = self.cmg
        self.rows.append((self.node, cmg.created[self.node] == cmg.t, graph_feature(cmg, self.node, self.gfe_config)))
        return super()._decide(obs, env)


def test_feature_survives_revisits_and_tells_places_apart(synth_root: Path) -> None:
    scans = [synth_root / "Home_002_1"]
    default = _Recorder(ExpertAgent(), GFEConfig())
    run_long_term(default, scans, tasks_per_scene=40, seed=0, progress=False)
    revisits = [(n, f) for n, new, f in default.rows if not new]
    assert len(revisits) > 50
    norms = np.array([np.abs(f).sum() for _, f in revisits])
    assert np.median(norms) > 1.0 and np.mean(norms < 1e-3) < 0.05
    # A revisit's feature differs from the feature of the next other place (position) the robot stands at.
    poses = np.asarray(default.cmg.poses)
    pairs = [(f1, f2) for (n1, f1), (n2, f2) in zip(revisits[:-1], revisits[1:], strict=True) if np.hypot(*(poses[n1, :2] - poses[n2, :2])) > 0.1]
    assert len(pairs) > 20
    assert all(np.abs(f1 - f2).sum() > 1e-3 for f1, f2 in pairs)
    # The paper's literal time scale (t in decisions, tau = 1) leaves revisits with nothing.
    literal = _Recorder(ExpertAgent(), GFEConfig.paper())
    run_long_term(literal, scans, tasks_per_scene=40, seed=0, progress=False)
    lit = np.array([np.abs(f).sum() for _, new, f in literal.rows if not new])
    assert np.median(lit) < 0.01 * np.median(norms)


def _agent_at(
    g: ContextualizedMemoryGraph, node: int, target: int, box: tuple | None, u_th: float = 0.5, inner_action: int = ROT_CW, *, inner: object | None = None,
    mode: str = "paper",
) -> CMGAgent:  # fmt: skip
    """A CMG agent standing at `node` of `g` for `target` with `box` in view; the wrapped policy says
    `inner_action`, or is `inner`."""

    class Stub:
        name = "stub"

        def act(self, obs, env):  # noqa: ANN001, ANN202
            return inner_action

    agent = CMGAgent(inner or Stub(), u_th=u_th, mode=mode)
    m = agent.memory
    m.cmg, m.target, m._box = g, target, box
    m.tracker = TaskTracker(g, g.poses[node])
    m.tracker.node = node
    agent.plan, agent.expected, agent.plans_trusted = [], None, True
    return agent


def _obs(box: tuple, feasible: tuple = (1, 1, 1, 1, 1, 1)) -> dict:
    return {"pixels": np.zeros((9, 16, 3), np.uint8), "agent_pos": np.array([*box, *feasible, 0, 0, 1, 0], np.float32)}


def test_iou_threshold_is_strict() -> None:
    g = ContextualizedMemoryGraph(0.3, math.pi / 6)
    node = g.locate((0, 0, 0), np.zeros(4))
    g.memory[node] = {12: Memory((0.0, 0.0, 0.5, 1.0), FORWARD)}
    current = (0.0, 0.0, 0.25, 1.0)  # IoU = 0.5 exactly
    assert iou(current, g.remembered(node, 12).box) == pytest.approx(0.5)
    assert _agent_at(g, node, 12, current)._decide(_obs(current), None) == (ROT_CW, "policy")
    closer = (0.0, 0.0, 0.26, 1.0)
    assert _agent_at(g, node, 12, closer)._decide(_obs(closer), None) == (FORWARD, "memory")
    assert _agent_at(g, node, 12, current, u_th=0.49)._decide(_obs(current), None) == (FORWARD, "memory")


def _remembered_path() -> tuple[ContextualizedMemoryGraph, list[int]]:
    """Three nodes in a row, a successful task forward, forward, done remembered along them."""
    g = ContextualizedMemoryGraph(0.3, math.pi / 6)
    nodes = [g.locate((0.3 * i, 0, 0), np.zeros(4)) for i in range(3)]
    g.add_edge(nodes[0], FORWARD, nodes[1])
    g.add_edge(nodes[1], FORWARD, nodes[2])
    box = (0.4, 0.4, 0.6, 0.6)
    g.commit(12, [(nodes[0], box, FORWARD), (nodes[1], box, FORWARD), (nodes[2], box, DONE)])
    return g, nodes


def test_an_end_state_that_a_later_success_moved_on_from_is_dropped() -> None:
    """Found on an 8x45 KE scan with scan 1's memory: a later success passed through scan 1's end state
    and went on (the object had moved), yet plans still stopped there and said done too far away."""
    g, nodes = _remembered_path()
    far = g.locate((0.9, 0, 0), np.zeros(4))
    g.add_edge(nodes[2], FORWARD, far)
    box = (0.4, 0.4, 0.6, 0.6)
    g.commit(12, [(nodes[1], box, FORWARD), (nodes[2], box, FORWARD), (far, box, DONE)])
    assert g.end_states[12] == {far}
    assert g.plan(nodes[0], 12) == [FORWARD, FORWARD, FORWARD, DONE]
    # A success that stops at a node again makes it an end state again; the other one, not revisited, stays.
    g.commit(12, [(nodes[1], box, FORWARD), (nodes[2], box, DONE)])
    assert g.end_states[12] == {nodes[2], far} and g.plan(nodes[0], 12) == [FORWARD, FORWARD, DONE]


def test_every_branch_of_algorithm_1_can_act() -> None:
    g, nodes = _remembered_path()
    box = (0.4, 0.4, 0.6, 0.6)
    # 1. A remembered state whose box agrees: plan to the remembered end state.
    agent = _agent_at(g, nodes[0], 12, box)
    assert agent._decide(_obs(box), None) == (FORWARD, "plan") and agent.plan == [FORWARD, DONE]
    # The plan is dropped where the box there disagrees; the task plans no more, and the policy decides.
    agent.memory.tracker.node, agent.memory._box = nodes[1], (0.0, 0.0, 0.1, 0.1)
    assert agent._decide(_obs((0.0, 0.0, 0.1, 0.1)), None) == (ROT_CW, "policy") and not agent.plans_trusted
    # 2. Plans no longer trusted in this task, the box agrees here: the remembered action, one step.
    agent.memory._box = box
    assert agent._decide(_obs(box), None) == (FORWARD, "memory")
    # ... and where the CMG has no end state to plan to (incomplete), the remembered action too.
    g.end_states.clear()
    assert _agent_at(g, nodes[0], 12, box)._decide(_obs(box), None) == (FORWARD, "memory")
    # 3. A stale memory (the box moved): the policy.
    moved = (0.0, 0.4, 0.2, 0.6)
    assert _agent_at(g, nodes[0], 12, moved)._decide(_obs(moved), None) == (ROT_CW, "policy")


def test_a_plan_is_dropped_where_the_robot_lands_on_another_node_than_planned() -> None:
    """Odometry drift or a changed home puts the robot elsewhere than the plan's next node: the rest of
    that plan is stale even where the box there agrees with some memory."""
    g, nodes = _remembered_path()
    box = (0.4, 0.4, 0.6, 0.6)
    other = g.locate((0.0, 0.3, 0.0), np.zeros(4))
    g.memory[other] = {12: Memory(box, ROT_CW)}
    agent = _agent_at(g, nodes[0], 12, box, inner_action=FORWARD)
    assert agent._decide(_obs(box), None) == (FORWARD, "plan") and agent.expected == nodes[1]
    agent.memory.tracker.node = other  # the move ended at `other`, not nodes[1]
    assert agent._decide(_obs(box), None) == (ROT_CW, "memory")
    assert agent.plan == [] and not agent.plans_trusted
    # Where it lands as planned, the plan goes on.
    agent = _agent_at(g, nodes[0], 12, box, inner_action=ROT_CW)
    agent._decide(_obs(box), None)
    agent.memory.tracker.node = nodes[1]
    assert agent._decide(_obs(box), None) == (FORWARD, "plan") and agent.plan == [DONE]


def test_memory_never_repeats_a_collision_or_an_impossible_move() -> None:
    g, nodes = _remembered_path()
    box = (0.4, 0.4, 0.6, 0.6)
    g.end_states.clear()
    blocked_here = (1, 1, 1, 1, 1, 1)
    g.block(nodes[0], FORWARD)
    assert _agent_at(g, nodes[0], 12, box)._decide(_obs(box, blocked_here), None) == (ROT_CW, "policy")
    g.blocked.clear()
    # The observation's feasible-action mask says forward is blocked now: neither plan nor memory takes it.
    no_forward = (0, 1, 1, 1, 1, 1)
    assert _agent_at(g, nodes[0], 12, box)._decide(_obs(box, no_forward), None) == (ROT_CW, "policy")
    g2, nodes2 = _remembered_path()
    agent = _agent_at(g2, nodes2[0], 12, box)
    assert agent._decide(_obs(box, no_forward), None) == (ROT_CW, "policy") and not agent.plans_trusted
    # A plan never goes along a move that collided.
    g2.block(nodes2[0], FORWARD)
    assert g2.plan(nodes2[0], 12) is None


def test_a_collision_is_remembered(synth_root: Path) -> None:
    agent = CMGAgent(make_agent("forward"))
    summary, results = run_long_term(agent, [synth_root / "Home_001_2"], tasks_per_scene=15, seed=0, progress=False)
    collided = [r for r in results if r.failure == "collision"]
    assert collided and {(r.nodes[-1], FORWARD) for r in collided} <= agent.cmg.blocked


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
            super().reset_scan(env)
            self.memory.graphs[env.scene.name] = self.memory.cmg = copy.deepcopy(warm.cmg)

    restarted = CMGAgent(ExpertAgent(), memory_dir=tmp_path / "mem")  # loads the file at reset_scan
    _, a = run_long_term(InMemory(ExpertAgent()), [scan], tasks_per_scene=10, seed=9, progress=False)
    _, b = run_long_term(restarted, [scan], tasks_per_scene=10, seed=9, progress=False)
    assert [r.branches for r in a] == [r.branches for r in b]
    assert [r.path for r in a] == [r.path for r in b]
    assert any(x != "policy" for r in a for x in r.branches)


def test_bad_memory_files(tmp_path: Path) -> None:
    g, _ = _remembered_path()
    g.scene = "Home_001_1"
    path = g.save(tmp_path / "m.json")
    assert ContextualizedMemoryGraph.load(path).to_json() == g.to_json()
    with pytest.raises(CMGFileError, match="not of 'Home_002_1'"):
        ContextualizedMemoryGraph.load(path, scene="Home_002_1")
    good = json.loads(path.read_text())

    def broken(**change: object) -> Path:
        path.write_text(json.dumps({**good, **change}))
        return path

    with pytest.raises(CMGFileError, match="version 99"):
        ContextualizedMemoryGraph.load(broken(version=99))
    path.write_text('{"format": "aod_lerobot.cmg", "version": 2, "scene": "x"')
    with pytest.raises(CMGFileError, match="not a readable CMG file"):
        ContextualizedMemoryGraph.load(path)
    with pytest.raises(CMGFileError, match="differ in length"):
        ContextualizedMemoryGraph.load(broken(created=[1, 2]))
    with pytest.raises(CMGFileError, match="field 'edges' refers to node 7"):
        ContextualizedMemoryGraph.load(broken(edges=[[0, FORWARD, 7]]))
    with pytest.raises(CMGFileError, match="field 'memory' refers to node 3"):
        ContextualizedMemoryGraph.load(broken(memory=[[3, 12, [0, 0, 1, 1], FORWARD]]))
    with pytest.raises(CMGFileError, match="field 'end_states' refers to node -1"):
        ContextualizedMemoryGraph.load(broken(end_states={"12": [-1]}))
    with pytest.raises(CMGFileError, match="field 'memory' has action index 9"):
        ContextualizedMemoryGraph.load(broken(memory=[[0, 12, [0, 0, 1, 1], 9]]))


def _purity(results: list) -> tuple[float, float]:
    """(share of nodes holding one image, share of images placed at one node) over a run."""
    images_of, nodes_of = {}, {}
    for r in results:
        for image, node in zip(r.path[:-1], r.nodes, strict=True):
            images_of.setdefault(node, set()).add(image)
            nodes_of.setdefault(image, set()).add(node)
    return np.mean([len(v) == 1 for v in images_of.values()]), np.mean([len(v) == 1 for v in nodes_of.values()])


def test_node_identity_on_45_degree_untextured_scans(synth_root8: Path) -> None:
    # Diagonal moves are sqrt(2) d and the walls are plain: measured odometry keeps one node per image.
    scan = [synth_root8 / "Home_003_1"]
    agent = CMGAgent(ExpertAgent())
    summary, results = run_long_term(agent, scan, tasks_per_scene=80, seed=0, progress=False)
    assert _purity(results) == (1.0, 1.0)
    assert summary["sr"] == 1.0 and summary["branch_share"]["plan"] > 0
    # The paper's eq. (6) with one d drifts on the diagonals: different images merge or split.
    eq6 = CMGAgent(ExpertAgent(), config=CMGConfig(odometry="eq6"))
    _, eq6_results = run_long_term(eq6, scan, tasks_per_scene=80, seed=0, progress=False)
    assert min(_purity(eq6_results)) < 0.95


def test_remembered_actions_act_when_odometry_is_noisy(synth_root: Path) -> None:
    # Noisy odometry contradicts plans now and then; the memory branch then takes single steps.
    agent = CMGAgent(ExpertAgent(), config=CMGConfig(odometry_noise=0.15))
    summary, results = run_long_term(agent, [synth_root / "Home_001_1"], tasks_per_scene=100, seed=0, progress=False)
    share = summary["branch_share"]
    assert share["memory"] > 0 and share["plan"] > 0 and share["policy"] > 0
    assert sum(share.values()) == pytest.approx(1.0)
    assert summary["sr"] >= 0.95
    assert _purity(results) < (1.0, 1.0)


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


def test_bc_g_training_feature_is_the_evaluation_feature(synth_root: Path, tmp_path: Path) -> None:
    # The exported observation.cmg is what CMGAgent feeds a policy at evaluation, task for task, when the
    # same trajectories run in the same long-term order.
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from aod_lerobot.avdb import ACTION_INDEX
    from aod_lerobot.avdb.names import scan_seed
    from aod_lerobot.datasets import export_dataset
    from aod_lerobot.expert import generate, write_trajectories
    from aod_lerobot.expert.generate import write_trajectory_meta

    scan = synth_root / "Home_001_1"
    trajs = generate([scan], "optimal", max_tasks=12, seed=5, progress=False).trajectories
    traj = tmp_path / "opt.jsonl"
    write_trajectories(traj, trajs)
    write_trajectory_meta(traj, [scan], generate([scan], "optimal", max_tasks=1, progress=False), 1.0)
    root = export_dataset(traj, "local/seq", tmp_path / "ds", resolution=(80, 45), cmg_feature=True, cmg_sequence_length=5, progress=False)["root"]
    ds = LeRobotDataset("local/seq", root=root)
    start = np.cumsum([0] + [len(t) for t in trajs])
    exported = [[ds[int(start[i] + k)]["observation.cmg"].numpy() for k in range(len(t))] for i, t in enumerate(trajs)]

    class Replay:
        name, uses_cmg_feature = "replay", True

        def reset_scan(self, env) -> None:  # noqa: ANN001
            pass

        def reset_task(self, env) -> None:  # noqa: ANN001
            self.k = 0

        def act(self, obs, env) -> int:  # noqa: ANN001
            seen.append(obs["cmg"])
            self.k += 1
            return ACTION_INDEX[self.actions[self.k - 1]]

    inner = Replay()
    env = AODEnv([scan], resolution=(80, 45), keep_in_view=False)
    order = np.random.default_rng([0, scan_seed(scan.name)]).permutation(len(trajs))
    for j, i in enumerate(order):
        if j % 5 == 0:  # a new long-term sequence: a fresh memory, as the export does
            agent = CMGAgent(inner, use_memory=False)
            env.reset(seed=0)
            agent.reset_scan(env)
        obs, info = env.reset(options={"scene": scan.name, "start": trajs[i].start, "target": trajs[i].target})
        inner.actions, seen = trajs[i].actions, []
        agent.reset_task(env)
        for _ in trajs[i].actions:
            obs, _, term, trunc, info = env.step(agent.act(obs, env))
        agent.end_task(env, info)
        assert info["is_success"]
        np.testing.assert_allclose(np.stack(seen), np.stack(exported[i]), rtol=1e-5, atol=1e-6)
    assert any(np.abs(f).sum() > 0 for fs in exported for f in fs)
