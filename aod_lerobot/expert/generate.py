"""Running a strategy over scans: tasks, trajectories, skipped tasks by reason, and a summary."""

from __future__ import annotations

import json
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from aod_lerobot.avdb.scene import find_scans, load_scene
from aod_lerobot.avdb.synth.generate import LAYOUT_FILE
from aod_lerobot.avdb.tasks import DEFAULT_GOAL_DISTANCE, SceneTasks, Task
from aod_lerobot.errors import AODInputError, UnknownNameError
from aod_lerobot.expert.sample import stratified_sample
from aod_lerobot.expert.strategies import STRATEGIES, ExpertPlanner, StrategyFailed
from aod_lerobot.expert.trajectory import Trajectory, trajectory_meta_path


@dataclass
class ExpertReport:
    strategy: str
    tasks: int = 0
    trajectories: list[Trajectory] = field(default_factory=list)
    skipped: Counter = field(default_factory=Counter)
    strategy_seconds: float = 0.0
    load_seconds: float = 0.0
    in_view_states: int = 0
    states: int = 0

    @property
    def apl(self) -> float:
        return float(np.mean([len(t) for t in self.trajectories])) if self.trajectories else float("nan")

    @property
    def in_view_share(self) -> float:
        return self.in_view_states / self.states if self.states else float("nan")

    def speed_line(self) -> str:
        n = len(self.trajectories)
        rate = n / self.strategy_seconds if self.strategy_seconds > 0 else float("inf")
        return f"strategy {self.strategy}: {n} trajectories in {self.strategy_seconds:.2f} s ({rate:.0f} trajectories/s)"

    def summary(self) -> dict:
        return {
            "strategy": self.strategy, "tasks": self.tasks, "trajectories": len(self.trajectories),
            "skipped": dict(self.skipped), "apl": round(self.apl, 3), "in_view_share": round(self.in_view_share, 4),
            "strategy_seconds": round(self.strategy_seconds, 3), "load_seconds": round(self.load_seconds, 3),
        }  # fmt: skip


def _select(all_tasks: list[Task], max_tasks: int | None, seed: int) -> list[Task]:
    return stratified_sample(all_tasks, max_tasks, lambda t: t.scene, seed=seed)


def generate(
    scene_dirs: list[str | Path], strategy: str, *, max_tasks: int | None = None, targets: list[str] | None = None,
    goal_distance: float = DEFAULT_GOAL_DISTANCE, seed: int = 0, progress: bool = True,
) -> ExpertReport:  # fmt: skip
    """Plan every task (or a seeded sample of `max_tasks`) of the scans with one strategy."""
    if strategy not in STRATEGIES:
        raise AODInputError(f"unknown strategy {strategy!r}; choose one of {', '.join(STRATEGIES)}")
    report = ExpertReport(strategy)
    planners: dict[str, ExpertPlanner] = {}
    all_tasks: list[Task] = []
    t0 = time.perf_counter()
    for scan in find_scans(scene_dirs):
        st = SceneTasks(load_scene(scan), goal_distance)
        planners[st.scene.name] = ExpertPlanner(st)
        if targets is None:
            wanted = list(st.targets)
        else:
            unknown = [n for n in targets if n not in st.scene.instance_map or n == "background"]
            if unknown:
                valid = sorted(n for n in st.scene.instance_map if n != "background")
                raise UnknownNameError(f"unknown target name(s) {', '.join(map(repr, unknown))}; valid names: {', '.join(valid)}")
            present = {t.name: iid for iid, t in st.targets.items()}
            report.skipped["target_not_in_scan"] += sum(n not in present for n in targets)
            wanted = [present[n] for n in targets if n in present]
        for iid in wanted:
            cand = st.candidates(iid)
            if not st.goals(iid).any() or not cand["task"].any():
                # The scan has no goal this target can be walked to: count it, don't fail.
                report.skipped["target_without_reachable_goal"] += 1
            report.skipped["start_is_goal"] += int(cand["start_is_goal"].sum())
            report.skipped["no_reachable_goal"] += int(cand["no_reachable_goal"].sum())
        all_tasks += [t for iid in wanted for t in st.tasks(iid)]
    report.load_seconds = time.perf_counter() - t0
    chosen = _select(all_tasks, max_tasks, seed)
    report.tasks = len(chosen)
    for task in tqdm(chosen, desc=f"expert {strategy}", unit="task", disable=not progress):
        planner = planners[task.scene]
        start = planner.scene.index[task.start]
        t1 = time.perf_counter()
        try:
            path = getattr(planner, strategy)(start, task.target_id)
        except StrategyFailed:
            report.skipped["strategy_failed"] += 1
            continue
        finally:
            report.strategy_seconds += time.perf_counter() - t1
        traj = Trajectory.from_path(planner.scene, task.target, task.target_id, path)
        report.trajectories.append(traj)
        in_view = planner.tasks.targets[task.target_id].in_view
        report.in_view_states += int(in_view[path].sum())
        report.states += len(path)
    report.skipped = Counter({k: v for k, v in report.skipped.items() if v})
    return report


def write_trajectory_meta(traj_file: str | Path, scene_dirs: list[str | Path], report: ExpertReport, goal_distance: float) -> Path:
    """Sidecar `FILE.jsonl.meta.json`: where the scans are and how the trajectories were made, for the
    dataset card (the trajectory lines themselves keep the issue's fixed schema)."""
    scans = find_scans(scene_dirs)
    generator = seed = None
    for scan in scans:
        if (scan / LAYOUT_FILE).is_file():
            m = json.loads((scan / LAYOUT_FILE).read_text())
            generator, seed = m.get("generator"), m.get("seed")
            break
    meta = {
        "scene_dirs": [str(Path(p).resolve()) for p in scans], "strategy": report.strategy, "goal_distance": goal_distance,
        "generator": generator, "generator_seed": seed, "summary": report.summary(),
    }  # fmt: skip
    path = trajectory_meta_path(traj_file)
    path.write_text(json.dumps(meta, indent=2))
    return path
