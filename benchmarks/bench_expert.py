"""Expert strategies side by side on the same scans, and the LeRobot export.

    .venv/bin/python benchmarks/bench_expert.py [--scenes runs/bench/scenes] [--paper-tasks 1500]

Generates the synthetic split under --scenes when it is not there yet. Quality: trajectories, APL,
mean states without the target in view, replay success in the STN (no collision, ends at a goal)
and strict success (also never losing the target). Speed: trajectories/s of each strategy on the
same tasks; the optimal set of the whole train split; export frames/s and size on disk.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from aod_lerobot.avdb import MOVES, find_scans, load_scene
from aod_lerobot.avdb.synth import make_split
from aod_lerobot.avdb.synth.generate import load_split
from aod_lerobot.avdb.tasks import SceneTasks
from aod_lerobot.datasets import export_dataset
from aod_lerobot.expert import STRATEGIES, generate, write_trajectories
from aod_lerobot.expert.generate import write_trajectory_meta


def replay(tasks: dict[str, SceneTasks], traj) -> tuple[bool, bool, int]:  # noqa: ANN001
    st = tasks[traj.scene]
    s = st.scene
    in_view = st.targets[traj.target_id].in_view
    u = s.index[traj.start]
    lost = 0
    for a in traj.actions[:-1]:
        v = s.pointers[u, MOVES.index(a)]
        if v < 0:
            return False, False, lost
        u = int(v)
        lost += int(not in_view[u])
    ok = bool(st.goals(traj.target_id)[u])
    return ok, ok and lost == 0, lost


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=Path, default=Path("runs/bench/scenes"))
    ap.add_argument("--paper-tasks", type=int, default=1500, help="tasks sampled for the side-by-side table")
    args = ap.parse_args()
    make_split("synthetic", args.scenes, progress=False)
    train = [args.scenes / n for n in load_split("synthetic")["train"]]
    tasks = {p.name: SceneTasks(load_scene(p)) for p in find_scans(train)}

    print(f"## side by side: the same {args.paper_tasks} sampled tasks of the synthetic train split ({len(train)} scans)")
    print("| strategy | trajectories | APL | mean states w/o target | replay success | strict success | trajectories/s |")
    print("|---|---|---|---|---|---|---|")
    rates = {}
    for strategy in STRATEGIES:
        r = generate(train, strategy, max_tasks=args.paper_tasks, seed=0, progress=False)
        res = [replay(tasks, t) for t in r.trajectories]
        rates[strategy] = len(r.trajectories) / r.strategy_seconds
        print(
            f"| {strategy} | {len(r.trajectories)}/{r.tasks} | {r.apl:.2f} | {np.mean([x[2] for x in res]):.3f} | "
            f"{np.mean([x[0] for x in res]):.3f} | {np.mean([x[1] for x in res]):.3f} | {rates[strategy]:.0f} |"
        )
    print(f"\noptimal / paper speed ratio: {rates['optimal'] / rates['paper']:.0f}x")

    t0 = time.perf_counter()
    full = generate(train, "optimal", progress=False)
    wall = time.perf_counter() - t0
    print(f"\n## optimal expert set of the whole train split\n{full.speed_line()}; wall time with scene loading {wall:.1f} s")
    print(f"tasks {full.tasks}, skipped {dict(full.skipped)}, APL {full.apl:.2f}, in view {100 * full.in_view_share:.1f}%")

    with tempfile.TemporaryDirectory() as tmp:
        traj = Path(tmp) / "optimal.jsonl"
        sample = generate(train, "optimal", max_tasks=500, seed=0, progress=False)
        write_trajectories(traj, sample.trajectories)
        write_trajectory_meta(traj, train, sample, 1.0)
        r = export_dataset(traj, "local/bench", Path(tmp) / "ds", resolution=(160, 90), progress=False)
        print(
            f"\n## export (160x90 images)\n{r['episodes']} episodes, {r['frames']} frames in {r['seconds']:.1f} s "
            f"({r['frames'] / r['seconds']:.0f} frames/s), {r['bytes'] / 1e6:.1f} MB on disk ({r['bytes'] / r['frames'] / 1e3:.1f} kB/frame)"
        )


if __name__ == "__main__":
    main()
