"""How much of the exact expert's choice the image-free inputs (the target's box, the feasible moves and,
when asked, the target's distance) determine: the accuracy bound of any policy that reads only those.

States of every scan given are grouped by what such a policy observes there — box corners on a grid of
`box_bins` cells per image side, the six feasibility bits, the distance in bins of `distance_step` metres — pooled
over scans, as one policy must serve every home. In a group, the best any function of the inputs can do
is the action optimal at the most of its states (a state may have several optimal actions: the exact
expert's ties). The bound is that count over all states; where it is below 1, the move depends on what
these inputs do not say (a wall out of view, a room behind the robot) and only the image, the memory or
luck can tell.

Only states where the target is in view and a goal is reachable count: the states a task can be in.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from aod_lerobot.avdb.scene import ACTIONS, load_scene
from aod_lerobot.avdb.tasks import DEFAULT_GOAL_DISTANCE, SceneTasks
from aod_lerobot.expert.strategies import ExpertPlanner

DONE = ACTIONS.index("done")


def optimal_actions(planner: ExpertPlanner, target: int) -> np.ndarray:
    """(N, 7) bool: the actions on some optimal path from each state (the exact expert's ties); `done`
    alone at the goals, none where no goal is reachable."""
    cost, _ = planner.optimal_tables(target)
    scene, tasks = planner.scene, planner.tasks
    n = len(scene)
    P = scene.pointers
    in_view = tasks.targets[target].in_view
    M = n + 1  # optimal_tables' weight of a state without the target
    safe = np.maximum(P, 0)
    total = np.where(P >= 0, np.where(in_view[safe], 1.0, M + 1.0) + cost[safe], np.inf)
    best = total.min(axis=1, keepdims=True)
    out = np.zeros((n, len(ACTIONS)), bool)
    out[:, : P.shape[1]] = np.isfinite(best) & np.isclose(total, best)
    goals = tasks.goals(target)
    out[goals] = False
    out[goals, DONE] = True
    return out


def observation_keys(tasks: SceneTasks, target: int, box_bins: int, distance_step: float | None) -> list[tuple]:
    """Per state, what an image-free policy observes there, quantised (None where the target is not in view)."""
    scene = tasks.scene
    w, h = scene.image_size
    info = tasks.targets[target]
    feasible = scene.pointers >= 0
    keys: list[tuple] = []
    for i in range(len(scene)):
        box = scene.box_of(i, target) if info.in_view[i] else None
        if box is None:
            keys.append(None)
            continue
        corners = tuple(min(int(v * box_bins), box_bins - 1) for v in (box.x1 / w, box.y1 / h, box.x2 / w, box.y2 / h))
        key = (corners, tuple(feasible[i].tolist()))
        if distance_step is not None:
            d = info.distance[i]
            key += (int(np.ceil(d / distance_step)) if np.isfinite(d) else -1,)  # (k-1)*step < d <= k*step: the goal radius a bin edge
        keys.append(key)
    return keys


def _states(scans: Iterable[str | Path], box_bins: int, distance_step: float | None, goal_distance: float) -> Iterator[tuple[tuple, np.ndarray]]:
    """(observation key, optimal actions) of every state a task can be in, over every target of `scans`."""
    for scan in scans:
        tasks = SceneTasks(load_scene(scan), goal_distance)
        planner = ExpertPlanner(tasks)
        for target in tasks.targets:
            opt = optimal_actions(planner, target)
            for i, key in enumerate(observation_keys(tasks, target, box_bins, distance_step)):
                if key is not None and opt[i].any():
                    yield key, opt[i]


def information_bound(
    scans: Iterable[str | Path], *, box_bins: int = 16, distance_step: float | None = None, goal_distance: float = DEFAULT_GOAL_DISTANCE,
    transfer_to: Iterable[str | Path] | None = None,
) -> dict:  # fmt: skip
    """{"bound": the best per-state accuracy of a policy of the image-free inputs on `scans`, "states",
    "groups", "ambiguous_states": states in groups where no one action is optimal everywhere,
    "done_bound": the same over the states where done is optimal (the distance judgement)}. With
    `transfer_to` (other homes), also how the best action per observation of `scans` fares there:
    "transfer_accuracy" over the states whose observation `scans` has, "transfer_coverage" their share —
    whether the geometry's answer carries over to homes it was not read from."""
    groups: dict[tuple, np.ndarray] = defaultdict(lambda: np.zeros(len(ACTIONS), np.int64))
    sizes: dict[tuple, int] = defaultdict(int)
    done_states: dict[tuple, int] = defaultdict(int)
    for key, opt in _states(scans, box_bins, distance_step, goal_distance):
        groups[key] += opt
        sizes[key] += 1
        done_states[key] += bool(opt[DONE])
    states = sum(sizes.values())
    right = sum(int(c.max()) for c in groups.values())
    ambiguous = sum(sizes[k] for k, c in groups.items() if c.max() < sizes[k])
    done_total = sum(done_states.values())
    done_right = sum(done_states[k] for k, c in groups.items() if done_states[k] and c[DONE] == c.max())
    out = {
        "bound": right / states if states else float("nan"),
        "states": states,
        "groups": len(groups),
        "ambiguous_states": ambiguous,
        "done_bound": done_right / done_total if done_total else float("nan"),
        "box_bins": box_bins,
        "distance_step": distance_step,
    }
    if transfer_to is not None:
        best = {k: int(c.argmax()) for k, c in groups.items()}
        seen = hit = total = 0
        for key, opt in _states(transfer_to, box_bins, distance_step, goal_distance):
            total += 1
            if key in best:
                seen += 1
                hit += bool(opt[best[key]])
        out["transfer_accuracy"] = hit / seen if seen else float("nan")
        out["transfer_coverage"] = seen / total if total else float("nan")
    return out
