"""Test SR against training steps: a kept study's `bc` row evaluated at each checkpoint its lerobot-train
saved (every 1,000 steps in `aod reproduce`), on the same scans and task sequences as the study's own
evaluation of the last one.

`aod_bc` trains at a constant learning rate (no scheduler), so the checkpoint at step k is what a k-step
training of the same seed would have saved: one training gives the whole curve. The question it answers
is where test SR stops rising: whether a row is under-trained (more steps lift the test parts), over-trained
(test SR peaks and falls while train-scan SR rises: early stopping would pay) or flat.

    .venv/bin/python benchmarks/bench_checkpoint_curve.py --study many_homes_64 --row "BC with depth" --seeds 0 \
        --steps 1000 2000 4000 8000 12000 16000 --out docs/generalisation/checkpoint_curve

Each cell (study, row, seed, step, part) is written to `OUT/cells/` as it finishes and is read back on a
rerun, so an interrupted run goes on where it stopped. The last checkpoint's cell must equal the study's
kept record on the test parts (same policy, tasks and seed): the script says where it does not.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import torch
from common import checkpoints, kept_sr, save_figure
from tqdm import tqdm

from aod_lerobot.atomic import write_text
from aod_lerobot.eval.agents import make_eval_agent
from aod_lerobot.eval.batched import run_batched
from aod_lerobot.reproduce.profile import plan_file
from aod_lerobot.reproduce.steps import scans_of, slug
from aod_lerobot.reproduce.study import load_study

PARTS = ("train", "ke", "ue")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--study", nargs="+", default=[], help="kept studies (configs/reproduce/NAME.json), each with the row")
    ap.add_argument("--row", help="the bc row of each study to follow (required unless --table)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--steps", type=int, nargs="*", default=None, help="checkpoint steps (default: every saved one)")
    ap.add_argument("--work", type=Path, default=Path("runs/reproduce"), help="where the studies ran (WORK/<study>)")
    ap.add_argument("--train-tasks", type=int, default=None, help="tasks per train scan (default: the study's own sample size)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (leave the other core to a training beside it)")
    ap.add_argument("--out", type=Path, default=Path("docs/generalisation/checkpoint_curve"))
    ap.add_argument("--table", action="store_true", help="only write the table and figure from the kept cells")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    cells = args.out / "cells"
    cells.mkdir(parents=True, exist_ok=True)
    if not args.table:
        if not args.row or not args.study:
            ap.error("--study and --row are required unless --table")
        for name in args.study:
            run_study(name, args, cells)
    write_summary(args, cells)


def run_study(name: str, args: argparse.Namespace, cells: Path) -> None:
    study = load_study(plan_file(name))
    row = study.row(args.row)
    if row.train != "bc":
        raise SystemExit(f"{study.source}: row {args.row!r} is a {row.train} row; the curve follows a bc row's lerobot-train checkpoints")
    out = args.work / name
    loaded: dict = {}  # decoded scans, kept across checkpoints
    for seed in args.seeds:
        run = out / f"seed{seed}" / slug(row.row)
        if not run.is_dir():
            print(f"{name} seed {seed}: {run} missing, skipped")
            continue
        ckpts = checkpoints(run, args.steps)
        todo = [(step, part) for step in ckpts for part in PARTS if not (cells / _cell_name(name, row.row, seed, step, part)).is_file()]
        for step, part in tqdm(todo, desc=f"{name} seed{seed}", unit="cell"):
            agent, res = make_eval_agent(str(ckpts[step]), seed, resolution=study.resolution)
            tasks = (args.train_tasks or study.train_tasks_per_scene) if part == "train" else study.tasks_per_scene
            t0 = time.perf_counter()
            summary, _ = run_batched(agent, scans_of(out, study, part), tasks_per_scene=tasks, seed=seed, resolution=res, progress=False, loaded=loaded)
            cell = {"study": name, "row": row.row, "seed": seed, "step": step, "part": part, "tasks_per_scene": tasks, "sr": summary["sr"],
                    "tasks": summary["tasks"], "failures": summary["failures"], "seconds": time.perf_counter() - t0,
                    "train_samples": step * row.batch_size, "final_step": row.steps}  # fmt: skip
            write_text(cells / _cell_name(name, row.row, seed, step, part), json.dumps(cell, indent=1))


def _cell_name(study: str, row: str, seed: int, step: int, part: str) -> str:
    return f"{study}__{slug(row)}__seed{seed}__{step:06d}__{part}.json"


def write_summary(args: argparse.Namespace, cells: Path) -> None:
    rows = [json.loads(p.read_text()) for p in sorted(cells.glob("*.json"))]
    by_seed: dict[str, dict[int, dict[str, dict[int, float]]]] = {}
    for c in rows:  # one series per study's row
        by_seed.setdefault(f"{c['study']}: {c['row']}", {}).setdefault(c["step"], {}).setdefault(c["part"], {})[c["seed"]] = c["sr"]
    series = {st: {step: {part: list(v.values()) for part, v in parts.items()} for step, parts in steps.items()} for st, steps in by_seed.items()}
    lines = ["| study: row | step | seeds | train-scan SR | KE SR | UE SR | gap (train − UE) |", "|---|---|---|---|---|---|---|"]
    for study, by_step in by_seed.items():
        for step, parts in sorted(by_step.items()):
            n = min(len(parts.get(p, {})) for p in PARTS)
            cell = [_ms(list(parts.get(p, {}).values())) for p in PARTS]
            both = sorted(set(parts.get("train", {})) & set(parts.get("ue", {})))
            gap = _ms([parts["train"][x] - parts["ue"][x] for x in both])
            lines.append(f"| {study} | {step:,} | {n} | {' | '.join(cell)} | {gap} |")
    checks = []
    for c in rows:
        kept = kept_sr(c["study"], c["seed"], c["row"], c["part"], c["tasks_per_scene"])
        if kept is not None and c["step"] == c.get("final_step"):  # the checkpoint the study evaluated itself
            checks.append({"study": c["study"], "seed": c["seed"], "part": c["part"], "curve": c["sr"], "kept": kept, "equal": abs(c["sr"] - kept) < 1e-9})
    summary = {"command": "benchmarks/bench_checkpoint_curve.py", "cells": len(rows), "checks_against_kept_records": checks,
               "table": lines}  # fmt: skip
    write_text(args.out / "checkpoint_curve.json", json.dumps(summary, indent=1))
    write_text(args.out / "checkpoint_curve.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    for c in checks:
        if not c["equal"]:
            print(f"NOTE {c['study']} seed {c['seed']} {c['part']}: last checkpoint {c['curve']:.4f} against the kept record {c['kept']:.4f}")
    _plot(series, args.out / "checkpoint_curve.png")


def _ms(xs: list[float]) -> str:
    if not xs:
        return "-"
    return f"{statistics.mean(xs):.3f}" + (f" ± {statistics.stdev(xs):.3f}" if len(xs) > 1 else "")


def _plot(series: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), sharey=True)
    for ax, part in zip(axes, PARTS, strict=True):
        for study, by_step in series.items():
            steps = [s for s in sorted(by_step) if by_step[s].get(part)]
            means = [statistics.mean(by_step[s][part]) for s in steps]
            sds = [statistics.stdev(by_step[s][part]) if len(by_step[s][part]) > 1 else 0.0 for s in steps]
            ax.errorbar(steps, means, yerr=sds, marker="o", capsize=3, label=study)
        ax.set_title({"train": "train scans (sample)", "ke": "KE: train homes, objects moved", "ue": "UE: unseen homes"}[part])
        ax.set_xlabel("lerobot-train steps (batch 64)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("SR")
    axes[0].legend(fontsize=8)
    fig.suptitle("SR at each saved checkpoint of one training (mean ± std over seeds)")
    save_figure(fig, path)


if __name__ == "__main__":
    main()
