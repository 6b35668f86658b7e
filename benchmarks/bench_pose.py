"""The scan-frame pose as a policy input (issue 8): BC with and without it, side by side.

    .venv/bin/python benchmarks/bench_pose.py [--demo runs/demo] [--out runs/bench_pose] [--seeds 0 1 2]

The paper's inputs are the image, the target box and the feasible-action mask; `observation.state`
also carries the pose in each scan's own frame, which means nothing in a home the policy has not seen
(and in a known home whose scan has another frame). Trains `aod_bc` on the main job's dataset with
`use_pose` false (the default) and true, per seed, and evaluates both on KE and UE.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from common import demo_scans, evaluate, mean_std, train_lerobot

from aod_lerobot.demo import DemoConfig


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", type=Path, default=Path("runs/demo"))
    ap.add_argument("--out", type=Path, default=Path("runs/bench_pose"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--tasks-per-scene", type=int, default=50)
    args = ap.parse_args()
    ke, ue, _ = demo_scans(args.demo)
    ds = args.demo / "lerobot" / "aod_optimal_demo"
    steps = DemoConfig().train_steps
    results: dict = {}
    for use_pose in (False, True):
        runs = []
        for seed in args.seeds:
            r = train_lerobot("aod_bc", ds, "local/aod_optimal_demo", args.out / f"pose{int(use_pose)}_seed{seed}", steps, 64, seed,
                              [f"--policy.use_pose={str(use_pose).lower()}", "--policy.use_cmg_feature=false"])  # fmt: skip
            runs.append({p: evaluate(str(r["ckpt"]), s, args.tasks_per_scene) for p, s in (("ke", ke), ("ue", ue))})
        results[use_pose] = runs
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps({str(k): v for k, v in results.items()}, indent=2, default=str))
    print(f"| aod_bc inputs | KE SR | UE SR | KE failures | UE failures |\n|---|---|---|---|---|  ({len(args.seeds)} seeds, {steps} steps)")
    for use_pose, runs in results.items():
        label = "image + box + mask + pose" if use_pose else "image + box + mask (paper, default)"
        fails = [{k: sum(r[p]["failures"].get(k, 0) for r in runs) for k in ("done_too_far", "target_lost", "collision", "max_steps")} for p in ("ke", "ue")]
        print(f"| {label} | {mean_std([r['ke']['sr'] for r in runs])} | {mean_std([r['ue']['sr'] for r in runs])} | {fails[0]} | {fails[1]} |")


if __name__ == "__main__":
    main()
