"""Where a policy fails, in the geometry any home shares: the move that lost the target and where the
target's box stood in the image before it, and SR by the target's box position and by the task's length.
The long-term harness's per-task results (`TaskResult`: the images visited and the actions taken) hold
all of it; the scans give the boxes.

Used by the generalisation benchmark (issue 26) to ask whether a failure was foreseeable from the inputs
the policy reads: a `forward` that loses a target whose box stood at the image's edge was.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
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


def load_scenes(scans: Iterable[str | Path]) -> dict[str, Scene]:
    """The scans by scene name, loaded once for the analyses of one evaluation."""
    return {Path(p).name: load_scene(p) for p in scans}


def failure_geometry(results: Iterable[TaskResult], scans: Iterable[str | Path] | dict[str, Scene]) -> dict:
    """Counts over `results` (tasks of `scans`, by scene name; `scans` may be `load_scenes`' answer):

    - `target_lost`: the losing action, and the box centre before it (`edge`: outer fifth, `inner`);
    - `start_box`: tasks and successes by where the box stood at the task's start;
    - `optimal_length`: tasks and successes by the exact expert's path length (how far the target was);
    - `by_length`: [tasks, successes] at each such length, `done` counted (`decision_reliability` fits it);
    - `move_hazard`: [moves, fatal moves] by the box centre's offset from the image's centre line before the
      move (`OFFSET_BINS`; fatal: it lost the target or collided), and `done_hazard`: [dones, dones too far].
      Every decision counted, not only the failures': where each decision is riskiest, in any home.
    """
    scenes = scans if isinstance(scans, dict) else load_scenes(scans)
    lost_action: Counter[str] = Counter()
    lost_box: Counter[str] = Counter()
    start: dict[str, list[int]] = {}
    length: dict[str, list[int]] = {}
    exact: dict[int, list[int]] = {}
    moves: dict[str, list[int]] = {}
    dones = [0, 0]
    for r in results:
        scene = scenes[r.scene]
        for i, action in enumerate(r.actions):
            fatal = i == len(r.actions) - 1 and r.failure in ("target_lost", "collision", "done_too_far")
            if action == "done":
                dones[0] += 1
                dones[1] += fatal
            elif i < len(r.path) and (x := box_centre_x(scene, r.path[i], r.target)) is not None:
                cell = moves.setdefault(offset_bin(x), [0, 0])
                cell[0] += 1
                cell[1] += fatal
        cell = start.setdefault(_bin(box_centre_x(scene, r.start, r.target)), [0, 0])
        cell[0] += 1
        cell[1] += r.success
        label = next(f"{a}-{b}" if b < 10**9 else f"{a}+" for a, b in LENGTH_BINS if a <= max(r.optimal_length, 1) <= b)
        for cell in (length.setdefault(label, [0, 0]), exact.setdefault(max(r.optimal_length, 1), [0, 0])):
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
        "by_length": {str(k): exact[k] for k in sorted(exact)},
        "move_hazard": {k: moves[k] for k in sorted(moves)},
        "done_hazard": dones,
    }


def _lengths(by_length: dict[str, list[int]]) -> list[tuple[int, int, int]]:
    return [(int(k), n, s) for k, (n, s) in by_length.items() if n]


def decision_reliability(by_length: dict[str, list[int]]) -> float | None:
    """The per-decision reliability p that best explains SR by task length as SR(L) = p^L: each of a task's
    L decisions (the exact expert's count, `done` included) is survived with the same probability. The
    maximum-likelihood p over every task (`failure_geometry`'s `by_length`); None without tasks.

    Why this model: on every kept study the fitted p is nearly the same for short and long tasks, so one
    number says how far a policy is from a goal SR on a split's lengths (`reliability_needed`), and the
    train-to-test gap becomes the gap between two decision error rates."""
    cells = _lengths(by_length)
    if not cells:
        return None
    if all(s == n for _, n, s in cells):
        return 1.0
    if not any(s for _, _, s in cells):
        return 0.0

    def slope(p: float) -> float:  # d log-likelihood / dp, strictly decreasing in p
        return sum(L * (s / p - (n - s) * p ** (L - 1) / (1 - p**L)) for L, n, s in cells)

    lo, hi = 1e-9, 1 - 1e-12
    for _ in range(200):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if slope(mid) > 0 else (lo, mid)
    return (lo + hi) / 2


def reliability_needed(by_length: dict[str, list[int]], sr: float) -> float | None:
    """The per-decision reliability at which SR(L) = p^L averages to `sr` over these tasks' lengths: what a
    policy would need on this split, under `decision_reliability`'s model, to reach `sr`."""
    cells = _lengths(by_length)
    if not cells or not 0 < sr < 1:
        return None
    total = sum(n for _, n, _ in cells)
    lo, hi = 0.0, 1.0
    for _ in range(100):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if sum(n * mid**L for L, n, _ in cells) / total < sr else (lo, mid)
    return (lo + hi) / 2


OFFSET_BINS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5001)  # the box centre's distance from the image's centre line


OFFSET_LABELS = tuple(f"{lo:.1f}-{min(hi, 0.5):.1f}" for lo, hi in zip(OFFSET_BINS, OFFSET_BINS[1:], strict=False))


def offset_index(x: float) -> int:
    """The `OFFSET_BINS` bin of a box centre at `x` (a fraction of the image width); `OFFSET_LABELS` names it."""
    return max(i for i, lo in enumerate(OFFSET_BINS[:-1]) if abs(x - 0.5) >= lo)


def offset_bin(x: float) -> str:
    """The `OFFSET_LABELS` label ("0.3-0.4") of a box centre at `x`."""
    return OFFSET_LABELS[offset_index(x)]


def _policy_at(agent: object, scans: Iterable[str | Path], pick: Callable, seed: int) -> Iterator[tuple]:
    """(scene, task, start image, the policy's logits (7,), the exact expert's optimal actions (7,)) at the
    states `pick(env, rng)` names in each scan as (task, start image) pairs: the task's target, asked from
    that image. `agent` is a `LeRobotAgent` whose policy has `logits` (aod_bc)."""
    import numpy as np
    import torch

    from aod_lerobot.envs import AODEnv
    from aod_lerobot.expert.information import optimal_actions
    from aod_lerobot.expert.strategies import ExpertPlanner

    policy = agent.policy
    if not hasattr(policy, "logits"):
        raise TypeError(f"{agent.name}: the policy measures need a policy with logits (aod_bc)")
    rng = np.random.default_rng(seed)
    for scan in scans:
        env = AODEnv([scan], resolution=agent.resolution)
        env.reset(seed=seed)
        planner = ExpertPlanner(env.scene_tasks)
        optimal: dict[int, np.ndarray] = {}
        for task, start in pick(env, rng):
            obs, _ = env.reset(options={"scene": task.scene, "start": start, "target": task.target})
            agent.reset_task(env)
            with torch.inference_mode():
                logits = policy.logits(agent.batch(obs, env))[0]
            if env.target_id not in optimal:
                optimal[env.target_id] = optimal_actions(planner, env.target_id)
            yield env.scene, task, start, logits, optimal[env.target_id][env.scene.index[start]]


def action_probability_by_box(agent: object, scans: Iterable[str | Path], *, action: str = "forward", n_states: int = 300, seed: int = 0) -> dict:
    """How a policy's probability of `action` follows the target's box: at up to `n_states` task starts
    per scan (the target in view), by the box centre's horizontal distance from the image's centre
    line, the policy's mean probability of `action` beside the share of those states where the exact
    expert has it among its optimal moves. A policy that reads the box's geometry lowers `forward` as the
    box nears the edge, as the expert does, in a home it never saw as in its own."""
    import numpy as np
    import torch

    from aod_lerobot.avdb.scene import ACTIONS

    a = ACTIONS.index(action)

    def starts(env: object, rng: np.random.Generator) -> list:
        tasks = env.task_list
        return [(tasks[int(k)], tasks[int(k)].start) for k in rng.permutation(len(tasks))[:n_states]]

    sums = np.zeros((len(OFFSET_BINS) - 1, 3))  # states, policy probability, expert's share
    for scene, task, start, logits, optimal in _policy_at(agent, scans, starts, seed):
        x = box_centre_x(scene, start, task.target)
        if x is not None:
            sums[offset_index(x)] += (1, torch.softmax(logits, -1)[a].item(), optimal[a])
    return {label: {"states": int(n), "policy": float(s / n), "expert": float(e / n)} for label, (n, s, e) in zip(OFFSET_LABELS, sums, strict=True) if n}


def decision_accuracy(agent: object, scans: Iterable[str | Path], *, n_states: int = 400, seed: int = 0) -> dict:
    """A policy's per-decision accuracy against the exact expert, comparable with the information bound
    (`expert.information`): at up to `n_states` task starts per scan, the share where the policy's
    greedy action is among the expert's optimal moves ("move"), and at as many goal states (the target
    in view within the goal distance), the share where it is `done` ("done"). SR needs nearly every
    decision of a task right; this says how far from that each decision is."""
    import numpy as np

    from aod_lerobot.avdb.scene import ACTIONS

    done = ACTIONS.index("done")

    def starts_and_goals(env: object, rng: np.random.Generator) -> list:
        tasks = env.task_list
        names = env.scene.image_names
        goals = [(t, names[int(g)]) for t in tasks[:: max(1, len(tasks) // n_states)] for g in np.nonzero(env.scene_tasks.goals(t.target_id))[0][:1]]
        return [(tasks[int(k)], tasks[int(k)].start) for k in rng.permutation(len(tasks))[:n_states]] + goals[:n_states]

    hits = {"move": [0, 0], "done": [0, 0]}
    for _, task, start, logits, optimal in _policy_at(agent, scans, starts_and_goals, seed):
        a = int(logits.argmax())
        kind = "move" if start == task.start else "done"
        hits[kind][0] += 1
        hits[kind][1] += bool(optimal[a]) if kind == "move" else a == done
    return {k: {"states": n, "accuracy": h / n if n else float("nan")} for k, (n, h) in hits.items()}


def seed_agreement(outcomes: list[dict[str, str]]) -> dict:
    """How far training seeds fail on the same tasks. `outcomes`: per seed, per scan the tasks' outcomes in
    sequence order ("1" success; a kept evaluation's `sequence[scan]["success"]`), the same sequences for
    every seed. If the seeds' failures were one policy's (a bias every training shares: information the
    inputs lack, a state no home taught), a failed task would fail for every seed; if they were independent
    (each training's own wrong moves), a task would fail for all k seeds with probability p1 * ... * pk.
    Returns the share of tasks failed by exactly j seeds, that product, and the SR of a task-by-task
    majority of the seeds' outcomes: not a policy, an upper reference for what combining them could give."""
    if len(outcomes) < 2:
        raise ValueError("seed_agreement needs the outcomes of at least two seeds")
    scans = sorted(outcomes[0])
    for k, o in enumerate(outcomes[1:], 1):
        if sorted(o) != scans or any(len(o[s]) != len(outcomes[0][s]) for s in scans):
            raise ValueError(f"seed_agreement: outcome set {k} holds other scans or sequence lengths than set 0")
    rows = [tuple(o[s][i] == "1" for o in outcomes) for s in scans for i in range(len(outcomes[0][s]))]
    n, k = len(rows), len(outcomes)
    failed = Counter(sum(not x for x in r) for r in rows)
    p_fail = [sum(not r[i] for r in rows) / n for i in range(k)]
    return {
        "tasks": n,
        "seeds": k,
        "sr_per_seed": [1 - p for p in p_fail],
        "failed_by": {j: failed.get(j, 0) / n for j in range(k + 1)},
        "failed_by_all_if_independent": math.prod(p_fail),
        "failed_by_all_if_shared": min(p_fail),
        "majority_sr": sum(1 for r in rows if sum(r) * 2 > k) / n,
        "any_success": sum(1 for r in rows if any(r)) / n,
    }
