"""BC + DAgger with the exact expert against BC (issue 20), 3 training seeds, with and without the CMG.

    .venv/bin/python benchmarks/bench_dagger.py [--demo runs/demo] [--out runs/bench_dagger] [--seeds 0 1 2] \\
        [--iterations 20] [--updates 100] [--tasks-per-scene 200]

Needs the main job's output (`bash scripts/main.sh`): its scans and its BC checkpoint, the warm start
of every DAgger run (one BC for every seed, so the seeds are DAgger's: its rollouts, batches and the
evaluation's task sequences). Per seed: `aod train dagger` for `--iterations` iterations (4,096 frames
each on the batched env), then BC and BC + DAgger, each with and without the CMG, on the KE and UE test
scans, the same task sequences for every row of a seed. Prints SR / SPL / APL (mean ± std over seeds),
the failure reasons, and the validation curve against oracle labels and wall time; writes
`dagger.json` and `dagger_curve.png`.
"""

from __future__ import annotations

import argparse
import json
import shutil
from collections import Counter
from pathlib import Path

from common import aod, demo_scans, evaluate, mean_std

from aod_lerobot.rl.logging import read_metrics

CKPT = Path("checkpoints") / "last" / "pretrained_model"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", type=Path, default=Path("runs/demo"))
    ap.add_argument("--out", type=Path, default=Path("runs/bench_dagger"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--updates", type=int, default=100)
    ap.add_argument("--tasks-per-scene", default="200", help="tasks per test scan, or 'all'")
    args = ap.parse_args()
    tasks = args.tasks_per_scene if args.tasks_per_scene == "all" else int(args.tasks_per_scene)
    ke, ue, scans = demo_scans(args.demo)
    bc = args.demo / "bc" / CKPT
    rows: dict[str, list[dict]] = {}
    curves = {}
    for seed in args.seeds:
        run = args.out / f"seed{seed}"
        if not (run / CKPT / "model.safetensors").is_file():
            shutil.rmtree(run, ignore_errors=True)
            aod(["train", "dagger", f"--policy.path={bc}", f"--env.scene_dirs={scans}", f"--steps={args.iterations}", f"--seed={seed}",
                 f"--dagger.updates_per_iteration={args.updates}", f"--env_eval_freq={max(1, args.iterations // 5)}", "--eval_tasks_per_scene=20",
                 f"--save_freq={args.iterations}", f"--feature_cache_dir={args.demo / 'feature_cache'}", f"--output_dir={run}"])  # fmt: skip
        metrics = read_metrics(run)
        train = {r["step"]: r for r in metrics if r.get("kind") == "train"}
        curves[seed] = [(train.get(r["step"], {}).get("oracle_labels", 0), train.get(r["step"], {}).get("seconds", 0.0), r["sr"])
                        for r in metrics if r.get("kind") == "val"]  # fmt: skip
        for name, spec in (("BC", str(bc)), ("BC + DAgger", str(run / CKPT))):
            for cmg in (False, True):
                label = name + (" + CMG" if cmg else "")
                r: dict = {}
                for part, part_scans in (("ke", ke), ("ue", ue)):
                    s = evaluate(spec, part_scans, tasks, seed, cmg=cmg)
                    r.update({f"{part}_sr": s["sr"], f"{part}_spl": s["spl"], f"{part}_apl": s["apl"], f"{part}_failures": s["failures"]})
                rows.setdefault(label, []).append(r)
                print(json.dumps({"seed": seed, "row": label, **r}), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "dagger.json").write_text(json.dumps({"rows": rows, "curves": curves}, indent=2))
    print(f"\n## BC + DAgger ({len(args.seeds)} seeds, {args.iterations} iterations x 4,096 frames, {args.updates} updates each; "
          f"{args.tasks_per_scene} tasks per test scan)\n")  # fmt: skip
    print("| row | KE SR | KE SPL | KE APL | UE SR | UE SPL | UE APL | failures (all seeds, KE + UE) |")
    print("|---|---|---|---|---|---|---|---|")
    for label, rs in rows.items():
        fails = Counter()
        for r in rs:
            fails.update(r["ke_failures"])
            fails.update(r["ue_failures"])
        cells = [mean_std([r[f"{p}_{k}"] for r in rs], 3 if k != "apl" else 2) for p in ("ke", "ue") for k in ("sr", "spl", "apl")]
        print(f"| {label} | {' | '.join(cells)} | {', '.join(f'{k} {v}' for k, v in fails.most_common())} |")
    print("\nvalidation SR (train scans) against oracle labels and seconds, per seed:")
    for seed, c in curves.items():
        print(f"- seed {seed}: " + ", ".join(f"{labels:,} labels / {sec:.0f} s: {sr:.2f}" for labels, sec, sr in c))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
        for seed, c in curves.items():
            axes[0].plot([x[0] for x in c], [x[2] for x in c], marker="o", label=f"seed {seed}")
            axes[1].plot([x[1] for x in c], [x[2] for x in c], marker="o", label=f"seed {seed}")
        axes[0].set_xlabel("oracle labels")
        axes[1].set_xlabel("seconds")
        for ax in axes:
            ax.set_ylabel("validation SR")
            ax.legend()
        fig.tight_layout()
        fig.savefig(args.out / "dagger_curve.png", dpi=100)
    except ImportError:  # pragma: no cover
        pass


if __name__ == "__main__":
    main()
