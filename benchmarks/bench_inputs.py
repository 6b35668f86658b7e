"""Inputs beyond the paper's (issue 12): the target's distance from depth, its identity, and BC's history,
each on its own and all together, for BC and GAIL-AOD, with and without the CMG.

    .venv/bin/python benchmarks/bench_inputs.py [--demo runs/main1] [--out runs/bench_inputs] [--seeds 0 1 2]

Needs the main job's output (`bash scripts/main.sh runs/main1`: scans, the expert sample, its BC). Every
variant learns on the same frozen image encoder — the main job's BC encoder, as GAIL-AOD does there — so a
row differs from the paper's row only by its inputs: one dataset of that encoder's per-image features and
the CMG feature is exported once, BC variants are stock `lerobot-train` of `aod_bc` on it (the CMG
feature off: "+ CMG" is the memory of Algorithm 1 at evaluation), GAIL-AOD variants are the main job's
recipe (warm start by `lerobot-train` of `gail_aod`, then `aod train gail`). Each model is evaluated on
the KE and UE test scans with and without the CMG on the same task sequences; the table has SR, SPL,
APL, ADT and the failure reasons, where each input should act (`done_too_far` for the distance,
`max_steps` loops for the history).
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

from common import aod, demo_scans, evaluate, mean_std, train_lerobot

from aod_lerobot.datasets import export_dataset
from aod_lerobot.demo import DemoConfig

FAILURES = ("done_too_far", "done_without_target", "target_lost", "collision", "max_steps")
INPUTS = {
    "paper": [],
    "+ depth": ["--policy.use_distance=true"],
    "+ identity": ["--policy.use_identity=true"],
    "+ history": ["--policy.history=2"],
    "+ all": ["--policy.use_distance=true", "--policy.use_identity=true", "--policy.history=2"],
}
GAIL_INPUTS = {k: [f for f in v if "history" not in f] for k, v in INPUTS.items() if k != "+ history"}  # its LSTM is its history


def train_bc(feats: Path, out: Path, variant: str, seed: int, steps: int, encoder: Path) -> Path:
    run = out / "bc" / f"{slug(variant)}_seed{seed}"
    extra = [f"--policy.pretrained_backbone_weights={encoder}", "--policy.use_cmg_feature=false", *INPUTS[variant]]
    return train_lerobot("aod_bc", feats, "local/inputs", run, steps, 64, seed, extra)["ckpt"]


def train_gail(feats: Path, out: Path, variant: str, seed: int, cfg: DemoConfig, encoder: Path, scans_json: str) -> Path:
    d = out / "gail" / f"{slug(variant)}_seed{seed}"
    extra = [f"--policy.pretrained_backbone_weights={encoder}", f"--policy.lstm_hidden_size={cfg.gail_lstm}", *GAIL_INPUTS[variant]]
    warm = train_lerobot("gail_aod", feats, "local/inputs", d / "warm", cfg.gail_warm_steps, 64, seed, extra)["ckpt"]
    shutil.rmtree(d / "gail", ignore_errors=True)
    aod(["train", "gail", f"--policy.path={warm}", "--dataset.repo_id=local/inputs", f"--dataset.root={feats}", f"--env.scene_dirs={scans_json}",
         f"--steps={cfg.gail_steps}", "--env_eval_freq=0", f"--output_dir={d / 'gail'}", f"--seed={seed}", f"--feature_cache_dir={out / 'cache'}"])  # fmt: skip
    return d / "gail" / "checkpoints" / "last" / "pretrained_model"


def slug(variant: str) -> str:
    return variant.replace("+ ", "").replace(" ", "_")


def table(rows: dict[str, list[dict]], part: str) -> str:
    lines = [f"| {part.upper()} | SR | SPL | APL | ADT (ms) | " + " | ".join(FAILURES) + " |", "|" + "---|" * (5 + len(FAILURES))]
    for label, runs in rows.items():
        rs = [r[part] for r in runs]
        fails = [str(sum(r["failures"].get(k, 0) for r in rs)) for k in FAILURES]
        cells = [label, mean_std([r["sr"] for r in rs]), mean_std([r["spl"] for r in rs]), mean_std([r["apl"] for r in rs], 2),
                 mean_std([1000 * r["adt"] for r in rs], 2), *fails]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", type=Path, default=Path("runs/main1"))
    ap.add_argument("--out", type=Path, default=Path("runs/bench_inputs"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--tasks-per-scene", type=int, default=50)
    ap.add_argument("--bc-steps", type=int, default=DemoConfig().train_steps)
    ap.add_argument("--gail-seeds", type=int, nargs="*", default=None, help="seeds of the GAIL-AOD rows (default: --seeds)")
    args = ap.parse_args()
    demo, out = args.demo, args.out
    out.mkdir(parents=True, exist_ok=True)
    cfg = DemoConfig()
    ke, ue, scans_json = demo_scans(demo)
    encoder = demo / "bc" / "checkpoints" / "last" / "pretrained_model"
    feats = out / "features"
    t0 = time.perf_counter()
    export_dataset(demo / "expert" / "optimal_train_sample.jsonl", "local/inputs", feats, resolution=cfg.resolution, overwrite=True, cmg_feature=True,
                   image_features=str(encoder), images=False, feature_cache_dir=out / "cache", progress=False)  # fmt: skip
    print(f"feature dataset in {time.perf_counter() - t0:.1f} s")
    results: dict = {"bc": {}, "gail": {}, "seconds": {}}
    gail_seeds = args.seeds if args.gail_seeds is None else args.gail_seeds
    for family, variants, seeds in (("bc", INPUTS, args.seeds), ("gail", GAIL_INPUTS, gail_seeds)):
        for variant in variants:
            runs = []
            t0 = time.perf_counter()
            for seed in seeds:
                if family == "bc":
                    ckpt = train_bc(feats, out, variant, seed, args.bc_steps, encoder)
                else:
                    ckpt = train_gail(feats, out, variant, seed, cfg, encoder, scans_json)
                runs.append({f"{part}{'_cmg' if cmg else ''}": evaluate(str(ckpt), scans, args.tasks_per_scene, cmg=cmg)
                             for part, scans in (("ke", ke), ("ue", ue)) for cmg in (False, True)})  # fmt: skip
                print(f"{family} {variant} seed {seed}: " + ", ".join(f"{k} {v['sr']:.3f}" for k, v in runs[-1].items()), flush=True)
            results[family][variant] = runs
            results["seconds"][f"{family} {variant}"] = time.perf_counter() - t0
            (out / "results.json").write_text(json.dumps(results, indent=2, default=str))
    name = {"bc": "BC", "gail": "GAIL-AOD"}
    with_cmg = {"bc": "BC + CMG", "gail": "Ours"}
    print(f"\n## {args.tasks_per_scene} tasks per test scan; BC seeds {args.seeds}, GAIL-AOD seeds {gail_seeds} (mean ± std; failures summed over seeds)\n")
    for part in ("ke", "ue"):
        rows = {}
        for family in ("bc", "gail"):
            for cmg in (False, True):
                for variant, runs in results[family].items():
                    rows[f"{(with_cmg if cmg else name)[family]} {variant}"] = [{part: r[f"{part}_cmg" if cmg else part]} for r in runs]
        print(table(rows, part) + "\n")


if __name__ == "__main__":
    main()
