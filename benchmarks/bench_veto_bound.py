"""What a perfect judge of a move's outcome would give a policy: a kept study's row evaluated again on the same
scans and task sequences, each decision's vetoed actions read from the scan's tables, the policy taking its best
other action (`eval.batched.losing_moves`, `dooming_moves`).

- `none`: the row as the study evaluated it (checked equal to the kept record);
- `feasible`: no move the feasible-move mask rules out (the policy's own input; the reference of the camera's
  view veto, `aod eval --view-veto`, which vetoes those too);
- `losing`: no move that collides or loses the target at once: the one-step outcome the move-outcome head
  (`--policy.move_outcome_loss`) learns to predict, judged without error;
- `dooming`: nor a move into a state from which no path reaches a goal with the target in view throughout.

These are bounds, not learners: they read what no camera sees. What they answer is how much of a row's
test-home deficit is the view-keeping judgement (a veto of the losing moves, learned or geometric, can at most
give `losing`), and what is left when that judgement is perfect (the policy's sense of where the target is).

    .venv/bin/python benchmarks/bench_veto_bound.py --study many_homes_4 \
        --row "BC with depth, done from the distance, 8,000 steps" --seeds 0 1 2 --out docs/generalisation/veto_bound

Each cell (seed, veto, part) is written to `OUT/cells/` as it finishes and read back on a rerun.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch
from common import kept_sr, mean_std
from tqdm import tqdm

from aod_lerobot.atomic import atomic_path, write_text
from aod_lerobot.eval.agents import make_eval_agent
from aod_lerobot.eval.batched import dooming_moves, infeasible_moves, losing_moves, run_batched
from aod_lerobot.reproduce.profile import plan_file
from aod_lerobot.reproduce.steps import CHECKPOINT, scans_of, slug
from aod_lerobot.reproduce.study import load_study

VETOES = {"none": None, "feasible": infeasible_moves, "losing": losing_moves, "dooming": dooming_moves}
PARTS = ("train", "ke", "ue")
KINDS = ("target_lost", "max_steps", "collision", "done_too_far", "done_without_target")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--study", required=True, help="a kept study (configs/reproduce/NAME.json) with the row")
    ap.add_argument("--row", required=True, help="the row whose policy is evaluated (a bc or gail row)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--vetoes", nargs="+", choices=list(VETOES), default=list(VETOES))
    ap.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS))
    ap.add_argument("--work", type=Path, default=Path("runs/reproduce"), help="where the study ran (WORK/<study>)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (leave the other core to a run beside it)")
    ap.add_argument("--out", type=Path, default=Path("docs/generalisation/veto_bound"))
    ap.add_argument("--table", action="store_true", help="only write the table and figure from the kept cells")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    cells = args.out / "cells"
    cells.mkdir(parents=True, exist_ok=True)
    study = load_study(plan_file(args.study))
    row = study.row(args.row)
    if not args.table:
        run_cells(study, row.row, args, cells)
    write_summary(study.profile, row.row, cells, args.out)


def run_cells(study: object, row: str, args: argparse.Namespace, cells: Path) -> None:
    out = args.work / study.profile
    loaded: dict = {}  # decoded scans, kept across seeds and vetoes
    todo = [(s, v, p) for s in args.seeds for p in args.parts for v in args.vetoes if not (cells / _cell_name(study.profile, row, s, v, p)).is_file()]
    for seed, veto, part in tqdm(todo, desc="cells", unit="cell"):
        ckpt = out / f"seed{seed}" / slug(row) / CHECKPOINT
        if not ckpt.is_dir():
            raise SystemExit(f"{ckpt}: missing (was the row of seed {seed} trained on this machine, in {out}?)")
        agent, res = make_eval_agent(str(ckpt), seed, resolution=study.resolution)
        tasks = study.train_tasks_per_scene if part == "train" else study.tasks_per_scene
        t0 = time.perf_counter()
        summary, _ = run_batched(agent, scans_of(out, study, part), tasks_per_scene=tasks, seed=seed, resolution=res, progress=False, loaded=loaded,
                                 veto=VETOES[veto])  # fmt: skip
        cell = {"study": study.profile, "row": row, "seed": seed, "veto": veto, "part": part, "tasks_per_scene": tasks, "sr": summary["sr"],
                "spl": summary.get("spl"), "apl": summary.get("apl"), "tasks": summary["tasks"], "failures": summary["failures"],
                "seconds": time.perf_counter() - t0}  # fmt: skip
        write_text(cells / _cell_name(study.profile, row, seed, veto, part), json.dumps(cell, indent=1))


def _cell_name(study: str, row: str, seed: int, veto: str, part: str) -> str:
    return f"{study}__{slug(row)}__seed{seed}__{veto}__{part}.json"


def write_summary(study: str, row: str, cells: Path, out: Path) -> None:
    found = [json.loads(p.read_text()) for p in sorted(cells.glob(f"{study}__{slug(row)}__*.json"))]
    got = {(c["seed"], c["veto"], c["part"]): c for c in found}
    seeds = sorted({c["seed"] for c in found})
    vetoes = [v for v in VETOES if any(c["veto"] == v for c in found)]
    lines = [f"`{study}`, row “{row}”, seeds {', '.join(map(str, seeds))}; every task of the test scans",
             "", "| veto | train-scan SR | KE SR | UE SR | Δ vs none (mean of KE and UE), per seed | UE failures (seeds pooled) |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    summary: dict = {"study": study, "row": row, "seeds": seeds, "rows": {}, "checks_against_kept_records": []}
    for v in vetoes:
        sr = {p: [got[(s, v, p)]["sr"] for s in seeds if (s, v, p) in got] for p in PARTS}
        both = [s for s in seeds if all((s, x, p) in got for x in ("none", v) for p in ("ke", "ue"))]
        delta = [(got[(s, v, "ke")]["sr"] + got[(s, v, "ue")]["sr"] - got[(s, "none", "ke")]["sr"] - got[(s, "none", "ue")]["sr"]) / 2 for s in both]
        fails: dict[str, int] = {}
        for s in seeds:
            for k, n in got.get((s, v, "ue"), {}).get("failures", {}).items():
                fails[k] = fails.get(k, 0) + n
        per_seed = ", ".join(f"{d:+.3f}" for d in delta)
        cell_delta = f"{mean_std(delta, sign=True)} ({per_seed})" if delta and v != "none" else "-"
        failures = ", ".join(f"{k} {fails[k]}" for k in KINDS if fails.get(k))
        lines.append(f"| {v} | {mean_std(sr['train'])} | {mean_std(sr['ke'])} | {mean_std(sr['ue'])} | {cell_delta} | {failures} |")
        summary["rows"][v] = {"sr": sr, "delta_vs_none": delta, "ue_failures": fails}
    for (s, v, p), c in sorted(got.items()):
        if v == "none" and (kept := kept_sr(study, s, row, p, c["tasks_per_scene"])) is not None:
            summary["checks_against_kept_records"].append({"seed": s, "part": p, "here": c["sr"], "kept": kept, "equal": abs(c["sr"] - kept) < 1e-9})
    summary["seconds"] = sum(c["seconds"] for c in found)
    summary["table"] = lines
    write_text(out / "veto_bound.json", json.dumps(summary, indent=1))
    write_text(out / "veto_bound.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    for c in summary["checks_against_kept_records"]:
        if not c["equal"]:
            print(f"NOTE seed {c['seed']} {c['part']}: {c['here']:.4f} here against the kept record {c['kept']:.4f}")
    _plot(summary, vetoes, out / "veto_bound.png")


def _plot(summary: dict, vetoes: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8))
    width = 0.8 / max(1, len(vetoes))
    for k, v in enumerate(vetoes):
        sr = summary["rows"][v]["sr"]
        xs = [i + k * width for i in range(len(PARTS))]
        means = [sum(sr[p]) / len(sr[p]) if sr[p] else float("nan") for p in PARTS]
        a.bar(xs, means, width, label=v)
        fails = summary["rows"][v]["ue_failures"]
        b.bar([i + k * width for i in range(len(KINDS))], [fails.get(x, 0) for x in KINDS], width, label=v)
    a.set_xticks([i + 0.4 - width / 2 for i in range(len(PARTS))], ["train scans", "KE", "UE"])
    a.set_ylabel("SR (mean over seeds)")
    a.set_ylim(0, 1)
    a.legend(title="veto", fontsize=8)
    b.set_xticks([i + 0.4 - width / 2 for i in range(len(KINDS))], [k.replace("_", " ") for k in KINDS], rotation=20, fontsize=8)
    b.set_ylabel("UE failures, seeds pooled")
    fig.suptitle(f"{summary['study']}: {summary['row']} with a perfect judge of each move's outcome")
    fig.tight_layout()
    with atomic_path(path, keep_suffix=True) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
