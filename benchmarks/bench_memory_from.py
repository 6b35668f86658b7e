"""Table VII in the known-environment regime (issue 11): GAIL-AOD + CMG on the KE scans at each u_th,
with a fresh CMG per scan and with the CMG of scan 1 of the same home carried over (`--memory-from`),
and the IoU between the current and the remembered box at every decision taken at a remembered node.

    .venv/bin/python benchmarks/bench_memory_from.py [--demo runs/demo] [--tasks-per-scene 50]

Needs a main job's output (`bash scripts/main.sh`): its scans and its GAIL-AOD checkpoint.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from common import demo_scans, fmt

from aod_lerobot.cmg.graph import iou
from aod_lerobot.eval import run_long_term
from aod_lerobot.eval.agents import make_eval_agent
from aod_lerobot.eval.known_env import carry_memories


def run(ckpt: Path, ke: list[Path], scenes: Path, tasks: int, u_th: float, carried: bool) -> tuple[dict, np.ndarray]:
    agent, resolution = make_eval_agent(str(ckpt), 0, memory=True, u_th=u_th)
    ious: list[float] = []
    agrees = agent._agrees

    def spy() -> bool:  # the IoU of eq. (7) wherever the memory has an entry for this node and target
        mem = agent.cmg.remembered(agent.node, agent.memory.target)
        if mem is not None and recording:
            ious.append(iou(agent.memory.box, mem.box))
        return agrees()

    agent._agrees = spy
    recording = False
    if carried:
        carry_memories(agent, ke, scenes, tasks_per_scene=tasks, seed=0, resolution=resolution, progress=False)
    recording = True
    summary, _ = run_long_term(agent, ke, tasks_per_scene=tasks, seed=0, resolution=resolution, progress=False)
    return summary, np.asarray(ious)


def _share(mask: np.ndarray) -> str:
    return f"{mask.mean():.3f}" if mask.size else "-"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", type=Path, default=Path("runs/demo"))
    ap.add_argument("--tasks-per-scene", type=int, default=50)
    ap.add_argument("--u-th", type=float, nargs="+", default=[0.0, 0.25, 0.5, 0.75, 1.0])
    args = ap.parse_args()
    ke, _, _ = demo_scans(args.demo)
    ckpt = args.demo / "gail" / "checkpoints" / "last" / "pretrained_model"
    print(f"## Table VII on the KE scans ({', '.join(p.name for p in ke)}), {args.tasks_per_scene} tasks each, GAIL-AOD + CMG of {args.demo}\n")
    print("| u_th | memory | SR | APL | ADT (ms) | plan share | remembered-action share | decisions at a remembered node | IoU = 1 | IoU = 0 | 0 < IoU < 1 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for u in args.u_th:
        for carried in (False, True):
            s, v = run(ckpt, ke, args.demo / "scenes", args.tasks_per_scene, u, carried)
            b = s["branch_share"]
            partial = (v > 0.001) & (v < 0.999)
            print(f"| {u} | {'scan 1' if carried else 'fresh'} | {fmt(s['sr'])} | {fmt(s['apl'], 2)} | {fmt(1000 * s['adt'], 2)} | {b['plan']:.3f} | "
                  f"{b['memory']:.3f} | {v.size} | {_share(v >= 0.999)} | {_share(v <= 0.001)} | {_share(partial)} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
