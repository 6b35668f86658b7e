"""GAIL-AOD on equal footing with BC (issue 28): why its warm start trailed BC, a warm start at BC's
level, and what the adversarial phase adds on top of it, per training seed, every task of the main
job's test scans.

    .venv/bin/python benchmarks/bench_gail_bc_level.py --bc 0=runs/main1/bc/checkpoints/last/pretrained_model \
        --bc 1=runs/bc_seed1/checkpoints/last/pretrained_model --bc 2=runs/bc_seed2/checkpoints/last/pretrained_model \
        [--demo runs/main1] [--out runs/bench_gail_bc_level] [--warm ROW ...] [--phase ROW ...] [--frames 300000] [--ours] \
        [--policy-flag=--policy.use_distance=true]   # BCs trained with the distance input (BC + depth): use another --out
    .venv/bin/python benchmarks/bench_gail_bc_level.py --out runs/bench_gail_bc_level --table

`--bc SEED=FOLDER`: the seed's BC (stock lerobot-train); everything of that seed — its feature dataset (the
main job's optimal sample with that BC encoder's per-image features and the CMG feature, exported here
when missing), every warm start and adversarial phase (`--seed=SEED`) — starts from it. Warm-start rows
(`WARM`) are `aod train gail --steps=0` with their flags; adversarial rows (`PHASES`) run
`--collector.total_frames` from the warm start they name. Each (row, seed, part) is one cell in
`OUT/cells/` (kept as it finishes; a second call skips what is there). Evaluation is every task of each
test scan, task seed 0, the same sequences for every row; a policy taking the CMG feature runs in the
long-term harness (memory decisions off), the others batched.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import time
from pathlib import Path

from common import aod, demo_scans, keep_json, mean_std

from aod_lerobot.eval import run_long_term
from aod_lerobot.eval.agents import make_eval_agent
from aod_lerobot.eval.batched import can_batch, run_batched
from aod_lerobot.policies.gail_aod.configuration_gail_aod import start_as_bc_flags
from aod_lerobot.rl.logging import read_metrics

CKPT = Path("checkpoints") / "last" / "pretrained_model"
BC_INIT = start_as_bc_flags("{bc}")
# row -> flags of `aod train gail --steps=0` ({bc}: the seed's BC folder)
WARM: dict[str, list[str]] = {
    "the paper's generator, 2,000 window steps (before)": ["--gail.warm_start_steps=2000"],
    "without the GFE input, 2,000 window steps": ["--policy.use_cmg_feature=false", "--gail.warm_start_steps=2000"],
    "without the GFE input, window 1": ["--policy.use_cmg_feature=false", "--policy.window=1", "--gail.warm_start_steps=2000"],
    "BC-initialised (the BC itself, N1 and N2 at zero)": [*BC_INIT],
    "BC-initialised + 2,000 window steps": [*BC_INIT, "--gail.warm_start_steps=2000"],
    "BC-initialised + 2,000 window steps at lr 3e-5": [*BC_INIT, "--gail.warm_start_steps=2000", "--gail.warm_start_lr=3e-5"],
}
# row -> (warm-start row it starts from, flags of the adversarial phase)
PHASES: dict[str, tuple[str, list[str]]] = {
    "GAIL-AOD: D + success reward": ("BC-initialised (the BC itself, N1 and N2 at zero)", []),
    "the success reward alone (no D)": ("BC-initialised (the BC itself, N1 and N2 at zero)", ["--gail.reward=env"]),
    "D alone (no success reward)": ("BC-initialised (the BC itself, N1 and N2 at zero)", ["--gail.success_reward_weight=0"]),
}
OURS = "Ours: GAIL-AOD (D + success reward) + CMG (Algorithm 1)"
GAUGES = ("d_auc", "d_rank_auc", "agreement", "p_done_goal")


def finished(run: Path, frames: int) -> bool:
    """A phase run that reached its frames: a killed run leaves a checkpoint of its last save, not of the end."""
    if not (run / CKPT / "model.safetensors").is_file():
        return False
    return max((r.get("frames", 0) for r in read_metrics(run)), default=0) >= frames


def slug(row: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in row.lower()).strip("_")[:60]


def features_of(seed: int, bc: Path, demo: Path, out: Path) -> Path:
    """The seed's feature dataset: the main job's for the main job's BC, else exported with this BC's encoder."""
    from aod_lerobot.datasets import export_dataset

    if bc.resolve() == (demo / "bc" / CKPT).resolve():
        return demo / "lerobot" / "aod_optimal_demo_features"
    root = out / f"features_seed{seed}"
    if not (root / "meta" / "info.json").is_file():
        export_dataset(demo / "expert" / "optimal_train_sample.jsonl", f"local/features_seed{seed}", root, resolution=(80, 45), overwrite=True,
                       cmg_feature=True, image_features=str(bc), images=False, feature_cache_dir=demo / "feature_cache", progress=False)  # fmt: skip
    return root


def evaluate_all(spec: str, parts: dict[str, list[Path]], memory: bool = False) -> dict[str, dict]:
    out = {}
    for part, scans in parts.items():
        agent, res = make_eval_agent(spec, 0, memory=memory)
        t0 = time.perf_counter()
        run = run_batched if can_batch(agent) else run_long_term
        summary, _ = run(agent, scans, tasks_per_scene="all", seed=0, resolution=res, progress=False)
        out[part] = {k: summary[k] for k in ("sr", "spl", "apl", "tasks", "failures")} | {"eval_s": time.perf_counter() - t0}
    return out


def tail_mean(rows: list[dict], key: str) -> float:
    vals = [r[key] for r in rows[-max(1, len(rows) // 4) :] if r.get(key) is not None and r[key] == r[key]]
    return statistics.mean(vals) if vals else float("nan")


def table(out: Path) -> str:
    cells = [json.loads(f.read_text()) for f in sorted((out / "cells").glob("*.json"))]
    bc = {c["seed"]: c for c in cells if c["row"] == "BC"}
    rows = ["BC", *WARM, *PHASES, OURS]
    lines = ["| row | seeds | KE SR | UE SR | mean of KE, UE | Δ vs the seed's BC (mean) | D AUC | D rank AUC | agreement | P(done) at goals | "
             "train s | frames |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for row in rows:
        cs = sorted((c for c in cells if c["row"] == row), key=lambda c: c["seed"])
        if not cs:
            continue
        mean = [(c["ke"]["sr"] + c["ue"]["sr"]) / 2 for c in cs]
        delta = [m - (bc[c["seed"]]["ke"]["sr"] + bc[c["seed"]]["ue"]["sr"]) / 2 for m, c in zip(mean, cs, strict=True) if c["seed"] in bc]
        g = [mean_std([c[k] for c in cs if c.get(k) == c.get(k) and c.get(k) is not None]) if any(k in c for c in cs) else "-" for k in GAUGES]
        lines.append(f"| {row} | {len(cs)} | {mean_std([c['ke']['sr'] for c in cs])} | {mean_std([c['ue']['sr'] for c in cs])} | {mean_std(mean)} | "
                     f"{mean_std(delta) if delta else '-'} | {' | '.join(g)} | {mean_std([c.get('train_s', 0) for c in cs])} | "
                     f"{cs[0].get('frames', 0):,} |")  # fmt: skip
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demo", type=Path, default=Path("runs/main1"))
    ap.add_argument("--out", type=Path, default=Path("runs/bench_gail_bc_level"))
    ap.add_argument("--bc", action="append", default=[], help="SEED=FOLDER of that seed's aod_bc")
    ap.add_argument("--warm", nargs="*", default=None, help="warm-start rows to run (numbers of WARM; default all)")
    ap.add_argument("--phase", nargs="*", default=None, help="adversarial rows to run (numbers of PHASES; default all)")
    ap.add_argument("--frames", type=int, default=300_000)
    ap.add_argument("--ours", action="store_true", help="also the default phase's policy behind Algorithm 1 (the paper's Ours)")
    ap.add_argument("--policy-flag", action="append", default=[], help="a gail_aod setting every warm start takes, e.g. "
                    "--policy-flag=--policy.use_distance=true for BCs trained with it (a generator started as a BC reads that BC's inputs)")  # fmt: skip
    ap.add_argument("--table", action="store_true")
    args = ap.parse_args()
    ke, ue, scans = demo_scans(args.demo)
    parts = {"ke": ke, "ue": ue}
    warm_rows = [r for k, r in enumerate(WARM) if args.warm is None or str(k) in args.warm]
    phase_rows = [r for k, r in enumerate(PHASES) if args.phase is None or str(k) in args.phase]
    for item in [] if args.table else args.bc:
        seed_s, folder = item.split("=", 1)
        seed, bc = int(seed_s), Path(folder)
        cell = args.out / "cells" / f"bc__s{seed}.json"
        if not cell.is_file():
            keep_json(cell, {"row": "BC", "seed": seed, "spec": str(bc), **evaluate_all(str(bc), parts)})
        feats = features_of(seed, bc, args.demo, args.out)
        common = ["--dataset.repo_id=local/features", f"--dataset.root={feats}", f"--env.scene_dirs={scans}", f"--seed={seed}",
                  f"--feature_cache_dir={args.demo / 'feature_cache'}", "--eval_tasks_per_scene=20", "--policy.lstm_hidden_size=256"]  # fmt: skip
        for row in dict.fromkeys([*warm_rows, *(PHASES[p][0] for p in phase_rows)]):
            run, cell = args.out / f"seed{seed}" / slug(row), args.out / "cells" / f"{slug(row)}__s{seed}.json"
            if cell.is_file():
                continue
            print(f"seed {seed}: {row}", flush=True)
            flags = [f.format(bc=bc) for f in WARM[row]] + args.policy_flag
            if not (run / CKPT / "model.safetensors").is_file():
                shutil.rmtree(run, ignore_errors=True)
                seconds = aod(["train", "gail", "--policy.type=gail_aod", f"--policy.pretrained_backbone_weights={bc}", "--policy.push_to_hub=false",
                               "--steps=0", "--env_eval_freq=1", f"--output_dir={run}", *common, *flags])  # fmt: skip
            else:
                seconds = float("nan")
            c = {"row": row, "seed": seed, "spec": str(run / CKPT), "flags": flags, "train_s": seconds, "frames": 0}
            keep_json(cell, {**c, **evaluate_all(str(run / CKPT), parts)})
        for row in phase_rows:
            start, flags = PHASES[row]
            warm = args.out / f"seed{seed}" / slug(start) / CKPT
            run, cell = args.out / f"seed{seed}" / slug(row), args.out / "cells" / f"{slug(row)}__s{seed}.json"
            if cell.is_file():
                continue
            print(f"seed {seed}: {row}", flush=True)
            if not finished(run, args.frames):
                shutil.rmtree(run, ignore_errors=True)
                aod(["train", "gail", f"--policy.path={warm}", f"--collector.total_frames={args.frames}", "--env_eval_freq=1000",
                     f"--output_dir={run}", *[c for c in common if not c.startswith("--policy.")], *flags])  # fmt: skip
            metrics = read_metrics(run)
            train = [r for r in metrics if r.get("kind") == "train"]
            val = [r for r in metrics if r.get("kind") == "val"]
            c = {"row": row, "seed": seed, "spec": str(run / CKPT), "flags": flags, "train_s": train[-1]["seconds"], "frames": train[-1]["frames"],
                 "val_sr": [v["sr"] for v in val], **{g: tail_mean(train, g) for g in GAUGES}}  # fmt: skip
            keep_json(cell, {**c, **evaluate_all(str(run / CKPT), parts)})
        ours = args.out / "cells" / f"ours__s{seed}.json"
        gail = args.out / f"seed{seed}" / slug(next(iter(PHASES))) / CKPT
        if args.ours and not ours.is_file() and (gail / "model.safetensors").is_file():
            print(f"seed {seed}: {OURS}", flush=True)
            keep_json(ours, {"row": OURS, "seed": seed, "spec": str(gail), **evaluate_all(str(gail), parts, memory=True)})
    print(table(args.out))


if __name__ == "__main__":
    main()
