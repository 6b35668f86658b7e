"""Where a policy fails, in the geometry any home shares: the move that lost the target and where the
target's box stood in the image before it, and SR by the target's box position and by the task's length.
The long-term harness's per-task results (`TaskResult`: the images visited and the actions taken) hold
all of it; the scans give the boxes.

Used by the generalisation benchmark (issue 26) to ask whether a failure was foreseeable from the inputs
the policy reads: a `forward` that loses a target whose box stood at the image's edge was.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from pathlib import Path

from aod_lerobot.avdb.scene import Scene, load_scene
from aod_lerobot.eval.harness import TaskResult

EDGE = 0.2  # the outer fifth of the image on either side
LENGTH_BINS = ((1, 5), (6, 10), (11, 15), (16, 10**9))


def box_centre_x(scene: Scene, image: str, target: str) -> float | None:
    """The target box's centre, as a fraction of the image width; None when it is not in view."""
    box = scene.box_of(image, target)
    return None if box is None else (box.x1 + box.x2) / 2 / scene.image_size[0]


def _bin(x: float | None) -> str:
    if x is None:
        return "not in view"
    return "edge" if x < EDGE or x > 1 - EDGE else "inner"


def failure_geometry(results: Iterable[TaskResult], scans: Iterable[str | Path]) -> dict:
    """Counts over `results` (tasks of `scans`, by scene name):

    - `target_lost`: the losing action, and the box centre before it (`edge`: outer fifth, `inner`);
    - `start_box`: tasks and successes by where the box stood at the task's start;
    - `optimal_length`: tasks and successes by the exact expert's path length (how far the target was).
    """
    scenes = {Path(p).name: load_scene(p) for p in scans}
    lost_action: Counter[str] = Counter()
    lost_box: Counter[str] = Counter()
    start: dict[str, list[int]] = {}
    length: dict[str, list[int]] = {}
    for r in results:
        scene = scenes[r.scene]
        cell = start.setdefault(_bin(box_centre_x(scene, r.start, r.target)), [0, 0])
        cell[0] += 1
        cell[1] += r.success
        label = next(f"{a}-{b}" if b < 10**9 else f"{a}+" for a, b in LENGTH_BINS if a <= max(r.optimal_length, 1) <= b)
        cell = length.setdefault(label, [0, 0])
        cell[0] += 1
        cell[1] += r.success
        if r.failure == "target_lost" and r.actions and len(r.path) >= 2:
            lost_action[r.actions[-1]] += 1
            lost_box[_bin(box_centre_x(scene, r.path[-2], r.target))] += 1
    rates = lambda d: {k: {"tasks": n, "sr": s / n} for k, (n, s) in sorted(d.items())}  # noqa: E731
    return {
        "target_lost": {"by_action": dict(lost_action), "by_box_before": dict(lost_box)},
        "start_box": rates(start),
        "optimal_length": rates(length),
    }


OFFSET_BINS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5001)  # the box centre's distance from the image's centre line


def action_probability_by_box(agent: object, scans: Iterable[str | Path], *, action: str = "forward", n_states: int = 300, seed: int = 0) -> dict:
    """How a policy's probability of `action` follows the target's box: at up to `n_states` task starts
    per scan (the target in view), by the box centre's horizontal distance from the image's centre
    line, the policy's mean probability of `action` beside the share of those states where the exact
    expert has it among its optimal moves. `agent` is a `LeRobotAgent` whose policy has `logits`
    (aod_bc). A policy that reads the box's geometry lowers `forward` as the box nears the edge, as the
    expert does, in a home it never saw as in its own."""
    import numpy as np
    import torch

    from aod_lerobot.avdb.scene import ACTIONS
    from aod_lerobot.envs import AODEnv
    from aod_lerobot.expert.information import optimal_actions
    from aod_lerobot.expert.strategies import ExpertPlanner

    a = ACTIONS.index(action)
    policy = agent.policy
    if not hasattr(policy, "logits"):
        raise TypeError(f"{agent.name}: action_probability_by_box needs a policy with logits (aod_bc)")
    sums = np.zeros((len(OFFSET_BINS) - 1, 3))  # states, policy probability, expert's share
    rng = np.random.default_rng(seed)
    for scan in scans:
        env = AODEnv([scan], resolution=agent.resolution)
        env.reset(seed=seed)
        planner = ExpertPlanner(env.scene_tasks)
        tasks = env.task_list
        optimal: dict[int, np.ndarray] = {}
        for k in rng.permutation(len(tasks))[:n_states]:
            task = tasks[int(k)]
            obs, info = env.reset(options={"scene": task.scene, "start": task.start, "target": task.target})
            x = box_centre_x(env.scene, task.start, task.target)
            if x is None:
                continue
            b = int(np.searchsorted(OFFSET_BINS, abs(x - 0.5), side="right") - 1)
            agent.reset_task(env)
            with torch.inference_mode():
                p = torch.softmax(policy.logits(agent.batch(obs, env)), -1)[0, a].item()
            if env.target_id not in optimal:
                optimal[env.target_id] = optimal_actions(planner, env.target_id)
            sums[b] += (1, p, optimal[env.target_id][env.scene.index[task.start], a])
    return {
        f"{lo:.1f}-{min(hi, 0.5):.1f}": {"states": int(n), "policy": float(s / n), "expert": float(e / n)}
        for (lo, hi), (n, s, e) in zip(zip(OFFSET_BINS, OFFSET_BINS[1:], strict=False), sums, strict=True) if n
    }
