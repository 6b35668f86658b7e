"""CMG node identity on several AVDB geometries, both odometry models, three noise levels (issue 8).

    .venv/bin/python benchmarks/bench_cmg_identity.py [--out runs/bench_identity] [--tasks-per-scene 150]

Scans (generated under OUT when missing): 12 x 30 degrees (where 30/60 degree headings move
diagonally, 0.42 m), 8 x 45 degrees (diagonals sqrt(2) x 0.3 m), and 8 x 45 degrees with plain
untextured walls and floor. On each, the expert wrapped in the CMG runs a long-term sequence; purity
is measured against the scan's true images: the share of CMG nodes that ever held one image only
("images per node" = 1), the share of images the CMG always placed at one node ("nodes per image" = 1),
and SR with the memory deciding (Algorithm 1). Optional: the view check (`view_tol=0.01`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from aod_lerobot.avdb.synth import SynthConfig, make_homes
from aod_lerobot.cmg import CMGAgent, CMGConfig
from aod_lerobot.eval import make_agent, run_long_term

GEOMETRIES = {
    "12 x 30 deg": SynthConfig(size=(4.8, 3.9), rotations=12, resolution=(160, 90), n_objects=10),
    "8 x 45 deg": SynthConfig(size=(4.8, 3.9), rotations=8, resolution=(160, 90), n_objects=10),
    "8 x 45 deg, untextured": SynthConfig(size=(4.8, 3.9), rotations=8, resolution=(160, 90), n_objects=10, textured=False),
}


def purity(results: list) -> dict:
    images_of: dict[int, set] = {}
    nodes_of: dict[str, set] = {}
    for r in results:
        for image, node in zip(r.path[:-1], r.nodes, strict=True):
            images_of.setdefault(node, set()).add(image)
            nodes_of.setdefault(image, set()).add(node)
    return {
        "nodes": len(images_of), "images": len(nodes_of),
        "one_image_per_node": float(np.mean([len(v) == 1 for v in images_of.values()])),
        "one_node_per_image": float(np.mean([len(v) == 1 for v in nodes_of.values()])),
        "images_per_node": float(np.mean([len(v) for v in images_of.values()])),
        "nodes_per_image": float(np.mean([len(v) for v in nodes_of.values()])),
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=Path("runs/bench_identity"))
    ap.add_argument("--tasks-per-scene", type=int, default=150)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rows = []
    print("| geometry | images visited | odometry | noise | view check | one image per node | one node per image | SR | plan / memory / policy |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i, (label, cfg) in enumerate(GEOMETRIES.items()):
        root = args.out / f"geometry{i}"
        scan = root / "Home_011_1"
        if not scan.is_dir():
            make_homes(root, [11], [1], seed=9, cfg=cfg, progress=False)
        settings = [(odo, noise, None) for odo in ("measured", "eq6") for noise in (0.0, 0.05, 0.15)] + [("measured", 0.15, 0.01), ("eq6", 0.0, 0.01)]
        for odo, noise, view_tol in settings:
            agent = CMGAgent(make_agent("expert"), config=CMGConfig(odometry=odo, odometry_noise=noise, view_tol=view_tol, seed=args.seed))
            summary, results = run_long_term(agent, [scan], tasks_per_scene=args.tasks_per_scene, seed=args.seed, progress=False)
            p = purity(results)
            share = summary["branch_share"]
            row = {"geometry": label, "odometry": odo, "noise": noise, "view_tol": view_tol, "sr": summary["sr"], "failures": summary["failures"],
                   "branch_share": share, **p}  # fmt: skip
            rows.append(row)
            print(
                f"| {label} | {p['images']} | {odo} | {noise} | {'on' if view_tol else 'off'} | "
                f"{p['one_image_per_node']:.3f} | {p['one_node_per_image']:.3f} | {summary['sr']:.3f} | "
                f"{share['plan']:.2f} / {share['memory']:.3f} / {share['policy']:.2f} |"
            )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "identity.json").write_text(json.dumps(rows, indent=2))
    print(f"\nresults: {args.out / 'identity.json'}")


if __name__ == "__main__":
    main()
