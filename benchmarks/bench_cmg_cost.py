"""What the CMG costs per decision (issue 8): Algorithm 1's plan (when it searches), the remembered-action
lookup and the GFE, against the policy's own forward, timed inside one long-term task sequence.

    .venv/bin/python benchmarks/bench_cmg_cost.py --policy PATH --scans DIR [DIR ...] [--tasks-per-scene 200]

Any policy checkpoint works (the CMG wraps it; a policy that reads `observation.cmg` also pays the GFE), e.g. a
kept reproduction's BC-G: `runs/reproduce/quick/seed0/bcg/checkpoints/last/pretrained_model` on
`runs/reproduce/quick/scenes/Home_002_1`. What the CMG adds to SR (Tables III, VI, VII, Fig. 10) is the
reproduction's (`aod reproduce --profile quick`, docs/reproduction/quick/REPORT.md), not this script's.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from aod_lerobot.cmg import CMGAgent
from aod_lerobot.eval import make_agent, run_long_term


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", required=True)
    ap.add_argument("--scans", type=Path, nargs="+", required=True)
    ap.add_argument("--tasks-per-scene", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="also write the figures as JSON here")
    args = ap.parse_args()
    t0 = time.perf_counter()
    cost = cmg_cost(args.policy, args.scans, args.tasks_per_scene, args.seed)
    print(f"{args.policy} on {', '.join(s.name for s in args.scans)}, {args.tasks_per_scene} tasks per scan, {time.perf_counter() - t0:.0f} s")
    print("| part of a decision | median (ms) | calls |\n|---|---|---|")
    for key, (median, calls) in cost.items():
        print(f"| {key} | {median * 1e3:.3f} | {calls} |")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({k: {"median_s": m, "calls": c} for k, (m, c) in cost.items()}, indent=1))


def cmg_cost(policy: str, scans: list[Path], n: int, seed: int) -> dict[str, tuple[float, int]]:
    """Median per-decision time of: a plan() call that searches (A* over the remembered subgraph, not
    the calls that return early), the remembered-action lookup, the GFE, the policy."""
    import aod_lerobot.cmg.memory as memory_mod
    from aod_lerobot.cmg.graph import ContextualizedMemoryGraph

    agent = make_agent(policy, seed=seed)
    cmg = CMGAgent(agent)
    times = {"plan (searching)": [], "remembered-action lookup": [], "GFE": [], "policy": []}
    orig_plan, orig_gfe, orig_act, orig_rem = ContextualizedMemoryGraph.plan, memory_mod.graph_feature, agent.act, ContextualizedMemoryGraph.remembered

    def timed_plan(self, start, target):  # noqa: ANN001, ANN202
        ends = self.end_states.get(target)
        searches = bool(ends) and orig_rem(self, start, target) is not None and start not in ends
        t0 = time.perf_counter()
        try:
            return orig_plan(self, start, target)
        finally:
            if searches:
                times["plan (searching)"].append(time.perf_counter() - t0)

    def timed(key, fn):  # noqa: ANN001, ANN202
        def inner(*a, **k):  # noqa: ANN002, ANN003, ANN202
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                times[key].append(time.perf_counter() - t0)

        return inner

    ContextualizedMemoryGraph.plan = timed_plan
    ContextualizedMemoryGraph.remembered = timed("remembered-action lookup", orig_rem)
    memory_mod.graph_feature = timed("GFE", orig_gfe)
    agent.act = timed("policy", orig_act)
    try:
        run_long_term(cmg, scans, tasks_per_scene=n, seed=seed, resolution=agent.resolution, progress=False)
    finally:
        ContextualizedMemoryGraph.plan, ContextualizedMemoryGraph.remembered, memory_mod.graph_feature = orig_plan, orig_rem, orig_gfe
    return {k: (float(np.median(v)), len(v)) for k, v in times.items() if v}


if __name__ == "__main__":
    main()
