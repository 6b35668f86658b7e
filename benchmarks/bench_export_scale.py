"""Expert data at the paper's scale (issue 11): every task of the AVDB-sized split's 10 train scans,
planned by the exact expert and written as one LeRobot dataset by the fast writer; lerobot's own
writer side by side on the first trajectories; the result read back by stock LeRobotDataset.

    .venv/bin/python benchmarks/bench_export_scale.py [--scenes runs/avdb_sized/scenes] [--out runs/bench_export_scale] [--side-by-side 300]

The scans are made first when missing (`aod scenes make --split avdb_sized --out SCENES`, about 8 minutes).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from aod_lerobot.avdb.synth import make_split
from aod_lerobot.datasets import export_dataset
from aod_lerobot.expert import generate, write_trajectories
from aod_lerobot.expert.generate import write_trajectory_meta


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=Path, default=Path("runs/avdb_sized/scenes"))
    ap.add_argument("--out", type=Path, default=Path("runs/bench_export_scale"))
    ap.add_argument("--side-by-side", type=int, default=300, help="trajectories both writers export")
    ap.add_argument("--resolution", default="80x45")
    args = ap.parse_args()
    res = tuple(int(v) for v in args.resolution.split("x"))
    train = make_split("avdb_sized", args.scenes, progress=False)["train"]
    t0 = time.perf_counter()
    report = generate(train, "optimal", progress=False)
    plan_s = time.perf_counter() - t0
    traj = args.out / "optimal_train.jsonl"
    write_trajectories(traj, report.trajectories)
    write_trajectory_meta(traj, train, report, 1.0)
    head = args.out / "head.jsonl"
    write_trajectories(head, report.trajectories[: args.side_by_side])
    write_trajectory_meta(head, train, report, 1.0)
    print(f"## Paper-scale expert data: {len(train)} train scans, {report.tasks} tasks, {len(report.trajectories)} trajectories "
          f"(APL {report.summary()['apl']}), planned in {plan_s:.1f} s\n")  # fmt: skip
    print("| export | trajectories | frames | seconds | frames/s |\n|---|---|---|---|---|")
    for writer in ("lerobot", "fast"):
        r = export_dataset(head, f"local/head_{writer}", args.out / f"head_{writer}", resolution=res, overwrite=True, writer=writer, progress=False)
        rate = r["frames"] / r["seconds"]
        print(f"| {writer} writer, first {args.side_by_side} | {r['episodes']} | {r['frames']} | {r['seconds']:.1f} | {rate:.0f} |", flush=True)
    r = export_dataset(traj, "local/avdb_sized_optimal", args.out / "all", resolution=res, overwrite=True, progress=False)
    print(f"| fast writer, every task | {r['episodes']} | {r['frames']} | {r['seconds']:.1f} | {r['frames'] / r['seconds']:.0f} |")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/avdb_sized_optimal", root=args.out / "all")
    item = ds[len(ds) - 1]
    print(f"\nstock LeRobotDataset reads it: {ds.num_episodes} episodes, {ds.num_frames} frames, last frame's keys {sorted(item)[:4]}...; "
          f"{r['bytes'] / 1e6:.0f} MB on disk at {res[0]}x{res[1]}")  # fmt: skip


if __name__ == "__main__":
    main()
