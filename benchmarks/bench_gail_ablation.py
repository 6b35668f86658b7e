"""GAIL-AOD's ablation (issue 19): each change to the adversarial phase on and off, 3 training seeds.

    .venv/bin/python benchmarks/bench_gail_ablation.py --demo runs/demo [--out runs/bench_gail_ablation] [--seeds 0 1 2] \
        [--frames 300000] [--rows 0 1 4 7] [--tasks-per-scene all]
    .venv/bin/python benchmarks/bench_gail_ablation.py --reproduce runs/quick ...

The BC checkpoint (its encoder) and the feature dataset of the optimal expert come from either the main
job's output (`--demo`: one BC for every seed, so the seeds are GAIL-AOD's training seeds only) or an
`aod reproduce --profile quick` output (`--reproduce`: each seed's own BC and dataset). Per seed, the
behaviour-cloning warm starts the chosen rows need (the same generator; a discriminator on the state, or
on transitions), evaluated as they are, then one adversarial phase per row from them, the same frame
budget each, each evaluated on the KE and UE test scans (the same task sequences for every row). Reported per row: D's AUC between expert and policy
transitions, its AUC at ranking the policy's optimal actions above its other ones, the policy's agreement
with the expert on its own states and P(done) at goal states (means over the run's last quarter), the
final validation SR, and KE / UE SR, each mean ± std over seeds.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import time
from pathlib import Path

from common import aod, evaluate, mean_std

from aod_lerobot.avdb.synth.generate import load_split
from aod_lerobot.reproduce.rows import PAPER_INPUTS
from aod_lerobot.rl.logging import read_metrics

CKPT = Path("checkpoints") / "last" / "pretrained_model"
# row -> (warm start's discriminator input, flags of the adversarial phase)
ROWS: dict[str, tuple[str, list[str]]] = {
    "default (transition D, absorbing state, success reward, no BC term)": ("transition", []),
    "before this work (state D, raw -log(1 - D), no success reward, BC term)": (
        "state",
        ["--gail.offset=none", "--gail.success_reward_weight=0", "--gail.bc_weight=1"],
    ),  # fmt: skip
    "offset: centred instead of absorbing": ("transition", ["--gail.offset=centred"]),
    "offset: none (raw -log(1 - D))": ("transition", ["--gail.offset=none"]),
    "no success reward (pure imitation)": ("transition", ["--gail.success_reward_weight=0"]),
    "D on the state instead of transitions": ("state", []),
    "with the BC term (bc_weight 1)": ("transition", ["--gail.bc_weight=1"]),
    "no discriminator: the success reward alone": ("transition", ["--gail.reward=env"]),
}
GAUGES = ("d_auc", "d_rank_auc", "agreement", "p_done_goal")


def tail_mean(rows: list[dict], key: str) -> float:
    vals = [r[key] for r in rows[-max(1, len(rows) // 4) :] if r.get(key) is not None]
    return statistics.mean(vals) if vals else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser()
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--demo", type=Path, help="the main job's output (aod demo)")
    src.add_argument("--reproduce", type=Path, help="an aod reproduce --profile quick output")
    ap.add_argument("--out", type=Path, default=Path("runs/bench_gail_ablation"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--frames", type=int, default=300_000)
    ap.add_argument("--warm-steps", type=int, default=2000)
    ap.add_argument("--tasks-per-scene", default="50", help="tasks per test scan, or 'all'")
    ap.add_argument("--rows", type=int, nargs="+", default=list(range(len(ROWS))), help="row numbers of ROWS to train")
    args = ap.parse_args()
    tasks = args.tasks_per_scene if args.tasks_per_scene == "all" else int(args.tasks_per_scene)
    rep, out = args.demo or args.reproduce, args.out
    rows = {row: v for k, (row, v) in enumerate(ROWS.items()) if k in args.rows}
    split = load_split("synthetic")
    ke, ue = ([rep / "scenes" / s for s in split[k]] for k in ("ke_test", "ue_test"))
    scans = json.dumps([str(rep / "scenes" / s) for s in split["train"]])
    results: dict[str, list[dict]] = {row: [] for row in [*(f"warm start ({d})" for d in sorted({v[0] for v in rows.values()})), *rows]}
    for seed in args.seeds:
        if args.demo:
            bc, feats = rep / "bc" / CKPT, rep / "lerobot" / "aod_optimal_demo_features"
        else:
            d = rep / f"seed{seed}"
            bc, feats = d / "bc" / CKPT, d / "lerobot" / "features_optimal_n3"
        common = ["--dataset.repo_id=local/features", f"--dataset.root={feats}", f"--env.scene_dirs={scans}", f"--seed={seed}",
                  f"--feature_cache_dir={rep / 'feature_cache'}", "--eval_tasks_per_scene=20"]  # fmt: skip
        warm = {}
        for d_input in sorted({v[0] for v in rows.values()}):
            run = out / f"seed{seed}" / f"warm_{d_input}"
            t0 = time.perf_counter()
            if not (run / CKPT / "model.safetensors").is_file():
                shutil.rmtree(run, ignore_errors=True)
                aod(["train", "gail", "--policy.type=gail_aod", f"--policy.pretrained_backbone_weights={bc}", "--policy.lstm_hidden_size=256",
                     "--policy.push_to_hub=false", f"--policy.discriminator_input={d_input}", f"--gail.warm_start_steps={args.warm_steps}", "--steps=0",
                     "--env_eval_freq=1", f"--output_dir={run}", *PAPER_INPUTS, *common])  # fmt: skip
            warm[d_input] = run / CKPT
            r = {g: float("nan") for g in GAUGES} | {"seconds": time.perf_counter() - t0, "frames": 0}
            r["val_sr"] = r["val_sr0"] = [m for m in read_metrics(run) if m.get("kind") == "val"][-1]["sr"]
            for part, part_scans in (("ke", ke), ("ue", ue)):
                r[f"{part}_sr"] = evaluate(str(warm[d_input]), part_scans, tasks, seed)["sr"]
            results[f"warm start ({d_input})"].append(r)
            print(json.dumps({"seed": seed, "row": f"warm start ({d_input})", **r}), flush=True)
        for k, (row, (d_input, flags)) in enumerate(ROWS.items()):
            if row not in rows:
                continue
            run = out / f"seed{seed}" / f"row{k}"
            if not (run / CKPT / "model.safetensors").is_file():
                shutil.rmtree(run, ignore_errors=True)
                aod(["train", "gail", f"--policy.path={warm[d_input]}", f"--collector.total_frames={args.frames}", "--env_eval_freq=1000",
                     f"--output_dir={run}", *common, *flags])  # fmt: skip
            metrics = read_metrics(run)
            train = [r for r in metrics if r.get("kind") == "train"]
            val = [r for r in metrics if r.get("kind") == "val"]
            r = {g: tail_mean(train, g) for g in GAUGES}
            r.update(val_sr=val[-1]["sr"], val_sr0=val[0]["sr"], seconds=train[-1]["seconds"], frames=train[-1]["frames"])
            for part, part_scans in (("ke", ke), ("ue", ue)):
                r[f"{part}_sr"] = evaluate(str(run / CKPT), part_scans, tasks, seed)["sr"]
            results[row].append(r)
            print(json.dumps({"seed": seed, "row": row, **r}), flush=True)
    (out / "ablation.json").write_text(json.dumps(results, indent=2))
    print(f"\n## GAIL-AOD ablation ({len(args.seeds)} seeds, {args.frames:,} frames of adversarial phase each, {args.tasks_per_scene} tasks per test scan)\n")
    print(
        "| row | D AUC expert vs policy | D AUC optimal vs other actions | agreement | P(done) at goals | validation SR (start → end) | KE SR "
        "| UE SR | avg SR | train s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for row, rs in results.items():
        g = [mean_std([r[k] for r in rs if r[k] == r[k]]) for k in GAUGES]
        avg = [(r["ke_sr"] + r["ue_sr"]) / 2 for r in rs]
        print(f"| {row} | {' | '.join(g)} | {mean_std([r['val_sr0'] for r in rs])} → {mean_std([r['val_sr'] for r in rs])} | "
              f"{mean_std([r['ke_sr'] for r in rs])} | {mean_std([r['ue_sr'] for r in rs])} | {mean_std(avg)} | "
              f"{mean_std([r['seconds'] for r in rs])} |")  # fmt: skip


if __name__ == "__main__":
    main()
