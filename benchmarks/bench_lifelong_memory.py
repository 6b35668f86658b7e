"""What memory adds to a policy the longer it works in a home (issue 27): each policy alone, behind
Algorithm 1 as published, behind the lifelong memory's failure vetoes alone, and behind the whole
lifelong memory (vetoes + plans on the robot's own map), on every task of the main job's test scans.

    .venv/bin/python benchmarks/bench_lifelong_memory.py --policy BC/0=runs/main1/bc/checkpoints/last/pretrained_model \
        [--policy Expert/0=expert] [--demo runs/main1] [--out runs/bench_lifelong] [--modes none paper failures lifelong] \
        [--parts ke ue] [--tasks-per-scene all]
    .venv/bin/python benchmarks/bench_lifelong_memory.py --out runs/bench_lifelong --table    # the table and plot of what is there

`--policy LEARNER/SEED=SPEC`: SPEC a saved lerobot policy (`.../pretrained_model`) or expert/random/forward.
Each (policy, mode, part) is one cell kept in `OUT/cells/` as it finishes (several processes can share an
OUT; a second call skips what is there). A cell keeps, per scan, each task's outcome and whether a veto
fired, in sequence order, so that outcome changes against the policy alone and the learning curves come
from the kept files.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from common import demo_scans, keep_json, mean_std

from aod_lerobot.eval import run_long_term
from aod_lerobot.eval.agents import make_eval_agent
from aod_lerobot.eval.known_env import carry_memories
from aod_lerobot.reproduce.steps import outcome_sequences

MODES = {
    "none": "the policy alone",
    "paper": "Algorithm 1 (as published)",
    "failures": "+ failure memory (vetoes)",
    "lifelong": "+ map planning (the lifelong memory)",
}


def _cell_path(out: Path, name: str, mode: str, part: str) -> Path:
    return out / "cells" / f"{name.replace('/', '_s')}__{mode}__{part}.json"


def run_cell(spec: str, mode: str, scans: list[Path], tasks: int | str, carry_from: Path | None = None) -> dict:
    """One evaluation; `carry_from`: each KE scan starts from the memory this agent built over every task of
    its home's scan 1 there (`eval.known_env`: the objects moved since)."""
    agent, res = make_eval_agent(spec, 0, memory=mode != "none", mode="paper" if mode in ("none", "paper") else "lifelong",
                                 map_plans=mode != "failures")  # fmt: skip
    t0 = time.perf_counter()
    if carry_from is not None:
        carry_memories(agent, scans, carry_from, tasks_per_scene=tasks, seed=0, resolution=res, progress=True)
    summary, results = run_long_term(agent, scans, tasks_per_scene=tasks, seed=0, resolution=res, progress=True)
    seconds = time.perf_counter() - t0
    per_scan = outcome_sequences(results)
    keep = {k: summary[k] for k in ("sr", "spl", "apl", "adt", "tasks", "failures", "memory_share", "branch_share", "tasks_with_veto", "sr_first_quarter",
                                    "sr_last_quarter")}  # fmt: skip
    return {**keep, "seconds": seconds, "decisions": sum(len(r.branches) for r in results), "per_scan": per_scan}


def load_cells(out: Path) -> dict[tuple[str, str, str, str], dict]:
    cells = {}
    for f in sorted((out / "cells").glob("*.json")):
        c = json.loads(f.read_text())
        cells[(c["learner"], c["seed"], c["mode"], c["part"])] = c
    return cells


def _quarter(s: str, last: bool) -> list[int]:
    n = len(s)
    return [int(c) for i, c in enumerate(s) if (i >= 3 * n / 4 if last else i < n / 4)]


def table(cells: dict) -> str:
    head = ("| learner | memory | KE SR | UE SR | Δ SR vs alone (KE, UE) | SR first quarter | SR last quarter | SPL | APL | memory share | "
            "worst scan Δ | veto changed (→ success / → failure) | seeds | eval s per 1k tasks |")  # fmt: skip
    lines = [head, "|" + "---|" * 14]
    learners = sorted({k[0] for k in cells})
    for learner in learners:
        for mode in MODES:
            seeds = sorted({k[1] for k in cells if k[0] == learner and k[2] == mode and all((learner, k[1], mode, p) in cells for p in ("ke", "ue"))})
            if not seeds:
                continue
            row = {p: [cells[(learner, s, mode, p)] for s in seeds] for p in ("ke", "ue")}
            delta, worst, changed_up, changed_down, first, last = {"ke": [], "ue": []}, [], 0, 0, [], []
            for s in seeds:
                f, la = [], []
                for p in ("ke", "ue"):
                    c = cells[(learner, s, mode, p)]
                    alone = cells.get((learner, s, "none", p))
                    if alone is not None:
                        delta[p].append(c["sr"] - alone["sr"])
                    for scan, seq in c["per_scan"].items():
                        f += _quarter(seq["success"], False)
                        la += _quarter(seq["success"], True)
                        if alone is not None:
                            base = alone["per_scan"][scan]["success"]
                            worst.append(np.mean([int(x) for x in seq["success"]]) - np.mean([int(x) for x in base]))
                            for got, was, veto in zip(seq["success"], base, seq["veto"], strict=True):
                                if veto == "1" and got != was:
                                    changed_up += got == "1"
                                    changed_down += got == "0"
                first.append(np.mean(f))
                last.append(np.mean(la))
            seconds = [c["seconds"] / c["tasks"] * 1000 for p in ("ke", "ue") for c in row[p]]
            cells_ = [
                learner, MODES[mode], mean_std([c["sr"] for c in row["ke"]]), mean_std([c["sr"] for c in row["ue"]]),
                f"{mean_std(delta['ke'], sign=True)}, {mean_std(delta['ue'], sign=True)}" if delta["ke"] and mode != "none" else "-",
                mean_std(first), mean_std(last), mean_std([(a["spl"] + b["spl"]) / 2 for a, b in zip(row["ke"], row["ue"], strict=True)]),
                mean_std([(a["apl"] + b["apl"]) / 2 for a, b in zip(row["ke"], row["ue"], strict=True)], 2),
                mean_std([(a["memory_share"] + b["memory_share"]) / 2 for a, b in zip(row["ke"], row["ue"], strict=True)]),
                f"{min(worst):+.3f}" if worst and mode != "none" else "-",
                f"{changed_up} / {changed_down}" if mode in ("failures", "lifelong") else "-", str(len(seeds)), f"{np.mean(seconds):.0f}",
            ]  # fmt: skip
            lines.append("| " + " | ".join(cells_) + " |")
    return "\n".join(lines)


def carried_table(cells: dict) -> str:
    """KE with a fresh memory against KE starting from scan 1's memory (the objects moved since): what a
    stale veto or plan costs, against the policy alone."""
    lines = ["| learner | memory | KE SR alone | KE SR, fresh memory | KE SR, memory of scan 1 | Δ vs alone | worst scan Δ | seeds |", "|" + "---|" * 8]
    for learner in sorted({k[0] for k in cells}):
        for mode in ("paper", "failures", "lifelong"):
            seeds = [s for (lr, s, m, p) in cells if lr == learner and m == mode and p == "ke_carried" and (learner, s, "none", "ke") in cells]
            if not seeds:
                continue
            alone = [cells[(learner, s, "none", "ke")] for s in seeds]
            carried = [cells[(learner, s, mode, "ke_carried")] for s in seeds]
            fresh = [cells[(learner, s, mode, "ke")]["sr"] for s in seeds if (learner, s, mode, "ke") in cells]
            worst = min(np.mean([int(x) for x in c["per_scan"][scan]["success"]]) - np.mean([int(x) for x in a["per_scan"][scan]["success"]])
                        for c, a in zip(carried, alone, strict=True) for scan in c["per_scan"])  # fmt: skip
            delta = mean_std([c["sr"] - a["sr"] for c, a in zip(carried, alone, strict=True)], sign=True)
            lines.append(f"| {learner} | {MODES[mode]} | {mean_std([a['sr'] for a in alone])} | {mean_std(fresh)} | {mean_std([c['sr'] for c in carried])} | "
                         f"{delta} | {worst:+.3f} | {len(seeds)} |")  # fmt: skip
    return "\n".join(lines)


def plot(cells: dict, out: Path, windows: int = 20) -> Path:
    """SR along the task sequence (each scan's sequence cut into `windows` equal parts, pooled over scans and
    seeds, KE and UE together, each with a fresh memory): the long-term learning curve per learner and memory."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    learners = sorted({k[0] for k in cells})
    fig, axes = plt.subplots(1, len(learners), figsize=(5 * len(learners), 3.8), squeeze=False)
    for ax, learner in zip(axes[0], learners, strict=True):
        for mode, label in MODES.items():
            hits, counts = np.zeros(windows), np.zeros(windows)
            for (lr, _, m, part), c in cells.items():
                if lr != learner or m != mode or part not in ("ke", "ue"):  # fresh memories only: every mode has these parts
                    continue
                for seq in c["per_scan"].values():
                    s = np.array([int(x) for x in seq["success"]])
                    w = np.minimum((np.arange(len(s)) * windows) // len(s), windows - 1)
                    np.add.at(hits, w, s)
                    np.add.at(counts, w, 1)
            if counts.sum():
                ax.plot((np.arange(windows) + 0.5) / windows, hits / np.maximum(counts, 1), "-o", ms=3, label=label)
        ax.set_title(learner)
        ax.set_xlabel("position in each scan's task sequence")
        ax.set_ylabel("SR")
        ax.set_ylim(0, 1.02)
        ax.legend(fontsize=7)
    path = out / "lifelong_learning_curve.png"
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demo", type=Path, default=Path("runs/main1"))
    ap.add_argument("--out", type=Path, default=Path("runs/bench_lifelong"))
    ap.add_argument("--policy", action="append", default=[], help="LEARNER/SEED=SPEC")
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES))
    ap.add_argument("--parts", nargs="+", default=["ke", "ue"], choices=["ke", "ue", "ke_carried"],
                    help="ke_carried: KE with each scan's memory carried from every task of its home's scan 1 (not for mode none)")  # fmt: skip
    ap.add_argument("--tasks-per-scene", default="all")
    ap.add_argument("--table", action="store_true", help="only print the table and draw the plot of the kept cells")
    args = ap.parse_args()
    tasks = args.tasks_per_scene if args.tasks_per_scene == "all" else int(args.tasks_per_scene)
    ke, ue, _ = demo_scans(args.demo)
    for item in [] if args.table else args.policy:
        name, spec = item.split("=", 1)
        learner, seed = name.split("/", 1)
        for mode in args.modes:
            for part in args.parts:
                path = _cell_path(args.out, name, mode, part)
                if path.is_file() or (part == "ke_carried" and mode == "none"):
                    continue
                print(f"{name} {mode} {part}", flush=True)
                carry = args.demo / "scenes" if part == "ke_carried" else None
                cell = {"learner": learner, "seed": seed, "mode": mode, "part": part, "spec": spec, "tasks_per_scene": tasks,
                        **run_cell(spec, mode, ue if part == "ue" else ke, tasks, carry)}  # fmt: skip
                keep_json(path, cell)
                print(f"  SR {cell['sr']:.3f} (first quarter {cell['sr_first_quarter']:.3f}, last {cell['sr_last_quarter']:.3f}), "
                      f"memory share {cell['memory_share']:.3f}, {cell['seconds']:.0f} s", flush=True)  # fmt: skip
    cells = load_cells(args.out)
    print(table(cells))
    print()
    print(carried_table(cells))
    if cells:
        print(f"plot: {plot(cells, args.out)}")


if __name__ == "__main__":
    main()
