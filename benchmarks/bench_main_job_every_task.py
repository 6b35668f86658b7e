"""The main job's BC, GAIL-AOD and Ours (GAIL-AOD + CMG) on every task of its test scans, with a task seed
the main job does not use (issue 28's check that GAIL-AOD is above its BC, and Ours above GAIL-AOD, beyond
the main job's 50 tasks per scan).

    .venv/bin/python benchmarks/bench_main_job_every_task.py [--demo runs/main2] [--seed 1] [--rows BC GAIL-AOD Ours 'Ours + loops'] \
        [--out docs/gail_bc_level/main_job_every_task_seed1.json]

The BC runs batched, GAIL-AOD (it reads the CMG feature) in the long-term harness with its memory
decisions off, Ours with them on (Algorithm 1), and Ours + loops with the CMG's in-task loop vetoes too; the same
task sequences for all. Rows already in `--out`
and not named by `--rows` are kept.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from common import demo_scans, keep_json

from aod_lerobot.eval import run_long_term
from aod_lerobot.eval.agents import make_eval_agent
from aod_lerobot.eval.batched import can_batch, run_batched

# row -> (the main job's run, memory decisions, in-task loop vetoes)
ROWS = {"BC": ("bc", False, False), "GAIL-AOD": ("gail", False, False), "Ours": ("gail", True, False), "Ours + loops": ("gail", True, True)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demo", type=Path, default=Path("runs/main2"))
    ap.add_argument("--seed", type=int, default=1, help="the task seed (the main job's own evaluation uses 0)")
    ap.add_argument("--rows", nargs="+", default=list(ROWS), choices=list(ROWS))
    ap.add_argument("--out", type=Path, default=Path("docs/gail_bc_level/main_job_every_task_seed1.json"))
    args = ap.parse_args()
    ke, ue, _ = demo_scans(args.demo)
    out = json.loads(args.out.read_text()) if args.out.is_file() else {}
    for name in args.rows:
        run_dir, memory, loops = ROWS[name]
        spec = str(args.demo / run_dir / "checkpoints" / "last" / "pretrained_model")
        for part, scans in (("ke", ke), ("ue", ue)):
            agent, res = make_eval_agent(spec, args.seed, memory=memory, task_loops=loops)
            t0 = time.perf_counter()
            run = run_batched if can_batch(agent) else run_long_term
            s, _ = run(agent, scans, tasks_per_scene="all", seed=args.seed, resolution=res, progress=False)
            out[f"{name}/{part}"] = {k: s[k] for k in ("sr", "spl", "apl", "tasks", "failures")} | {"eval_s": time.perf_counter() - t0}
            print(f"{name} {part}: SR {s['sr']:.3f} on {s['tasks']} tasks ({time.perf_counter() - t0:.0f} s)", flush=True)
    keep_json(args.out, out)
    for part in ("ke", "ue"):
        for a, b in (("GAIL-AOD", "BC"), ("Ours", "GAIL-AOD"), ("Ours + loops", "GAIL-AOD")):
            if f"{a}/{part}" in out and f"{b}/{part}" in out:
                print(f"{part}: {a} − {b} = {out[f'{a}/{part}']['sr'] - out[f'{b}/{part}']['sr']:+.3f}")


if __name__ == "__main__":
    main()
