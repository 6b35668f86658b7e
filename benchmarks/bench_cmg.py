"""CMG benchmark (issue 5): BC vs BC-G, Table VI's ablation, the u_th and n sweeps, and the CMG's cost.

    .venv/bin/python benchmarks/bench_cmg.py [--demo runs/demo] [--steps 2000] [--tasks-per-scene 50]

Reuses the main job's output (`bash scripts/main.sh`: scans, the optimal expert sample and the BC
checkpoint), exports the same sample again with `observation.cmg` and trains BC-G with stock
lerobot-train. Writes tables to stdout and plots and JSON under DEMO/cmg_bench/.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from pathlib import Path

import numpy as np

from aod_lerobot.avdb.synth.generate import load_split
from aod_lerobot.cmg import CMGAgent, CMGConfig, GFEConfig
from aod_lerobot.datasets import export_dataset
from aod_lerobot.demo import lerobot_train_command
from aod_lerobot.eval import make_agent, run_long_term
from aod_lerobot.reproduce.rows import PAPER_INPUTS


def evaluate(policy: str, scans: list[Path], n: int, seed: int, *, cmg: bool, memory: bool = True, u_th: float = 0.5, n_step: int = 3) -> dict:
    agent = make_agent(policy, seed=seed)
    res = getattr(agent, "resolution", (160, 90))
    if cmg:
        from dataclasses import replace

        config = CMGConfig(gfe=replace(getattr(agent, "gfe_config", GFEConfig()), n_step=n_step))
        agent = CMGAgent(agent, u_th=u_th, config=config, use_memory=memory)
    summary, _ = run_long_term(agent, scans, tasks_per_scene=n, seed=seed, resolution=res, progress=False)
    return summary


def row(label: str, ke: dict, ue: dict) -> str:
    f = lambda x, nd=3: "-" if x != x else f"{x:.{nd}f}"  # noqa: E731
    return (
        f"| {label} | {f(ke['sr'])} | {f(ke['apl'])} | {f(ke['adt'], 5)} | {f(ue['sr'])} | {f(ue['apl'])} | {f(ue['adt'], 5)} | "
        f"{f((ke['sr'] + ue['sr']) / 2)} | {f(ke['memory_share'])}/{f(ue['memory_share'])} |"
    )


HEADER = "| method | KE SR | KE APL | KE ADT (s) | UE SR | UE APL | UE ADT (s) | avg SR | memory share KE/UE |\n|---|---|---|---|---|---|---|---|---|"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", type=Path, default=Path("runs/demo"))
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--tasks-per-scene", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    demo, n, seed = args.demo, args.tasks_per_scene, args.seed
    split = load_split("synthetic")
    ke = [demo / "scenes" / s for s in split["ke_test"]]
    ue = [demo / "scenes" / s for s in split["ue_test"]]
    bc = demo / "bc" / "checkpoints" / "last" / "pretrained_model"
    out = demo / "cmg_bench"
    out.mkdir(parents=True, exist_ok=True)

    resolution = tuple(json.loads((demo / "lerobot" / "aod_optimal_demo" / "meta" / "aod_lerobot.json").read_text())["resolution"])
    ds = out / "lerobot_cmg"
    if not (ds / "meta" / "info.json").is_file():
        r = export_dataset(demo / "expert" / "optimal_train_sample.jsonl", "local/aod_optimal_demo_cmg", ds, resolution=resolution, cmg_feature=True,
                           overwrite=True)  # fmt: skip
        print(f"exported {r['frames']} frames with observation.cmg in {r['seconds']:.0f} s")
    bcg = out / "bcg" / "checkpoints" / "last" / "pretrained_model"
    if not (bcg / "model.safetensors").is_file():
        cmd = lerobot_train_command("aod_bc", ds, "local/aod_optimal_demo_cmg", out / "bcg", args.steps, 64, seed, list(PAPER_INPUTS))
        t0 = time.perf_counter()
        with (out / "bcg_train.log").open("w") as fh:
            subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, check=True)
        print(f"trained BC-G ({args.steps} steps) in {time.perf_counter() - t0:.0f} s")

    results: dict = {}
    print("\n## Table III rows BC and BC-G, and Table VI (state input x action decision) for BC\n")
    print(HEADER)
    for label, policy, cmg, memory in (
        ("BC (no CMG)", bc, False, False),
        ("BC + CMG decision", bc, True, True),
        ("BC + CMG input", bcg, True, False),
        ("BC-G (CMG input + decision)", bcg, True, True),
    ):
        k, u = (evaluate(str(policy), s, n, seed, cmg=cmg, memory=memory) for s in (ke, ue))
        results[label] = {"ke": k, "ue": u}
        print(row(label, k, u))

    print("\n## u_th sweep (Table VII), BC-G\n")
    print(HEADER)
    for u_th in (0.25, 0.5, 0.75, 1.0):
        k, u = (evaluate(str(bcg), s, n, seed, cmg=True, u_th=u_th) for s in (ke, ue))
        results[f"u_th={u_th}"] = {"ke": k, "ue": u}
        print(row(f"u_th = {u_th}", k, u))

    print("\n## n sweep (Fig. 10), BC-G evaluated with sub-CMGs of n steps (trained with n = 3)\n")
    print(HEADER)
    for n_step in (1, 2, 3, 4, 5):
        k, u = (evaluate(str(bcg), s, n, seed, cmg=True, n_step=n_step) for s in (ke, ue))
        results[f"n={n_step}"] = {"ke": k, "ue": u}
        print(row(f"n = {n_step}", k, u))

    print("\n## cost per decision: CMG lookup + GFE vs the policy (one scan, BC-G)\n")
    cost = cmg_cost(str(bcg), ue[:1], n, seed)
    results["cost"] = cost
    print(" | ".join(f"{k}: {v * 1e3:.3f} ms" if isinstance(v, float) else f"{k}: {v}" for k, v in cost.items()))
    (out / "results.json").write_text(json.dumps(results, indent=2, default=float))
    plots(results, out)
    print(f"\nresults and plots under {out}")


def cmg_cost(policy: str, scans: list[Path], n: int, seed: int) -> dict:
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
    return {k: float(np.median(v)) for k, v in times.items() if v} | {"searching plan calls": len(times["plan (searching)"])}


def plots(results: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for prefix, xs, xlabel, name in (("u_th=", (0.25, 0.5, 0.75, 1.0), "u_th", "sweep_u_th.png"), ("n=", (1, 2, 3, 4, 5), "n (sub-CMG steps)", "sweep_n.png")):
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.3))
        for part in ("ke", "ue"):
            a1.plot(xs, [results[f"{prefix}{x}"][part]["sr"] for x in xs], "-o", label=part.upper())
            a2.plot(xs, [results[f"{prefix}{x}"][part]["apl"] for x in xs], "-o", label=part.upper())
        a1.set_xlabel(xlabel)
        a1.set_ylabel("SR")
        a2.set_xlabel(xlabel)
        a2.set_ylabel("APL")
        a1.legend()
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)


if __name__ == "__main__":
    main()
