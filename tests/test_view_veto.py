"""The camera model (`avdb.camera`) and the view veto it gives any policy at evaluation (`LeRobotAgent.view_veto`):
where a target's box goes when the robot moves, checked against the scans' own outcomes on 30- and 45-degree
scans, and the veto the same in the harness and in batched evaluation."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from aod_lerobot.avdb.camera import CX_N, CY_N, box_after, occluded_share, predicted_box, view_losing_moves
from aod_lerobot.avdb.poses import relative_motion
from aod_lerobot.avdb.scene import MOVES, load_scene
from aod_lerobot.avdb.state import STATE_DIM
from aod_lerobot.envs.aod_env import LoadedScan
from aod_lerobot.envs.batched import scan_tables
from aod_lerobot.errors import AODInputError
from aod_lerobot.eval import run_long_term
from aod_lerobot.eval.agents import make_agent, make_eval_agent
from aod_lerobot.eval.batched import losing_moves, run_batched

FORWARD, ROT_CCW, ROT_CW = MOVES.index("forward"), MOVES.index("rotate_ccw"), MOVES.index("rotate_cw")


def _state(box: tuple[float, float, float, float], distance: float | None) -> np.ndarray:
    s = np.zeros(STATE_DIM, np.float32)
    s[0:4] = box
    s[4:10] = 1
    if distance is not None:
        s[14:16] = distance, 1
    return s


def test_the_box_moves_as_the_camera_does() -> None:
    centred_far = _state((0.48, 0.45, 0.52, 0.55), 4.0)
    assert box_after(centred_far, (0.3, 0, 0))[0] == pytest.approx(1.0)  # ahead and far: stays whole
    assert box_after(centred_far, (0, 0, 0))[0] == pytest.approx(1.0)
    assert box_after(centred_far, (4.2, 0, 0))[0] == 0.0  # walked past it: behind the camera
    right_edge = _state((0.85, 0.45, 0.95, 0.55), 2.0)
    assert box_after(right_edge, (0, 0, math.radians(30)))[0] == 0.0  # turning left moves the scene right: out
    assert box_after(right_edge, (0, 0, -math.radians(30)))[0] == pytest.approx(1.0)  # turning right brings it in
    assert box_after(right_edge, (0, 0.3, 0))[0] < 0.9 and box_after(right_edge, (0, -0.3, 0))[0] == pytest.approx(1.0)  # stepping left pushes it out
    low_near = _state((0.4, 0.8, 0.6, 0.98), 1.2)
    assert box_after(low_near, (0.3, 0, 0))[0] < box_after(low_near, (0, 0, 0))[0]  # closer, it grows out of the bottom
    assert math.isnan(box_after(_state((0.4, 0.4, 0.6, 0.6), None), (0.3, 0, 0))[0])  # no depth: nothing to project
    # The box itself: unmoved, it stays; halfway to the target, it doubles about the principal point, at half the depth.
    box, z = predicted_box(np.stack([right_edge, right_edge]), np.array([[0, 0, 0], [1.0, 0, 0]]))
    assert box[0] == pytest.approx(right_edge[0:4], abs=1e-6) and z[0] == pytest.approx(2.0)
    centre = np.array([CX_N, CY_N, CX_N, CY_N])
    assert box[1] == pytest.approx(centre + 2 * (right_edge[0:4] - centre), abs=1e-6) and z[1] == pytest.approx(1.0)
    # The veto: predicted losses and the infeasible moves; nothing predicted without a distance.
    moves = np.array([[0.3, 0, 0], [-0.3, 0, 0], [0, 0.3, 0], [0, -0.3, 0], [0, 0, math.radians(30)], [0, 0, -math.radians(30)]])
    blocked = right_edge.copy()
    blocked[4 + FORWARD] = 0
    vetoed = view_losing_moves(np.stack([right_edge, blocked, _state((0.85, 0.45, 0.95, 0.55), None)]), moves, 0.0)
    assert vetoed[0, ROT_CCW] and not vetoed[0, ROT_CW] and not vetoed[0, FORWARD]
    assert vetoed[1, FORWARD] and vetoed[1, ROT_CCW]
    assert not vetoed[2].any()


@pytest.mark.parametrize("root", ["synth_root", "synth_root8"])
def test_the_camera_model_predicts_the_scans_own_outcomes(root: str, request: pytest.FixtureRequest) -> None:
    """On every (state with the target in view, feasible move) of a 12 x 30-degree and an 8 x 45-degree scan: the
    scan's motions are its primitives', at each heading its own, and most moves the model says leave nothing of the box do lose the
    target, most rotations that lose it are foreseen, and the model vetoes few of the moves that keep it."""
    scan = request.getfixturevalue(root) / ("Home_001_1" if root == "synth_root" else "Home_003_1")
    scene = load_scene(scan)
    motions = scene.move_motions
    # Forward goes ahead by about a step (at a 30-degree heading the neighbour ahead is not exactly one step away).
    assert 0.7 * scene.translation_step < motions[FORWARD][0] <= 1.05 * scene.translation_step
    assert abs(motions[FORWARD][1]) < 0.1 * scene.translation_step and motions[FORWARD][2] == pytest.approx(0, abs=1e-6)
    assert motions[ROT_CCW][2] == pytest.approx(scene.rotation_step, abs=1e-6) and motions[ROT_CW][2] == pytest.approx(-scene.rotation_step, abs=1e-6)
    # Each edge's motion is its pointer's; the veto's is the median of a move's edges from the image's heading
    # class, and a forward move at a heading off the grid's axes goes further than one step (sqrt(2) at 45 degrees).
    edge = scene.pointer_motions
    src, move = np.nonzero(scene.pointers >= 0)
    for a, m in zip(src[::7].tolist(), move[::7].tolist(), strict=True):
        assert edge[a, m] == pytest.approx(relative_motion(scene.poses[a], scene.poses[scene.pointers[a, m]]), abs=1e-9)
    assert np.isnan(edge[scene.pointers < 0]).all()
    heading = scene.heading_of
    assert sorted(set(heading.tolist())) == list(range(scene.n_rotations))
    ccw = scene.pointers[:, ROT_CCW]
    has = ccw >= 0
    assert ((heading[ccw[has]] - heading[has]) % scene.n_rotations == 1).all()  # one rotation: the next class
    # A scan whose headings sit off the axes, with reconstruction noise (a real scan's), keeps its classes.
    rng = np.random.default_rng(0)
    noisy = scene.poses.copy()
    noisy[:, 2] = np.angle(np.exp(1j * (noisy[:, 2] + math.radians(13) + rng.normal(0, math.radians(3), len(noisy)))))
    shifted = dataclasses.replace(scene, poses=noisy).heading_of
    assert len(set(((shifted - heading) % scene.n_rotations).tolist())) == 1
    own = scene.heading_motions
    ahead = scene.pointers[:, FORWARD] >= 0
    for h in range(scene.n_rotations):
        rows = heading == h
        assert np.allclose(own[rows], own[rows][0])  # one motion per (heading, move)
        assert own[rows][0, FORWARD] == pytest.approx(np.median(edge[rows & ahead, FORWARD], axis=0))
    lengths = np.hypot(own[:, FORWARD, 0], own[:, FORWARD, 1]) / scene.translation_step
    if root == "synth_root8":
        assert np.allclose(sorted(set(np.round(lengths, 3).tolist())), [1.0, math.sqrt(2)], atol=1e-3)
    loaded = LoadedScan(scan, (160, 90), 1.0, True)
    tables = scan_tables(loaded.scene, loaded.tasks)
    k, i = np.nonzero(tables.in_view & (tables.state[:, :, 15] > 0))
    truth = losing_moves(tables, k, i)[:, : len(MOVES)]
    feasible = tables.next_image[i] >= 0
    by_median = view_losing_moves(tables.state[k, i], motions, 0.0)
    predicted = view_losing_moves(tables.state[k, i], own[i], 0.0)
    hit, said = (predicted & truth & feasible).sum(), (predicted & feasible).sum()
    assert said > 20 and hit / said > 0.8, (hit, said)
    # The motion at the robot's heading foresees more of the losing moves than one motion per move, and no worse.
    assert (predicted & truth & feasible).sum() > (by_median & truth & feasible).sum()
    assert (predicted & ~truth & feasible).sum() <= (by_median & ~truth & feasible).sum()
    # The depth image's occluders foresee more again, most of what they add right.
    occluded = view_losing_moves(tables.state[k, i], own[i], 0.0, scene.depth_grid(i))
    added = occluded & ~predicted & feasible
    assert (predicted & ~occluded).sum() == 0 and added.sum() > 10 and (added & truth).sum() / added.sum() > 0.5, ((added & truth).sum(), added.sum())
    rot = np.zeros_like(truth)
    rot[:, [ROT_CCW, ROT_CW]] = True
    assert (predicted & truth & rot & feasible).sum() / max(1, (truth & rot & feasible).sum()) > 0.8
    assert (predicted & ~truth & feasible).sum() / max(1, (~truth & feasible).sum()) < 0.1


def test_the_view_veto_is_the_same_in_the_harness_and_batched_and_never_takes_a_vetoed_move(bc_checkpoint: Path, synth_root: Path) -> None:
    scan = synth_root / "Home_002_1"
    plain = make_agent(str(bc_checkpoint))
    agent = make_agent(str(bc_checkpoint), view_veto=0.25)
    assert agent.name.endswith("+view-veto0.25")
    res = agent.resolution
    a, ra = run_long_term(agent, [scan], tasks_per_scene="all", seed=2, resolution=res, progress=False)
    b, rb = run_batched(agent, [scan], tasks_per_scene="all", seed=2, resolution=res, batch_size=32, progress=False)
    assert [(r.success, r.failure, r.path, r.actions) for r in ra] == [(r.success, r.failure, r.path, r.actions) for r in rb]
    assert a["sr"] == b["sr"]
    _, rp = run_batched(plain, [scan], tasks_per_scene="all", seed=2, resolution=res, batch_size=32, progress=False)
    assert [r.actions for r in rp] != [r.actions for r in rb]  # the veto changed decisions
    # With the depth image's occluders: the same decisions in both paths, and other decisions than without them.
    seen = make_agent(str(bc_checkpoint), view_veto=0.25, view_occlusion=True)
    _, ho = run_long_term(seen, [scan], tasks_per_scene=60, seed=2, resolution=res, progress=False)
    _, bo = run_batched(seen, [scan], tasks_per_scene=60, seed=2, resolution=res, batch_size=32, progress=False)
    assert [(r.success, r.path, r.actions) for r in ho] == [(r.success, r.path, r.actions) for r in bo]
    _, every = run_batched(seen, [scan], tasks_per_scene="all", seed=2, resolution=res, batch_size=32, progress=False)
    assert [r.actions for r in every] != [r.actions for r in rb]
    loaded = LoadedScan(scan, res, 1.0, True)
    tables = scan_tables(loaded.scene, loaded.tasks)
    row = {int(t): n for n, t in enumerate(tables.targets)}
    target_of = {(t.start, t.target): row[t.target_id] for t in loaded.task_list}
    index = loaded.scene.index
    # Behind the lifelong memory with its loop vetoes too, the policy's own decisions keep out of the vetoed moves.
    memory, _ = make_eval_agent(str(bc_checkpoint), memory=True, mode="lifelong", task_loops=True, view_veto=0.25)
    _, rm = run_long_term(memory, [scan], tasks_per_scene=40, seed=2, resolution=res, progress=False)
    taken = 0
    for r in [*rb, *rm]:
        t = target_of[(r.start, r.target)]
        for name, action, branch in zip(r.path[:-1], r.actions, r.branches, strict=True):
            vetoed = agent.view_vetoes(tables.state[t, index[name]][None], loaded.scene, [index[name]])[0]
            if action != "done" and branch == "policy" and not vetoed.all():
                assert not vetoed[MOVES.index(action)], (name, action)
            taken += 1
    assert taken > 100
    with pytest.raises(AODInputError, match="view veto"):
        make_agent("forward", view_veto=0.25)


def test_what_the_depth_image_shows_in_the_way_hides_the_box() -> None:
    """A near wall fills the left half of the depth image, the target 3 m ahead just right of the centre: stepping
    left brings the wall across it (the nearer a thing, the further it moves in the image), stepping right or
    turning towards the wall's far side does not; no reading or no distance hides nothing."""
    target = _state((0.52, 0.4, 0.6, 0.6), 3.0)
    depth = np.full((54, 96), 3.2, np.float32)
    depth[:, :45] = 1.0
    left, right, ahead = np.array([0, 0.6, 0]), np.array([0, -0.6, 0]), np.array([0.3, 0, 0])
    assert occluded_share(depth[None], target, left)[0] == 1.0
    assert occluded_share(depth[None], target, right)[0] == 0.0 and occluded_share(depth[None], target, ahead)[0] == 0.0
    assert 0 < occluded_share(depth[None], target, np.array([0, 0.15, 0]))[0] < 1  # a short step: the wall's edge comes part way
    assert occluded_share(np.zeros((1, 54, 96)), target, left)[0] == 0.0
    assert occluded_share(depth[None], _state((0.52, 0.4, 0.6, 0.6), None), left)[0] == 0.0
    moves = np.array([left, right, ahead, [0, 0, 0.5], [0, 0, -0.5], [-0.3, 0, 0]])
    with_depth = view_losing_moves(np.stack([target, target]), moves, 0.0, np.stack([depth, np.zeros_like(depth)]))
    assert with_depth[0].tolist() == [True, False, False, False, False, False]
    assert not with_depth[1].any() and not view_losing_moves(target, moves, 0.0).any()  # no depth, no occluder


def test_a_vetoed_move_hands_its_share_to_the_other_moves_for_an_ungated_policy_too() -> None:
    """One softmax over every action (no done gate): forward 0.6, done 0.3, rotate_cw 0.06, the rest 0.01 each.
    Vetoing forward must not make the stop the pick (ranked as they were, done would be the runner-up): the moves
    left share forward's 0.6 in their proportions (rotate_cw: 0.06 / 0.1 x 0.7 = 0.42), the stop keeps its 0.3."""
    import torch

    from aod_lerobot.avdb.scene import DONE
    from aod_lerobot.eval.agents import LeRobotAgent

    probs = torch.full((1, len(MOVES) + 1), 0.01)
    probs[0, FORWARD], probs[0, DONE], probs[0, ROT_CW] = 0.6, 0.3, 0.06
    agent = LeRobotAgent.__new__(LeRobotAgent)
    agent.policy = type("P", (), {"action_scores": lambda self, batch: probs.log(), "config": None})()
    vetoed = np.zeros((1, len(MOVES) + 1), dtype=bool)
    vetoed[0, FORWARD] = True
    scores = agent._scores({}, vetoed)
    assert int(scores.argmax()) == ROT_CW
    assert float(scores[0, ROT_CW].exp()) == pytest.approx(0.42, rel=1e-4) and float(scores[0, DONE].exp()) == pytest.approx(0.3, rel=1e-4)
    assert int(agent._scores({}, np.ones_like(vetoed)).argmax()) == FORWARD  # everything vetoed: as the policy ranks them


def test_the_oracle_vetoes_bound_a_policy_from_the_scans_own_outcomes(bc_checkpoint: Path, synth_root: Path) -> None:
    """`losing_moves` in batched evaluation: the policy never collides and loses the target only where every move
    would (then the veto stands aside); its SR is at least the policy's own. `dooming_moves` reads the exact
    expert's tables, which the evaluation builds for it alone."""
    from aod_lerobot.eval.batched import dooming_moves

    agent = make_agent(str(bc_checkpoint))
    scan = [synth_root / "Home_002_1"]
    plain, _ = run_batched(agent, scan, tasks_per_scene="all", seed=2, resolution=agent.resolution, progress=False)
    judged, _ = run_batched(agent, scan, tasks_per_scene="all", seed=2, resolution=agent.resolution, progress=False, veto=losing_moves)
    assert judged["veto"] == "losing_moves" and "collision" not in judged["failures"]
    assert judged["failures"].get("target_lost", 0) <= 0.02 * judged["tasks"]
    assert judged["sr"] >= plain["sr"] and plain["failures"].get("target_lost", 0) > judged["failures"].get("target_lost", 0)
    assert dooming_moves.reads_expert and not getattr(losing_moves, "reads_expert", False)
    doomed, _ = run_batched(agent, scan, tasks_per_scene="all", seed=2, resolution=agent.resolution, progress=False, veto=dooming_moves)
    assert doomed["sr"] >= judged["sr"] - 0.02
