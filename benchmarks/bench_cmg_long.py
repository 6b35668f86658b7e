"""Memory over long task sequences: BC vs BC + CMG decision, 300 tasks per test scan.

    .venv/bin/python benchmarks/bench_cmg_long.py [--demo runs/demo] [--tasks-per-scene 300]

Uses the main job's scans and BC checkpoint. Prints SR, APL, ADT, memory share and the memory hit
rate per quarter of the sequence; writes results and the hit-rate plot under DEMO/cmg_bench/.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from aod_lerobot.avdb.synth.generate import load_split
from aod_lerobot.cmg import CMGAgent
from aod_lerobot.eval import make_agent, run_long_term, write_results


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", type=Path, default=Path("runs/demo"))
    ap.add_argument("--tasks-per-scene", type=int, default=300)
    args = ap.parse_args()
    split = load_split("synthetic")
    bc = str(args.demo / "bc" / "checkpoints" / "last" / "pretrained_model")
    n = args.tasks_per_scene
    q = max(1, n // 4)
    print("| method | split | SR | APL | ADT (s) | memory share | memory hit rate per quarter |\n|---|---|---|---|---|---|---|")
    for part, key in (("KE", "ke_test"), ("UE", "ue_test")):
        scans = [args.demo / "scenes" / s for s in split[key]]
        for label, wrap in (("BC", False), ("BC + CMG decision", True)):
            agent = make_agent(bc)
            res = agent.resolution
            if wrap:
                agent = CMGAgent(agent)
            s, r = run_long_term(agent, scans, tasks_per_scene=n, seed=0, resolution=res, progress=False)
            h = s["memory_hit_rate_by_task_index"]
            quarters = [round(sum(h[i : i + q]) / len(h[i : i + q]), 3) for i in range(0, len(h), q)]
            print(f"| {label} | {part} | {s['sr']:.3f} | {s['apl']:.3f} | {s['adt']:.5f} | {s['memory_share']:.3f} | {quarters} |")
            if wrap:
                write_results(args.demo / "cmg_bench" / f"longterm_{part.lower()}", s, r)


if __name__ == "__main__":
    main()
