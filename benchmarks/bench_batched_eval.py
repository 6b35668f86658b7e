"""Every-task evaluation of a policy without memory: the long-term harness (one task, one decision at a
time through `AODEnv`) against `eval.batched` (many tasks a step on the scans' lookup tables, the
policy's encoder once per image), on every task of the main job's KE and UE test scans, side by side.

    .venv/bin/python benchmarks/bench_batched_eval.py [--demo runs/main1] [--policy PATH] [--batch-size 256]

Each path runs twice: cold (the scans decoded and their tasks built inside the call, as one `aod eval`
does) and warm (scans already loaded, as when several rows are evaluated on the same scans). Checks that
both give the same outcome for every task, and prints the wall times and their ratios.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from common import demo_scans

from aod_lerobot.eval import run_long_term
from aod_lerobot.eval.agents import make_agent
from aod_lerobot.eval.batched import run_batched


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", type=Path, default=Path("runs/main1"))
    ap.add_argument("--policy", default=None, help="a saved policy (default: the main job's BC)")
    ap.add_argument("--batch-size", type=int, default=256)
    args = ap.parse_args()
    ke, ue, _ = demo_scans(args.demo)
    scans = ke + ue
    agent = make_agent(args.policy or str(args.demo / "bc" / "checkpoints" / "last" / "pretrained_model"))
    res = agent.resolution
    times, outcomes = {}, {}
    envs, loaded = {}, {}
    for label, run in (
        ("harness", lambda: run_long_term(agent, scans, tasks_per_scene="all", seed=0, resolution=res, progress=False, envs=envs)),
        ("batched", lambda: run_batched(agent, scans, tasks_per_scene="all", seed=0, resolution=res, progress=False, batch_size=args.batch_size,
                                        loaded=loaded)),
    ):  # fmt: skip
        for phase in ("cold", "warm"):
            t0 = time.perf_counter()
            summary, results = run()
            times[label, phase] = time.perf_counter() - t0
            outcomes[label] = [(r.scene, r.index, r.success, r.failure, r.path) for r in results]
            print(f"{label} {phase}: {summary['tasks']} tasks, SR {summary['sr']:.3f}, {times[label, phase]:.1f} s", flush=True)
    same = sum(a == b for a, b in zip(outcomes["harness"], outcomes["batched"], strict=True))
    print(f"\nsame outcome and path: {same} / {len(outcomes['harness'])} tasks")
    print("| phase | harness s | batched s | harness / batched |\n|---|---|---|---|")
    for phase in ("cold", "warm"):
        h, b = times["harness", phase], times["batched", phase]
        print(f"| {phase} | {h:.1f} | {b:.1f} | {h / b:.1f}× |")


if __name__ == "__main__":
    main()
