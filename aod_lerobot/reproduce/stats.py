"""What the report measures besides the harness's metrics: a split's statistics (Table I's figures at
AVDB's scale), and where a policy first leaves an optimal path on the tasks it failed."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from aod_lerobot.avdb.scene import Scene, load_scene
from aod_lerobot.avdb.tasks import SceneTasks
from aod_lerobot.eval.harness import PL_BINS
from aod_lerobot.expert.strategies import ExpertPlanner
from aod_lerobot.expert.trajectory import action_between


def _bins(lengths: list[int]) -> dict[str, int]:
    return {f"{a}-{b}" if b < 10**9 else f"{a}+": sum(a <= n <= b for n in lengths) for a, b in PL_BINS}


def split_statistics(parts: dict[str, list[Path]], pictures: Path | None = None) -> dict:
    """Per part and scan: images, positions, targets, tasks, the exact expert's APL and its histogram;
    with `pictures`, each scan's top-down map is drawn there."""
    from aod_lerobot.avdb.viz import draw_map
    from aod_lerobot.expert import generate

    out: dict[str, dict] = {}
    for part, scans in parts.items():
        rows, lengths = [], []
        for scan in scans:
            scene = load_scene(scan)
            report = generate([scan], "optimal", progress=False)
            ls = [len(t) for t in report.trajectories]
            lengths += ls
            rows.append({"scan": scene.name, "images": len(scene), "positions": scene.summary()["positions"], "rotations": scene.n_rotations,
                         "targets": len({t.target for t in report.trajectories}), "tasks": len(ls),
                         "optimal_apl": float(np.mean(ls)) if ls else 0.0})  # fmt: skip
            if pictures is not None:
                draw_map(scene, pictures / f"{scene.name}_map.png")
        out[part] = {"scans": rows, "images": sum(r["images"] for r in rows), "tasks": len(lengths),
                     "optimal_apl": float(np.mean(lengths)) if lengths else 0.0, "optimal_length_bins": _bins(lengths)}  # fmt: skip
    return out


def first_divergences(results: list, scans: list[Path], scenes: dict[str, Scene] | None = None) -> dict:
    """On the failed tasks: the first decision that is not on an optimal path (a move that does not lower
    the exact expert's cost to go, a `done` away from a goal, or a collision), which branch of Algorithm 1
    took it, and what was taken against what the expert would take. `scenes`: the scans already loaded, by
    scene name."""
    failed = [r for r in results if not r.success]
    if not failed:
        return {"failed": 0}
    by_scan = {Path(s).name: Path(s) for s in scans}
    planners: dict[str, tuple] = {}
    steps, branches, pairs = [], Counter(), Counter()
    for r in failed:
        if r.scene not in planners:
            scene = scenes[r.scene] if scenes and r.scene in scenes else load_scene(by_scan[r.scene])
            tasks = SceneTasks(scene)
            planners[r.scene] = (scene, tasks, ExpertPlanner(tasks))
        scene, tasks, planner = planners[r.scene]
        target = tasks.target(r.target).instance_id
        cost, nxt = planner.optimal_tables(target)
        in_view = tasks.targets[target].in_view
        goals = tasks.goals(target)
        for i, action in enumerate(r.actions):
            cur = scene.index[r.path[i]]
            if action == "done":
                ok = bool(goals[cur])
            else:
                new = scene.index[r.path[i + 1]]
                enter = 1.0 if in_view[new] else len(scene) + 2.0
                ok = new != cur and np.isfinite(cost[new]) and np.isclose(cost[new] + enter, cost[cur])
            if not ok:
                expert = "done" if nxt[cur] < 0 else action_between(scene, cur, int(nxt[cur]))
                steps.append(i)
                branches[r.branches[i] if i < len(r.branches) else "policy"] += 1
                pairs[f"{action} instead of {expert}"] += 1
                break
    return {"failed": len(failed), "diverged": len(steps), "median_step": float(np.median(steps)) if steps else float("nan"),
            "branch": dict(branches), "top": pairs.most_common(3)}  # fmt: skip
