"""The lifelong memory (`--cmg-mode lifelong`): failures remembered and vetoed, plans on the robot's own map."""

from __future__ import annotations

import json
import math
import zlib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from test_cmg import _agent_at, _obs

from aod_lerobot.avdb import ACTIONS
from aod_lerobot.cmg import CMGAgent, CMGConfig, CMGFileError, ContextualizedMemoryGraph, LongTermMemory, failure_step
from aod_lerobot.eval import make_agent, run_long_term
from aod_lerobot.eval.agents import ExpertAgent, LeRobotAgent

FORWARD, LEFT, RIGHT, DONE = ACTIONS.index("forward"), ACTIONS.index("left"), ACTIONS.index("right"), ACTIONS.index("done")
ROT_CW, ROT_CCW = ACTIONS.index("rotate_cw"), ACTIONS.index("rotate_ccw")
BOX = (0.4, 0.4, 0.6, 0.6)


class FlawedExpert(ExpertAgent):
    """A deterministic policy that reads only the current state: the exact expert, except that at a fixed
    fifth of the (image, target) states its top score goes to another action (its second the expert's)."""

    name = "flawed"

    def act_scored(self, obs: dict, env) -> tuple[int, np.ndarray]:  # noqa: ANN001
        good = super().act(obs, env)
        scores = np.zeros(len(ACTIONS))
        scores[good] = 1.0
        if zlib.crc32(f"{env.current_image}/{env.target_id}".encode()) % 5 == 0:
            scores[(good + 1 + zlib.crc32(str(env.current_image).encode()) % (len(ACTIONS) - 1)) % len(ACTIONS)] = 2.0
        return int(np.argmax(scores)), scores

    def act(self, obs: dict, env) -> int:  # noqa: ANN001
        return self.act_scored(obs, env)[0]


class Unscored:
    """A policy that exposes no scores: it always says forward."""

    name = "unscored"

    def act(self, obs: dict, env) -> int:  # noqa: ANN001
        return FORWARD


class Scored(Unscored):
    """Forward first, rotate_cw second, the rest below."""

    def act_scored(self, obs: dict, env) -> tuple[int, np.ndarray]:  # noqa: ANN001
        scores = np.linspace(0, 1, len(ACTIONS))
        scores[FORWARD], scores[ROT_CW] = 10.0, 5.0
        return FORWARD, scores


def _at(g: ContextualizedMemoryGraph, node: int, box: tuple | None, inner: object, mode: str = "lifelong", target: int = 12) -> CMGAgent:
    return _agent_at(g, node, target, box, inner=inner, mode=mode)


def test_a_veto_fires_on_a_planted_failure_and_changes_the_action() -> None:
    g = ContextualizedMemoryGraph(0.3, math.pi / 6)
    node = g.locate((0, 0, 0), np.zeros(4))
    g.fail(node, 12, FORWARD, BOX, "target_lost")
    # The policy's top action failed here with this box: its next best (by its scores) acts instead.
    assert _at(g, node, BOX, Scored())._decide(_obs(BOX), None) == (ROT_CW, "veto")
    # The next best is not possible here: the one after it.
    no_cw = tuple(int(a != ROT_CW) for a in range(DONE))  # the feasible-action mask over the six moves
    decided = _at(g, node, BOX, Scored())._decide(_obs(BOX, no_cw), None)
    assert decided[1] == "veto" and decided[0] not in (FORWARD, ROT_CW)
    # The object moved (the box disagrees, IoU <= u_th): the failure says nothing about this view.
    moved = (0.0, 0.0, 0.2, 0.2)
    assert _at(g, node, moved, Scored())._decide(_obs(moved), None) == (FORWARD, "policy")
    # Another target, or Algorithm 1 as published: no veto.
    assert _at(g, node, BOX, Scored(), target=13)._decide(_obs(BOX), None) == (FORWARD, "policy")
    assert _at(g, node, BOX, Scored(), mode="paper")._decide(_obs(BOX), None) == (FORWARD, "policy")
    # A policy without scores: the first possible action that did not fail.
    assert _at(g, node, BOX, Unscored())._decide(_obs(BOX), None) == (min(set(range(len(ACTIONS))) - {FORWARD}), "veto")
    # Every action failed here: the policy's own.
    for a in range(len(ACTIONS)):
        g.fail(node, 12, a, BOX, "done_too_far")
    assert _at(g, node, BOX, Scored())._decide(_obs(BOX), None) == (FORWARD, "policy")


class GatedScored(Unscored):
    """A policy with the done gate (`aod_bc --policy.done_from_distance`): P(done) 0.3 decided first, then
    forward 0.8 and rotate_cw 0.15 of the moves; its scores are that two-stage policy's log-probabilities."""

    policy = SimpleNamespace(config=SimpleNamespace(done_from_distance=True))
    scores_without = LeRobotAgent.scores_without

    def act_scored(self, obs: dict, env) -> tuple[int, np.ndarray]:  # noqa: ANN001
        import torch

        from aod_lerobot.policies.encoders import with_done_gate

        moves = torch.full((len(ACTIONS) - 1,), 0.05 / (len(ACTIONS) - 3))
        moves[FORWARD], moves[ROT_CW] = 0.8, 0.15
        logits = torch.cat([moves.log()[:DONE], torch.zeros(1), moves.log()[DONE:]])
        scores = with_done_gate(logits, torch.tensor([math.log(0.3 / 0.7)]), DONE).numpy()
        return FORWARD, scores


def test_a_veto_of_a_gated_policys_move_hands_its_share_to_the_other_moves_not_to_the_stop() -> None:
    """Behind the done gate, the stop's probability is the gate's alone: vetoing the move the policy chose
    leaves it 0.3 against rotate_cw's 0.7 x 0.15 / 0.2 = 0.525, so the memory turns, where ranking by the
    unconditioned scores (0.3 against 0.105) would stop too far. A softmax over every action keeps its ranking."""
    import torch

    from aod_lerobot.policies.encoders import gated_scores_without, with_done_gate

    g = ContextualizedMemoryGraph(0.3, math.pi / 6)
    node = g.locate((0, 0, 0), np.zeros(4))
    g.fail(node, 12, FORWARD, BOX, "target_lost")
    inner = GatedScored()
    _, scores = inner.act_scored({}, None)
    assert int(np.argsort(-scores)[1]) == DONE  # the stop is the unconditioned runner-up
    assert _at(g, node, BOX, inner)._decide(_obs(BOX), None) == (ROT_CW, "veto")
    ungated = GatedScored()
    ungated.policy = SimpleNamespace(config=SimpleNamespace(done_from_distance=False))
    assert _at(g, node, BOX, ungated)._decide(_obs(BOX), None) == (DONE, "veto")
    # The conditional itself: P(done) kept, the moves left sum to 1 - P(done) in their own proportions.
    logits, done = torch.randn(5, len(ACTIONS)), torch.randn(5, 1)
    gated = with_done_gate(logits, done, DONE)
    vetoed = torch.zeros(5, len(ACTIONS), dtype=torch.bool)
    vetoed[:, [FORWARD, LEFT]] = True
    given = gated_scores_without(gated, vetoed, DONE)
    torch.testing.assert_close(given[:, DONE], gated[:, DONE])
    left = [a for a in range(len(ACTIONS)) if a not in (FORWARD, LEFT, DONE)]
    torch.testing.assert_close(given[:, left].exp().sum(-1), 1 - gated[:, DONE].exp())
    torch.testing.assert_close(given[:, left] - given[:, left[:1]], gated[:, left] - gated[:, left[:1]])
    every = torch.ones_like(vetoed)
    torch.testing.assert_close(gated_scores_without(gated, every, DONE), gated)  # every move vetoed: as they were
    # In float32 too where the vetoed move held nearly all the moves' share (1 - 1e-9), which a share taken as the
    # rest minus the vetoed cancels to 0: the best move left keeps its 2/3 of 1 - P(done) and outranks the stop.
    sure = torch.full((1, len(ACTIONS)), -30.0)
    sure[0, FORWARD], sure[0, LEFT], sure[0, ROT_CW] = 0.0, math.log(2e-9), math.log(1e-9)
    gated = with_done_gate(sure, torch.tensor([[math.log(1e-4)]]), DONE).float()
    forward = torch.arange(len(ACTIONS))[None] == FORWARD
    given = gated_scores_without(gated, forward, DONE)
    assert int(given.masked_fill(forward, -torch.inf).argmax()) == LEFT
    assert math.isclose(float(given[0, LEFT].exp()), 2 / 3 * (1 - 1e-4), rel_tol=1e-3)


def test_an_in_task_loop_veto_stops_a_move_repeated_from_the_same_view() -> None:
    """`task_loops`: a move this task already made from this node, with the box as it is now, is vetoed
    (the policy's next best acts); not in another view, not for `done`, not unless asked; behind Algorithm 1 as
    published too, where it is the only veto."""
    g = ContextualizedMemoryGraph(0.3, math.pi / 6)
    node = g.locate((0, 0, 0), np.zeros(4))
    other = g.locate((0.3, 0, 0), np.zeros(4))

    def agent(steps: list, loops: bool = True, mode: str = "lifelong", box: tuple = BOX) -> CMGAgent:
        a = _at(g, node, box, Scored(), mode=mode)
        a.memory.steps = list(steps)
        a.task_loops = loops
        return a

    been = [(node, BOX, FORWARD), (other, BOX, LEFT)]
    assert agent(been)._decide(_obs(BOX), None) == (ROT_CW, "veto")  # forward from here closed a loop: the next best
    assert agent(been, loops=False)._decide(_obs(BOX), None) == (FORWARD, "policy")
    assert agent(been, mode="paper")._decide(_obs(BOX), None) == (ROT_CW, "veto")
    assert agent(been, loops=False, mode="paper")._decide(_obs(BOX), None) == (FORWARD, "policy")
    moved = (0.0, 0.0, 0.2, 0.2)
    assert agent(been, box=moved)._decide(_obs(moved), None) == (FORWARD, "policy")  # another view: another decision
    assert agent([(other, BOX, FORWARD)])._decide(_obs(BOX), None) == (FORWARD, "policy")  # made elsewhere
    assert agent([(node, BOX, FORWARD), (node, BOX, ROT_CW)])._decide(_obs(BOX), None)[0] not in (FORWARD, ROT_CW)


@pytest.mark.parametrize("mode", ["lifelong", "paper"])
def test_in_task_loop_vetoes_break_the_loops_on_an_8_heading_home(synth_root8: Path, mode: str) -> None:
    """The other geometry (45-degree headings, diagonal moves, plain walls): the flawed expert's loops behind the
    lifelong memory, and behind Algorithm 1 as published (which replays a frame-only policy's own choices), are
    gone with `task_loops`, and SR rises (BENCHMARKS.md, "In-task loop vetoes")."""
    scan = [synth_root8 / "Home_003_1"]
    out = {}
    for loops in (False, True):
        agent = CMGAgent(FlawedExpert(), mode=mode, task_loops=loops)
        out[loops], _ = run_long_term(agent, scan, tasks_per_scene=300, seed=0, progress=False)
    assert out[False]["failures"].get("max_steps", 0) >= 10 and out[True]["failures"].get("max_steps", 0) == 0
    assert out[True]["sr"] >= out[False]["sr"] + 0.03


def test_the_failure_is_attributed_to_the_step_that_caused_it() -> None:
    steps = [(0, BOX, FORWARD), (1, BOX, ROT_CW), (2, BOX, ROT_CCW), (1, BOX, FORWARD)]
    for kind in ("done_too_far", "target_lost", "collision", "done_without_target"):
        assert failure_step(steps, kind) == 3
    # Ran out of steps: the move that first brought the robot back where it had stood (2 -> 1).
    assert failure_step(steps, "max_steps") == 2
    assert failure_step([(0, BOX, FORWARD), (1, BOX, FORWARD), (2, BOX, FORWARD)], "max_steps") is None
    assert failure_step([(4, BOX, FORWARD), (4, BOX, FORWARD)], "max_steps") == 0  # a move that went nowhere
    assert failure_step([], "target_lost") is None


def test_failures_and_sightings_are_written_only_in_the_lifelong_mode(synth_root: Path) -> None:
    from aod_lerobot.avdb.scene import load_scene

    scene = load_scene(synth_root / "Home_001_1")
    for mode, written in (("paper", False), ("lifelong", True)):
        memory = LongTermMemory(CMGConfig(mode=mode))
        memory.reset_scan(scene)
        memory.start_task(tuple(scene.poses[0]), 12)
        view = np.zeros(48, np.float32)
        agent_pos = np.array([*BOX, 1, 1, 1, 1, 1, 1, 0, 0, 1, 0], np.float32)
        node = memory.observe(None, agent_pos, view=view)
        memory.record(DONE)
        memory.end_task({"is_success": False, "failure": "done_too_far"})
        assert (memory.cmg.vetoed(node, 12, BOX, 0.5) == {DONE}) is written
        assert (12 in memory.cmg.seen.get(node, {})) is written
        assert memory.cmg.memory == {}  # a failure is never a memory of actions


def _map() -> tuple[ContextualizedMemoryGraph, list[int]]:
    """Nodes 0..4. A success from 1 went forward to 2 and said done there (1, 2 remembered). A failed task
    for the same target walked 0 -> 3 -> 1 (left, right) with the target in view: moves seen, never
    remembered. Another target's task walked 0 -> 4 -> 2 (forward, forward): shorter, but the target
    was never seen from 4."""
    g = ContextualizedMemoryGraph(0.3, math.pi / 6)
    nodes = [g.locate(p, np.zeros(4)) for p in [(0, 0, 0), (0.3, 0.3, 0), (0.6, 0.3, 0), (0, 0.3, 0), (0.3, 0, 0)]]
    for u, a, v in [(1, FORWARD, 2), (0, LEFT, 3), (3, RIGHT, 1), (0, FORWARD, 4), (4, FORWARD, 2)]:
        g.add_edge(nodes[u], a, nodes[v])
    g.commit(12, [(nodes[1], BOX, FORWARD), (nodes[2], BOX, DONE)])
    g.see(12, [(nodes[1], BOX, FORWARD), (nodes[2], BOX, DONE)])
    g.see(12, [(nodes[0], BOX, LEFT), (nodes[3], BOX, RIGHT)])
    g.see(7, [(nodes[0], BOX, FORWARD), (nodes[4], BOX, FORWARD)])
    return g, nodes


def test_map_planning_keeps_the_target_in_view_over_moves_never_remembered() -> None:
    g, n = _map()
    assert g.plan(n[0], 12) is None  # Algorithm 1: node 0 holds no memory for the target
    assert g.map_plan(n[0], 12) == [LEFT, RIGHT, FORWARD, DONE]  # not through node 4, where it was never seen
    # Once the target was seen from node 4 too, the shorter way.
    g.see(12, [(n[4], BOX, FORWARD)])
    assert g.map_plan(n[0], 12) == [FORWARD, FORWARD, DONE]
    # A move that failed for this target, or collided, is never planned along.
    g.fail(n[4], 12, FORWARD, BOX, "target_lost")
    assert g.map_plan(n[0], 12) == [LEFT, RIGHT, FORWARD, DONE]
    g.block(n[3], RIGHT)
    assert g.map_plan(n[0], 12) is None
    # A node the map has not seen the target from yet (this task's start) plans one step into the map.
    g2, m = _map()
    fresh = g2.locate((0.3, 0.6, 0), np.zeros(4))
    g2.add_edge(fresh, ROT_CW, m[1])
    assert g2.map_plan(fresh, 12) == [ROT_CW, FORWARD, DONE]
    # Through the agent: the map branch acts first, and is dropped where the box disagrees with the one seen.
    agent = _at(g2, m[0], BOX, Scored())
    assert agent._decide(_obs(BOX), None) == (LEFT, "map") and agent.plan == [RIGHT, FORWARD, DONE]
    agent.memory.tracker.node, agent.memory._box = m[3], (0.0, 0.0, 0.1, 0.1)
    assert agent._decide(_obs((0.0, 0.0, 0.1, 0.1)), None) == (FORWARD, "policy") and not agent.plans_trusted
    # As published, Algorithm 1 never plans from there.
    assert _at(g2, m[0], BOX, Scored(), mode="paper")._decide(_obs(BOX), None) == (FORWARD, "policy")


def test_a_lost_target_closes_every_known_move_into_that_view() -> None:
    g, n = _map()
    g.add_edge(n[3], ROT_CW, n[4])
    assert g.vetoed(n[0], 12, BOX, 0.5) == set()
    g.see(12, [(n[4], None, DONE)])  # a move ended at node 4 with the target out of view
    assert g.vetoed(n[0], 12, BOX, 0.5) == {FORWARD} and g.vetoed(n[3], 12, BOX, 0.5) == {ROT_CW}
    assert g.vetoed(n[0], 7, BOX, 0.5) == set()  # another target is still in view there
    g.see(12, [(n[4], BOX, FORWARD)])  # seen in view there again (the object moved back)
    assert g.vetoed(n[0], 12, BOX, 0.5) == set()


def test_a_done_that_failed_at_an_end_state_ends_it() -> None:
    g, n = _map()
    assert g.map_plan(n[2], 12) == [DONE]
    g.fail(n[2], 12, DONE, BOX, "done_too_far")  # the object moved away since
    assert n[2] not in g.end_states[12] and g.map_plan(n[0], 12) is None and g.plan(n[1], 12) is None


def test_a_success_clears_a_guessed_veto() -> None:
    g, n = _map()
    g.fail(n[1], 12, FORWARD, BOX, "max_steps")
    assert g.map_plan(n[0], 12) is None
    g.commit(12, [(n[1], BOX, FORWARD), (n[2], BOX, DONE)])
    assert g.failures[n[1]][12] == {} and g.map_plan(n[0], 12) == [LEFT, RIGHT, FORWARD, DONE]


def test_lifelong_memory_learns_the_home_behind_a_flawed_policy(synth_root: Path) -> None:
    scan = [synth_root / "Home_001_1"]
    alone, _ = run_long_term(FlawedExpert(), scan, tasks_per_scene=300, seed=0, progress=False)
    paper, paper_results = run_long_term(CMGAgent(FlawedExpert()), scan, tasks_per_scene=300, seed=0, progress=False)
    agent = CMGAgent(FlawedExpert(), mode="lifelong")
    life, results = run_long_term(agent, scan, tasks_per_scene=300, seed=0, progress=False)
    # Behind a deterministic policy of the current state, Algorithm 1 replays it: the same outcome.
    assert paper["sr"] == alone["sr"] < 0.8
    assert life["sr"] >= alone["sr"] + 0.15 and life["sr_last_quarter"] > life["sr_first_quarter"]
    share = life["branch_share"]
    assert share["map"] > 0 and share["veto"] > 0 and sum(share.values()) == pytest.approx(1.0)
    assert life["tasks_with_veto"] == sum("veto" in r.branches for r in results) > 0
    assert agent.cmg.failures and agent.cmg.seen
    # The in-task loop veto: the loops this policy goes round (max_steps) are broken in the task where they close.
    looping = CMGAgent(FlawedExpert(), mode="lifelong", task_loops=True)
    loops, _ = run_long_term(looping, scan, tasks_per_scene=300, seed=0, progress=False)
    assert life["failures"].get("max_steps", 0) >= 10 and loops["failures"].get("max_steps", 0) == 0
    assert loops["sr"] > life["sr"]
    # The views where a move lost the target are on the map, out of view (the observation the task ended on).
    lost = [r for r in results if r.failure == "target_lost"]
    assert lost and any(box is None for at in agent.cmg.seen.values() for box in at.values())


def test_memory_as_published_gives_the_paths_of_the_policy_alone(bc_checkpoint: Path, synth_root: Path) -> None:
    """The property that makes BC + Algorithm 1 equal BC: the memory replays the policy's own successful
    choices (pinned with the flawed expert, where plans do act, and with a trained aod_bc)."""
    scan = [synth_root / "Home_002_1"]
    for make in (FlawedExpert, lambda: make_agent(str(bc_checkpoint))):
        inner = make()
        res = getattr(inner, "resolution", (160, 90))
        _, alone = run_long_term(make(), scan, tasks_per_scene=60, seed=1, resolution=res, progress=False)
        summary, paper = run_long_term(CMGAgent(inner), scan, tasks_per_scene=60, seed=1, resolution=res, progress=False)
        assert [r.path for r in paper] == [r.path for r in alone]
        if isinstance(inner, FlawedExpert):
            assert summary["branch_share"]["plan"] > 0  # the property is not vacuous


def test_lifelong_memory_file_round_trip_and_version_2(tmp_path: Path) -> None:
    g, n = _map()
    g.scene = "Home_001_1"
    g.fail(n[4], 12, FORWARD, BOX, "target_lost")
    g.fail(n[0], 12, DONE, None, "done_without_target")
    g.see(12, [(n[4], None, DONE)])
    path = g.save(tmp_path / "m.json")
    back = ContextualizedMemoryGraph.load(path)
    assert back.to_json() == g.to_json() and back.map_plan(n[0], 12) == g.map_plan(n[0], 12)
    data = json.loads(path.read_text())
    old = {k: v for k, v in data.items() if k not in ("failures", "seen")}
    path.write_text(json.dumps({**old, "version": 2}))  # written before the lifelong memory existed
    v2 = ContextualizedMemoryGraph.load(path)
    assert v2.failures == {} and v2.seen == {} and v2.memory == g.memory
    with pytest.raises(CMGFileError, match="field 'failures' refers to node 9"):
        ContextualizedMemoryGraph.from_json({**data, "failures": [[9, 12, FORWARD, list(BOX), "target_lost"]]}, "f.json")
    with pytest.raises(CMGFileError, match="field 'seen' has a box of 3 numbers"):
        ContextualizedMemoryGraph.from_json({**data, "seen": [[0, 12, [0, 0, 1]]]}, "f.json")
    with pytest.raises(CMGFileError, match="field 'failures' has action index 9"):
        ContextualizedMemoryGraph.from_json({**data, "failures": [[0, 12, 9, list(BOX), "target_lost"]]}, "f.json")


def test_cli_lifelong_mode_and_learning_curve(synth_root: Path, tmp_path: Path) -> None:
    from aod_lerobot.cli import main

    scans = ["--scenes", str(synth_root / "Home_001_1"), "--tasks-per-scene", "20"]
    assert main(["eval", "--policy", "forward", *scans, "--out", str(tmp_path / "x"), "--cmg-mode", "lifelong"]) == 2  # needs --cmg
    out = tmp_path / "run"
    assert main(["eval", "--policy", "forward", "--cmg", "--cmg-mode", "lifelong", *scans, "--memory-dir", str(tmp_path / "m"), "--out", str(out)]) == 0
    summary = json.loads((out / "results.json").read_text())
    assert summary["policy"] == "forward+cmg-lifelong" and "sr_last_quarter" in summary and (out / "learning_curve.png").is_file()
    saved = ContextualizedMemoryGraph.load(tmp_path / "m" / "Home_001_1.cmg.json")
    assert saved.failures and saved.seen  # every task of forward fails: each one left its failure behind
    assert main(["eval", "--policy", "forward", "--cmg-task-loops", *scans, "--out", str(tmp_path / "y")]) == 2  # needs --cmg
    assert main(["eval", "--policy", "forward", "--cmg", "--cmg-task-loops", *scans, "--out", str(tmp_path / "y")]) == 0  # as published + loops
    assert main(["eval", "--policy", "forward", "--cmg", "--cmg-mode", "lifelong", "--cmg-task-loops", *scans, "--out", str(tmp_path / "y")]) == 0


def test_a_carried_lifelong_memory_of_another_home_is_refused(synth_root: Path, tmp_path: Path) -> None:
    from aod_lerobot.avdb.scene import load_scene

    agent = CMGAgent(FlawedExpert(), mode="lifelong", memory_dir=tmp_path)
    run_long_term(agent, [synth_root / "Home_002_1"], tasks_per_scene=20, seed=0, progress=False)
    other = ContextualizedMemoryGraph.load(tmp_path / "Home_002_1.cmg.json")
    assert other.failures
    with pytest.raises(CMGFileError, match="cannot be carried"):
        CMGAgent(make_agent("expert"), mode="lifelong").memory.carry(other, load_scene(synth_root / "Home_001_2"))


def test_the_avdb_env_lets_the_memory_decide_for_lerobot_eval(synth_root: Path) -> None:
    """lerobot-eval's env: the memory overrides the action the policy sent, and says which branch acted."""
    from aod_lerobot.envs.configuration_avdb import AVDBEnvConfig
    from aod_lerobot.envs.wrappers import make_cmg_env
    from aod_lerobot.errors import ConfigFieldError

    cfg = AVDBEnvConfig(scene_dirs=[str(synth_root / "Home_001_1")], cmg_mode="lifelong", observation_width=80, observation_height=45)
    env = make_cmg_env(**cfg.gym_kwargs)
    base = env.unwrapped
    policy = FlawedExpert()
    branches, sent, taken = [], [], []
    obs, info = env.reset(seed=0)
    policy.reset_scan(base)
    for _ in range(1500):
        a = policy.act(obs, base)
        obs, _, term, trunc, info = env.step(np.array([a]))
        branches.append(info["cmg_branch"])
        sent.append(a)
        taken.append(info["cmg_action"])
        if term or trunc:
            obs, info = env.reset()
    assert set(branches) <= {"map", "plan", "memory", "veto", "policy"} and {"map", "veto"} <= set(branches)
    vetoed = [(s, t) for s, t, b in zip(sent, taken, branches, strict=True) if b == "veto"]
    assert all(s != t for s, t in vetoed)
    assert all(s == t for s, t, b in zip(sent, taken, branches, strict=True) if b == "policy")
    with pytest.raises(ConfigFieldError, match="--env.cmg_mode must be one of"):
        AVDBEnvConfig(cmg_mode="always")
    with pytest.raises(ConfigFieldError, match="needs the CMG"):
        AVDBEnvConfig(cmg_mode="paper", cmg_feature=False)
    with pytest.raises(ConfigFieldError, match="--env.cmg_task_loops is a veto of the memory's decisions"):
        AVDBEnvConfig(cmg_task_loops=True)


def test_the_avdb_envs_in_task_loop_vetoes_break_the_loops_for_lerobot_eval(synth_root: Path) -> None:
    """`--env.cmg_task_loops` behind Algorithm 1 as published: the flawed expert's episodes that ran to the step
    limit, going round a loop, end instead; a vetoed move is never the one the policy sent."""
    from aod_lerobot.envs.configuration_avdb import AVDBEnvConfig
    from aod_lerobot.envs.wrappers import make_cmg_env

    limits = {}
    for loops in (False, True):
        cfg = AVDBEnvConfig(scene_dirs=[str(synth_root / "Home_001_1")], cmg_mode="paper", cmg_task_loops=loops, observation_width=80,
                            observation_height=45, episode_length=40)  # fmt: skip
        env = make_cmg_env(**cfg.gym_kwargs)
        base, policy = env.unwrapped, FlawedExpert()
        obs, _ = env.reset(seed=0)
        policy.reset_scan(base)
        limits[loops], episodes = 0, 0
        while episodes < 120:
            a = policy.act(obs, base)
            obs, _, term, trunc, info = env.step(np.array([a]))
            assert info["cmg_branch"] != "veto" or (loops and info["cmg_action"] != a)
            if term or trunc:
                limits[loops] += int(info.get("failure") == "max_steps")
                episodes += 1
                obs, _ = env.reset()
    assert limits[False] >= 5 and limits[True] == 0, limits
