"""What the move-outcome head costs in training (issue 26's 2x rule for a default): one `aod_bc` update (forward,
backward, Adam step) with and without `--policy.move_outcome_loss`, on the same batches of a `--move-outcomes`
export, the two policies alternating so the machine's drift hits both alike.

    .venv/bin/python benchmarks/bench_move_outcome_cost.py --dataset runs/reproduce/bc_levers/lerobot/optimal_images_outcomes

lerobot-train's own wall time is no measure of it on these machines: one training's `updt_s` drifts 2x between its
first and last thousand steps, so two trainings an hour apart differ by that much whatever they train.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", type=Path, required=True, help="a lerobot dataset exported with --move-outcomes")
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--updates", type=int, default=30, help="timed updates per policy (after 2 untimed)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None, help="write the figures here as JSON")
    args = ap.parse_args()

    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from aod_lerobot.policies.aod_bc.configuration_aod_bc import AODBCConfig

    torch.set_num_threads(args.threads)
    ds = LeRobotDataset(f"local/{args.dataset.name}", root=args.dataset)
    if "observation.move_outcomes" not in ds.meta.features:
        raise SystemExit(f"{args.dataset}: no observation.move_outcomes (export with aod dataset export --move-outcomes)")
    loader = torch.utils.data.DataLoader(ds, batch_size=args.batch_size, shuffle=True, num_workers=0, generator=torch.Generator().manual_seed(0))
    batches = [b for _, b in zip(range(8), loader, strict=False)]
    setups = {}
    for name, weight in (("+ depth", 0.0), ("+ depth + move outcomes", 1.0)):
        torch.manual_seed(0)
        cfg = AODBCConfig(device="cpu", use_distance=True, move_outcome_loss=weight, use_cmg_feature=False)
        policy = make_policy(cfg, ds_meta=ds.meta)
        pre, _ = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
        setups[name] = (policy, pre, torch.optim.Adam(policy.parameters(), cfg.optimizer_lr), [])
    for i in range(args.updates + 2):
        for policy, pre, opt, times in setups.values():
            batch = pre(dict(batches[i % len(batches)]))
            t = time.perf_counter()
            loss, _ = policy.forward(batch)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if i >= 2:
                times.append(time.perf_counter() - t)
    res = {name: {"median_update_ms": 1e3 * statistics.median(t), "updates": len(t)} for name, (_, _, _, t) in setups.items()}
    res["ratio"] = res["+ depth + move outcomes"]["median_update_ms"] / res["+ depth"]["median_update_ms"]
    res |= {"batch_size": args.batch_size, "threads": args.threads, "dataset": str(args.dataset)}
    for name in ("+ depth", "+ depth + move outcomes"):
        print(f"{name:26s} median update {res[name]['median_update_ms']:.1f} ms over {res[name]['updates']}")
    print(f"ratio (with the head / without): {res['ratio']:.3f}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
