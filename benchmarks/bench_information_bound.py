"""The oracle-information bound of the image-free inputs (issue 26): how much of the exact expert's move
the target's box, the feasible moves and the distance determine, on the train scans, and whether the
best move per observation read from the train homes carries over to the KE and UE test scans
(`aod_lerobot.expert.information`).

    .venv/bin/python benchmarks/bench_information_bound.py [--demo runs/main1] [--out runs/bench_information_bound]

Needs the main job's scans (`bash scripts/main.sh runs/main1`); takes a few minutes.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from common import demo_scans

from aod_lerobot.expert.information import information_bound


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", type=Path, default=Path("runs/main1"))
    ap.add_argument("--out", type=Path, default=Path("runs/bench_information_bound"))
    ap.add_argument("--box-bins", type=int, nargs="+", default=[4, 8, 16, 32])
    ap.add_argument("--distance-steps", type=float, nargs="+", default=[0.0, 0.5, 0.25], help="0: without the distance")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    ke, ue, train_json = demo_scans(args.demo)
    train = [Path(p) for p in json.loads(train_json)]
    rows = []
    t0 = time.perf_counter()
    for step in args.distance_steps:
        for bins in args.box_bins:
            d = step or None
            on_ke = information_bound(train, box_bins=bins, distance_step=d, transfer_to=ke)
            on_ue = information_bound(train, box_bins=bins, distance_step=d, transfer_to=ue)
            rows.append({**on_ke, "ke_accuracy": on_ke["transfer_accuracy"], "ke_coverage": on_ke["transfer_coverage"],
                         "ue_accuracy": on_ue["transfer_accuracy"], "ue_coverage": on_ue["transfer_coverage"]})  # fmt: skip
    (args.out / "results.json").write_text(json.dumps(rows, indent=2))
    print(f"## the image-free inputs' information bound ({rows[0]['states']} train states, {time.perf_counter() - t0:.0f} s)\n")
    print("| inputs | box grid | bound on train | ambiguous states | done bound | KE accuracy (coverage) | UE accuracy (coverage) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        inputs = "box + mask" + (f" + distance ({r['distance_step']} m bins)" if r["distance_step"] else "")
        print(f"| {inputs} | {r['box_bins']}x{r['box_bins']} | {r['bound']:.3f} | {r['ambiguous_states']} | {r['done_bound']:.3f} | "
              f"{r['ke_accuracy']:.3f} ({r['ke_coverage']:.2f}) | {r['ue_accuracy']:.3f} ({r['ue_coverage']:.2f}) |")  # fmt: skip


if __name__ == "__main__":
    main()
