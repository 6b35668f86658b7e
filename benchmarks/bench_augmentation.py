"""What `aod_bc`'s view levers cost in training (issue 26): the time of one update (forward, backward, AdamW
step) on the same batch, for the default policy and with each lever, side by side and interleaved in one run.

    .venv/bin/python benchmarks/bench_augmentation.py --dataset runs/reproduce/bc_levers/lerobot/optimal_images [--batch 64] [--reps 30]

Any image dataset of this project works (`aod dataset export`). The issue's rule for a default: a lever that
generalises best becomes the default where it costs at most 2x in training time. This measures the policy's
share of that time; lerobot-train's data loading comes on top of it and is the same for every row.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

VARIANTS = {
    "+ depth (the default)": {},
    "+ depth + mirror": {"mirror": True},
    "+ depth + box channel": {"box_channel": True},
    "+ depth + random shift (4 px)": {"random_shift": 4},
    "+ depth + target crop (16 px)": {"target_crop": 16},
}


def main() -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from aod_lerobot.policies.aod_bc.configuration_aod_bc import AODBCConfig

    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--reps", type=int, default=30)
    args = ap.parse_args()
    ds = LeRobotDataset("local/bench_augmentation", root=args.dataset)
    models, batches = {}, {}
    for name, kw in VARIANTS.items():
        torch.manual_seed(0)
        policy = make_policy(AODBCConfig(device="cpu", use_cmg_feature=False, **kw), ds_meta=ds.meta).train()
        pre, _ = make_pre_post_processors(policy.config, dataset_stats=ds.meta.stats)
        loader = torch.utils.data.DataLoader(ds, batch_size=args.batch, shuffle=True, generator=torch.Generator().manual_seed(0))
        batches[name] = pre(next(iter(loader)))
        models[name] = (policy, torch.optim.AdamW(policy.get_optim_params(), lr=1e-3))
    times: dict[str, list[float]] = {name: [] for name in VARIANTS}
    for rep in range(args.reps + 3):  # interleaved, so that the machine's load falls on every row alike
        for name, (policy, opt) in models.items():
            t0 = time.perf_counter()
            loss, _ = policy.forward(batches[name])
            opt.zero_grad()
            loss.backward()
            opt.step()
            if rep >= 3:  # the first updates warm the allocator and oneDNN's kernels
                times[name].append(time.perf_counter() - t0)
    base = statistics.median(times["+ depth (the default)"])
    print(f"## aod_bc, one update of batch {args.batch} at {tuple(batches['+ depth (the default)']['observation.image'].shape[-2:][::-1])}, "
          f"median of {args.reps}, torch threads {torch.get_num_threads()}\n")  # fmt: skip
    print("| policy | ms per update | ratio to the default |")
    print("|---|---|---|")
    for name, ts in times.items():
        print(f"| {name} | {1e3 * statistics.median(ts):.1f} | {statistics.median(ts) / base:.2f} |")


if __name__ == "__main__":
    main()
