"""The GFE's time scale (eq. 3): what the graph feature carries on new and on revisited nodes.

    .venv/bin/python benchmarks/bench_gfe_time.py [--scenes-root runs/demo/scenes] [--tasks-per-scene 60]

Runs the expert wrapped in the CMG (memory decisions off, so every step is the expert's) over the
long-term task sequences of the synthetic KE and UE test scans, and at every decision computes the
graph feature under each time setting. Per setting it reports the median L1 norm on decisions at a
node created at that decision ("new") and at an older node ("revisit"), the share of revisits whose
feature is below 1e-3 (carries nothing), and place identification: for each revisit, whether the
nearest other feature (cosine) was taken at the same node, i.e. whether the feature tells this place
apart from the others the robot has seen.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from aod_lerobot.avdb.synth.generate import split_scans
from aod_lerobot.cmg import CMGAgent, GFEConfig, graph_feature
from aod_lerobot.eval import make_agent, run_long_term

SETTINGS = {
    "paper: decisions, tau 1": GFEConfig(time_unit="decision", tau=1.0),
    "decisions, tau 10": GFEConfig(time_unit="decision", tau=10.0),
    "decisions, tau 100": GFEConfig(time_unit="decision", tau=100.0),
    "tasks, tau 1": GFEConfig(time_unit="task", tau=1.0),
    "tasks, tau 10": GFEConfig(time_unit="task", tau=10.0),
    "tasks, tau 50": GFEConfig(time_unit="task", tau=50.0),
    "no decay": GFEConfig(time_unit="task", tau=math.inf),
}


class Recording(CMGAgent):
    """Records, before each decision, the node, whether it is new, and the feature per setting."""

    def __init__(self, inner: object) -> None:
        super().__init__(inner, use_memory=False)
        self.rows: list[tuple[str, int, bool, dict[str, np.ndarray]]] = []

    def _decide(self, obs, env):  # noqa: ANN001, ANN202
        cmg, node = self.cmg, self.node
        new = cmg.created[node] == cmg.t
        self.rows.append((cmg.scene, node, new, {k: graph_feature(cmg, node, c) for k, c in SETTINGS.items()}))
        return super()._decide(obs, env)


def summarise(rows: list, key: str) -> dict:
    feats = np.stack([r[3][key] for r in rows]).astype(np.float64)
    norms = np.abs(feats).sum(1)
    new = np.array([r[2] for r in rows])
    scenes = np.array([r[0] for r in rows])
    nodes = np.array([r[1] for r in rows])
    unit = feats / np.maximum(np.linalg.norm(feats, axis=1, keepdims=True), 1e-30)
    hits = []
    for i in np.nonzero(~new)[0]:
        same_scan = np.nonzero((scenes == scenes[i]) & (np.arange(len(rows)) != i))[0]
        if norms[i] < 1e-12 or not np.any(nodes[same_scan] == nodes[i]):
            hits.append(False)
            continue
        j = same_scan[np.argmax(unit[same_scan] @ unit[i])]
        hits.append(bool(nodes[j] == nodes[i]))
    return {
        "median_norm_new": float(np.median(norms[new])), "median_norm_revisit": float(np.median(norms[~new])),
        "revisits_below_1e-3": float(np.mean(norms[~new] < 1e-3)), "place_identified": float(np.mean(hits)) if hits else float("nan"),
        "revisits": int((~new).sum()), "decisions": len(rows),
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes-root", type=Path, default=Path("runs/demo/scenes"))
    ap.add_argument("--tasks-per-scene", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    scans = split_scans("synthetic", "ke", args.scenes_root) + split_scans("synthetic", "ue", args.scenes_root)
    agent = Recording(make_agent("expert"))
    run_long_term(agent, scans, tasks_per_scene=args.tasks_per_scene, seed=args.seed, progress=False)
    print(f"{len(scans)} scans x {args.tasks_per_scene} tasks, expert + CMG (memory decisions off), {len(agent.rows)} decisions\n")
    print("| setting | median L1 new | median L1 revisit | revisits < 1e-3 | revisit's nearest feature is the same place |")
    print("|---|---|---|---|---|")
    for key in SETTINGS:
        s = summarise(agent.rows, key)
        print(f"| {key} | {s['median_norm_new']:.3g} | {s['median_norm_revisit']:.3g} | {s['revisits_below_1e-3']:.3f} | {s['place_identified']:.3f} |")


if __name__ == "__main__":
    main()
