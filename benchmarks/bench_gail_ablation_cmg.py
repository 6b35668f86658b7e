"""The CMG rows of the GAIL-AOD ablation: the checkpoints `bench_gail_ablation.py --demo runs/demo` trained
(rows 0 and 7), evaluated again with the CMG (Algorithm 1 at u_th 0.5, memory on success) on the same task
sequences (each seed's own, 200 tasks per test scan).

    .venv/bin/python benchmarks/bench_gail_ablation_cmg.py [--demo runs/demo] [--ablation runs/bench_gail_ablation]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from common import demo_scans, evaluate, mean_std

ROWS = {"Ours (GAIL-AOD default + CMG)": "row0", "success reward alone + CMG": "row7"}
KEYS = ("sr", "spl", "apl", "memory_share")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", type=Path, default=Path("runs/demo"))
    ap.add_argument("--ablation", type=Path, default=Path("runs/bench_gail_ablation"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--tasks-per-scene", type=int, default=200)
    args = ap.parse_args()
    ke, ue, _ = demo_scans(args.demo)
    out: dict[str, list[dict]] = {}
    for name, row in ROWS.items():
        for seed in args.seeds:
            ckpt = str(args.ablation / f"seed{seed}" / row / "checkpoints" / "last" / "pretrained_model")
            r = {part: evaluate(ckpt, scans, args.tasks_per_scene, seed, cmg=True) for part, scans in (("ke", ke), ("ue", ue))}
            out.setdefault(name, []).append({part: {k: r[part][k] for k in KEYS} for part in r})
            print(json.dumps({"row": name, "seed": seed, **out[name][-1]}), flush=True)
    (args.ablation / "ours.json").write_text(json.dumps(out, indent=2))
    print("\n| row | KE SR | UE SR | memory share of decisions KE / UE |\n|---|---|---|---|")
    for name, rs in out.items():
        cell = {(p, k): mean_std([x[p][k] for x in rs]) for p in ("ke", "ue") for k in KEYS}
        print(f"| {name} | {cell['ke', 'sr']} | {cell['ue', 'sr']} | {cell['ke', 'memory_share']} / {cell['ue', 'memory_share']} |")


if __name__ == "__main__":
    main()
