"""Every task of a scan at once, for policies without the CMG: the long-term harness's task sequences,
SR / SPL / APL / failure reasons and per-task results, many tasks a step on the scan's lookup tables.

Without a memory across tasks the order of a sequence changes nothing, so the tasks of a chunk
(`batch_size`) start together and step together: one policy forward for every robot still going (the
policy's own preprocessor on a stacked batch of the same observations `AODEnv` gives), then one
table lookup per robot (`envs.batched.ScanTables`, built by the same code as `AODEnv`, with its rules:
collision, the target lost, done, max steps). The policy's image encoder runs once per image a robot
stands at (`LeRobotAgent.encode_images`, the first time one does), not once per decision, and not on the
images of the scan no task of the sample reaches. A finished robot leaves the batch; a policy that keeps a
state per batch row (GAIL-AOD's LSTM, `aod_bc` with history) is told which rows stay
(`keep_rows`), and one that cannot be told runs every row of its chunk to the end.

Decision time is the forward's wall time shared among the robots it decided for: not the paper's
ADT of one decision (the long-term harness measures that), so the summary reports it as `adt_batched`
and leaves `adt` out.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from aod_lerobot.avdb.scene import ACTIONS, DONE
from aod_lerobot.envs.aod_env import LoadedScan
from aod_lerobot.envs.batched import ScanTables, scan_tables
from aod_lerobot.errors import AODInputError
from aod_lerobot.eval.agents import ExpertAgent, LeRobotAgent
from aod_lerobot.eval.harness import TaskResult, metrics, sampling_seeded, sequence_order
from aod_lerobot.expert.strategies import ExpertPlanner

# (tables, target rows, images) -> (B, actions) bool: the actions each robot may not take where it stands. One
# that reads the exact expert's tables says so (`reads_expert = True`).
Veto = Callable[[ScanTables, np.ndarray, np.ndarray], np.ndarray]


def losing_moves(tables: ScanTables, target: np.ndarray, image: np.ndarray) -> np.ndarray:
    """The moves that collide or lose the target at once: the veto of a perfect one-step judge of a move's
    outcome (what the move-outcome head learns to predict), read from the scan's tables."""
    nxt = tables.next_image[image]  # (B, moves)
    kept = tables.in_view[target[:, None], np.maximum(nxt, 0)] & (nxt >= 0)
    return np.concatenate([~kept, np.zeros((len(image), 1), dtype=bool)], axis=1)


def infeasible_moves(tables: ScanTables, target: np.ndarray, image: np.ndarray) -> np.ndarray:
    """The moves the feasible-move mask (an input of every policy) rules out: what a policy that never collides
    would leave, the reference of a veto that also vetoes them (`LeRobotAgent.view_veto`)."""
    return np.concatenate([tables.next_image[image] < 0, np.zeros((len(image), 1), dtype=bool)], axis=1)


def dooming_moves(tables: ScanTables, target: np.ndarray, image: np.ndarray) -> np.ndarray:
    """`losing_moves` and the moves into a state from which no path reaches a goal with the target in view
    throughout (the exact expert's table): the veto of a perfect judge of whether a move can still end well."""
    nxt = np.maximum(tables.next_image[image], 0)
    ahead = tables.expert_action[target[:, None], nxt]
    doomed = (ahead < 0) | tables.expert_loses_view[target[:, None], nxt]
    out = losing_moves(tables, target, image)
    out[:, : nxt.shape[1]] |= doomed
    return out


dooming_moves.reads_expert = True  # the tables' exact-expert columns, built only for a veto that reads them


def can_batch(agent: object) -> bool:
    """Whether `run_batched` runs this agent: a saved lerobot policy without the CMG feature, or the expert."""
    return isinstance(agent, ExpertAgent) or (isinstance(agent, LeRobotAgent) and not agent.uses_cmg_feature)


def run_batched(
    agent: LeRobotAgent | ExpertAgent, scan_paths: list[Path], *, tasks_per_scene: int | str = 50, seed: int = 0, resolution: tuple[int, int] = (160, 90),
    max_steps: int = 100, goal_distance: float = 1.0, batch_size: int = 256, progress: bool = True, image_features: dict[str, np.ndarray] | None = None,
    loaded: dict[str, LoadedScan] | None = None, veto: Veto | None = None,
) -> tuple[dict, list[TaskResult]]:  # fmt: skip
    """`run_long_term`'s summary and results for an agent without memory, many tasks at a time. `loaded`:
    a cache of decoded scans kept by the caller across calls (several rows on the same scans). `veto`: the
    actions each robot may not take at each decision (`losing_moves`, `dooming_moves`: bounds of what a
    perfect judge of a move's outcome would give the policy), the policy taking its best other."""
    if not can_batch(agent):
        raise AODInputError(f"{getattr(agent, 'name', agent)}: batched evaluation runs a saved lerobot policy that reads no CMG feature, or the expert; "
                            "run the long-term harness for the others")  # fmt: skip
    results: list[TaskResult] = []
    per_scan = {}
    bar = tqdm(total=None, desc=f"eval (batched) {agent.name}", unit="task", disable=not progress)
    for scan in sampling_seeded(scan_paths, seed):
        key = f"{Path(scan).resolve()}|{tuple(resolution)}|{goal_distance}"
        loaded_scan = loaded.get(key) if loaded is not None else None
        if loaded_scan is None:
            loaded_scan = LoadedScan(Path(scan), tuple(resolution), goal_distance, True)
            if loaded is not None:
                loaded[key] = loaded_scan
        scene = loaded_scan.scene
        order = sequence_order(len(loaded_scan.task_list), scene.name, tasks_per_scene, seed)
        tasks = [loaded_scan.task_list[i] for i in order]
        expert = isinstance(agent, ExpertAgent)
        tables = scan_tables(scene, loaded_scan.tasks, pixels=None if expert else loaded_scan.pixels, oracle=expert or getattr(veto, "reads_expert", False))
        if image_features is not None:
            features = np.asarray(image_features[scene.name], dtype=np.float32)
        else:
            features = None if expert or not tasks else EncodedOnVisit.of(agent, loaded_scan.pixels, tasks[0].target)
        planner = ExpertPlanner(loaded_scan.tasks)
        row_of = {int(t): k for k, t in enumerate(tables.targets)}
        scan_results = []
        for start in range(0, len(tasks), batch_size):
            chunk = tasks[start : start + batch_size]
            image = np.array([scene.index[t.start] for t in chunk], dtype=np.int64)
            target = np.array([row_of[t.target_id] for t in chunk], dtype=np.int64)
            steps, dt = _run_chunk(agent, tables, features, image, target, [t.target for t in chunk], max_steps, veto)
            for j, task in enumerate(chunk):
                path, actions, failure = steps[j]
                success = failure == ""
                optimal = len(planner.optimal(scene.index[task.start], task.target_id))
                scan_results.append(TaskResult(task.scene, start + j, task.start, task.target, success, failure, len(actions), float(dt[j]),
                                               path, ["policy"] * len(actions), optimal, [-1] * len(actions), actions))  # fmt: skip
            bar.update(len(chunk))
            bar.set_postfix(sr=f"{np.mean([r.success for r in results + scan_results]):.2f}")
        per_scan[scene.name] = _summary_of(scan_results)
        results += scan_results
    bar.close()
    summary = {"policy": agent.name, **_summary_of(results), "per_scan": per_scan, "tasks_per_scene": tasks_per_scene, "seed": seed,
               "scans": {Path(p).name: str(p) for p in scan_paths}, "evaluation": "batched",
               **({"veto": getattr(veto, "__name__", str(veto))} if veto is not None else {})}  # fmt: skip
    return summary, results


class EncodedOnVisit:
    """A policy's encoder output for each image of a scan, computed the first time a robot stands there, in
    one batch for every image a step reaches first. An evaluation of every task visits most images of the
    scan; one of a few tasks, a few of them, and encoding the whole scan would be most of its time."""

    def __init__(self, agent: LeRobotAgent, pixels: np.ndarray, task: str, first: np.ndarray) -> None:
        self.agent, self.pixels, self.task = agent, pixels, task
        self.table = np.zeros((len(pixels), first.shape[1]), np.float32)
        self.known = np.zeros(len(pixels), dtype=bool)

    @classmethod
    def of(cls, agent: LeRobotAgent, pixels: np.ndarray, task: str) -> EncodedOnVisit | None:
        """None for a policy without an encoder of its own (it reads the pixels as they are)."""
        first = agent.encode_images(pixels[:1], task)
        if first is None:
            return None
        table = cls(agent, pixels, task, first)
        table.table[0], table.known[0] = first[0], True
        return table

    def __getitem__(self, images: np.ndarray) -> np.ndarray:
        new = np.unique(images[~self.known[images]])
        if len(new):
            self.table[new] = self.agent.encode_images(self.pixels[new], self.task)
            self.known[new] = True
        return self.table[images]


def _summary_of(results: list[TaskResult]) -> dict:
    m = metrics(results)
    m["adt_batched"] = m.pop("adt")
    return m


def _run_chunk(
    agent: LeRobotAgent | ExpertAgent, tables: object, features: np.ndarray | EncodedOnVisit | None, image: np.ndarray, target: np.ndarray,
    task_names: list[str], max_steps: int, veto: Veto | None = None,
) -> tuple[list[tuple[list[str], list[str], str]], np.ndarray]:  # fmt: skip
    """Every task of a chunk to its end: per task (the images visited, the actions, the failure or "") and
    its share of the decision time."""
    n = len(image)
    names = tables.scene.image_names
    paths = [[names[i]] for i in image]
    actions: list[list[str]] = [[] for _ in range(n)]
    failure = [""] * n
    dt = np.zeros(n)
    active = np.ones(n, dtype=bool)
    policy = getattr(agent, "policy", None)
    compact = policy is None or hasattr(policy, "keep_rows")  # else every row of the chunk runs to the end
    if policy is not None:
        policy.reset()
    rows = np.arange(n)  # the rows the policy decided for last, in its batch order
    while active.any():
        ask = np.nonzero(active)[0] if compact else np.arange(n)
        if policy is not None and compact and len(ask) < len(rows):
            import torch

            policy.keep_rows(torch.as_tensor(np.searchsorted(rows, ask)))
        rows = ask
        t0 = time.perf_counter()
        if policy is None:
            a = tables.expert_action[target[ask], image[ask]]
        else:
            pixels = tables.pixels[image[ask]]
            state = tables.state[target[ask], image[ask]]
            view = None if features is None else features[image[ask]]
            vetoed = None if veto is None else veto(tables, target[ask], image[ask])
            if (own := agent.view_vetoes(state, tables.scene, image[ask])) is not None:
                vetoed = own if vetoed is None else vetoed | own
            a = agent.act_batch(pixels, state, [task_names[i] for i in ask], view, vetoed)
        live = active[ask]
        dt[ask[live]] += (time.perf_counter() - t0) / max(1, int(live.sum()))
        for i, act in zip(ask[live].tolist(), np.asarray(a)[live].tolist(), strict=True):
            failure[i], done = _step(tables, image, target, i, int(act), len(actions[i]) + 1, max_steps)
            actions[i].append(ACTIONS[int(act)])
            paths[i].append(names[image[i]])
            if done:
                active[i] = False
    return [(paths[i], actions[i], failure[i]) for i in range(n)], dt


def _step(tables: object, image: np.ndarray, target: np.ndarray, i: int, a: int, steps: int, max_steps: int) -> tuple[str, bool]:
    """AODEnv.step's rules on the tables for robot `i` (its image moved in place): (failure or "", finished)."""
    t, cur = target[i], image[i]
    if a == DONE:
        if tables.goal[t, cur]:
            return "", True
        return ("done_too_far" if tables.in_view[t, cur] else "done_without_target"), True
    nxt = tables.next_image[cur, a]
    if nxt < 0:
        return "collision", True
    image[i] = nxt
    if not tables.in_view[t, nxt]:
        return "target_lost", True
    if steps >= max_steps:
        return "max_steps", True
    return "", False
