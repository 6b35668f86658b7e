"""The main job's BC and GAIL-AOD on every task of its test scans, with a task seed the main job does not
use (issue 28's check that GAIL-AOD is above its BC beyond the main job's 50 tasks per scan).

    .venv/bin/python benchmarks/bench_main_job_every_task.py [--demo runs/main2] [--seed 1] [--out docs/gail_bc_level/main_job_every_task_seed1.json]

The BC runs batched, GAIL-AOD (it reads the CMG feature) in the long-term harness with its memory
decisions off; the same task sequences for both.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from common import demo_scans, keep_json

from aod_lerobot.eval import run_long_term
from aod_lerobot.eval.agents import make_eval_agent
from aod_lerobot.eval.batched import can_batch, run_batched


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demo", type=Path, default=Path("runs/main2"))
    ap.add_argument("--seed", type=int, default=1, help="the task seed (the main job's own evaluation uses 0)")
    ap.add_argument("--out", type=Path, default=Path("docs/gail_bc_level/main_job_every_task_seed1.json"))
    args = ap.parse_args()
    ke, ue, _ = demo_scans(args.demo)
    out = {}
    for name, run_dir in (("BC", "bc"), ("GAIL-AOD", "gail")):
        spec = str(args.demo / run_dir / "checkpoints" / "last" / "pretrained_model")
        for part, scans in (("ke", ke), ("ue", ue)):
            agent, res = make_eval_agent(spec, args.seed)
            t0 = time.perf_counter()
            run = run_batched if can_batch(agent) else run_long_term
            s, _ = run(agent, scans, tasks_per_scene="all", seed=args.seed, resolution=res, progress=False)
            out[f"{name}/{part}"] = {k: s[k] for k in ("sr", "spl", "apl", "tasks", "failures")} | {"eval_s": time.perf_counter() - t0}
            print(f"{name} {part}: SR {s['sr']:.3f} on {s['tasks']} tasks ({time.perf_counter() - t0:.0f} s)", flush=True)
    keep_json(args.out, out)
    for part in ("ke", "ue"):
        print(f"{part}: GAIL-AOD − BC = {out[f'GAIL-AOD/{part}']['sr'] - out[f'BC/{part}']['sr']:+.3f}")


if __name__ == "__main__":
    main()
