"""What bounds SR in homes a policy never saw (issue 26): the paper's BC against the image-free reference
(the box, the feasible moves and the distance, no image), each with and without the distance, on the
same data, 3 training seeds, every task of the test scans, the train scans' SR beside.

    .venv/bin/python benchmarks/bench_generalisation.py [--demo runs/main1] [--out runs/bench_generalisation]
        [--seeds 0 1 2] [--variants ...] [--tasks-per-scene all] [--train-tasks-per-scene 200]

Needs the main job's output (`bash scripts/main.sh runs/main1`: its scans and its LeRobot dataset). Every
variant is stock `lerobot-train` of `aod_bc` on the main job's dataset with the main job's recipe (its
steps, batch 64), so a row differs from "paper" only by the inputs it reads. Runs go seed by seed and are
kept in `OUT/results.json` as they finish; a second call skips what is there (a session too short for all
of it goes on in the next). Besides SR, each test evaluation keeps the geometry of its failures
(`aod_lerobot.eval.analysis`): the move that lost the target and where the box stood before it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from common import aod, demo_scans, keep_json, mean_std, train_lerobot

from aod_lerobot.demo import DemoConfig
from aod_lerobot.eval.agents import LeRobotAgent, make_eval_agent
from aod_lerobot.eval.analysis import action_probability_by_box, decision_accuracy, failure_geometry
from aod_lerobot.eval.batched import run_batched

VARIANTS = {
    "paper": [],
    "+ depth": ["--policy.use_distance=true"],
    "image-free": ["--policy.use_image=false"],
    "image-free + depth": ["--policy.use_image=false", "--policy.use_distance=true"],
    "+ depth + shift": ["--policy.use_distance=true", "--policy.random_shift=4"],  # random shifts of up to 4 of 80x45 pixels
    "+ depth + lerobot transforms": ["--policy.use_distance=true", "--dataset.image_transforms.enable=true"],  # lerobot's colour jitter and sharpness
    # The label is every action the exact expert finds optimal, not the trajectory's pick among ties.
    "paper + optimal set": ["--policy.optimal_set_loss=true"],
    "+ depth + optimal set": ["--policy.use_distance=true", "--policy.optimal_set_loss=true"],
}
# Variants that train on the main job's episodes exported again with the exact expert's optimal actions.
OPTIMAL_SET = {v for v, flags in VARIANTS.items() if "--policy.optimal_set_loss=true" in flags}
FAILURES = ("done_too_far", "done_without_target", "target_lost", "collision", "max_steps")


def evaluate(ckpt: Path, scans: list[Path], tasks: int | str, geometry: bool) -> dict:
    # The batched env: the harness's outcomes task by task (tests/test_batched_eval.py), ~10x faster.
    agent, res = make_eval_agent(str(ckpt), 0)
    summary, results = run_batched(agent, scans, tasks_per_scene=tasks, seed=0, resolution=res, progress=True)
    keep = {k: summary[k] for k in ("sr", "spl", "apl", "tasks", "failures")}
    if geometry:
        keep["geometry"] = failure_geometry(results, scans)
    return keep


def add_policy_measures(row: dict, ckpt: Path, parts: dict[str, list[Path]]) -> None:
    """The measures of a trained policy a row lacks, with one agent: P(forward) by the box's offset from the
    image centre beside the expert's (train and unseen homes), and the per-decision accuracy against the
    exact expert (task starts: a move; goal states: done) per part."""
    if "box_sensitivity" in row and "decisions" in row:
        return
    agent = LeRobotAgent(ckpt)
    if "box_sensitivity" not in row:
        row["box_sensitivity"] = {part: action_probability_by_box(agent, parts[part], n_states=150) for part in ("train", "ue")}
    if "decisions" not in row:
        row["decisions"] = {part: decision_accuracy(agent, scans, n_states=200) for part, scans in parts.items()}


def decision_table(results: dict) -> str:
    lines = ["| inputs | move: train | move: KE | move: UE | done: train | done: KE | done: UE |", "|---|---|---|---|---|---|---|"]
    for variant, runs in results.items():
        rows = [r["decisions"] for r in runs.values() if "decisions" in r]
        if rows:
            cells = [mean_std([r[p][k]["accuracy"] for r in rows]) for k in ("move", "done") for p in ("train", "ke", "ue")]
            lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def sensitivity_table(results: dict) -> str:
    lines = ["| inputs | homes | " + " | ".join(f"offset {b}" for b in BINS) + " |", "|---|---|" + "---|" * len(BINS)]
    for variant, runs in results.items():
        rows = [r["box_sensitivity"] for r in runs.values() if "box_sensitivity" in r]
        for part in ("train", "ue") if rows else ():
            cells = []
            for b in BINS:
                got = [r[part][b] for r in rows if b in r[part]]
                n = sum(g["states"] for g in got)
                pol = sum(g["policy"] * g["states"] for g in got) / n if n else float("nan")
                exp = sum(g["expert"] * g["states"] for g in got) / n if n else float("nan")
                cells.append(f"{pol:.2f} / {exp:.2f}")
            lines.append(f"| {variant} | {part} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


BINS = ("0.0-0.1", "0.1-0.2", "0.2-0.3", "0.3-0.4", "0.4-0.5")


def table(results: dict) -> str:
    head = "| inputs | train-scan SR | KE SR | UE SR | gap (train − UE) | seeds | train s | " + " | ".join(f"UE {f}" for f in FAILURES) + " |"
    lines = [head, "|" + "---|" * (7 + len(FAILURES))]
    for variant, runs in results.items():
        if not runs:
            continue
        runs = list(runs.values())
        sr = {p: [r[p]["sr"] for r in runs] for p in ("train", "ke", "ue")}
        gap = [r["train"]["sr"] - r["ue"]["sr"] for r in runs]
        fails = [str(sum(r["ue"]["failures"].get(f, 0) for r in runs)) for f in FAILURES]
        cells = [variant, mean_std(sr["train"]), mean_std(sr["ke"]), mean_std(sr["ue"]), mean_std(gap), str(len(runs)),
                 f"{sum(r['train_seconds'] for r in runs) / len(runs):.0f}", *fails]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def lost_table(results: dict) -> str:
    lines = ["| inputs | part | target_lost | by forward | box at the edge before the move |", "|---|---|---|---|---|"]
    for variant, runs in results.items():
        for part in ("ke", "ue"):
            lost = [r[part]["geometry"]["target_lost"] for r in runs.values()]
            n = sum(sum(x["by_action"].values()) for x in lost)
            if not n:
                continue
            fwd = sum(x["by_action"].get("forward", 0) for x in lost)
            edge = sum(x["by_box_before"].get("edge", 0) for x in lost)
            lines.append(f"| {variant} | {part.upper()} | {n} | {fwd} ({fwd / n:.0%}) | {edge} ({edge / n:.0%}) |")
    return "\n".join(lines)


def plot(results: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_sr, ax_loss) = plt.subplots(1, 2, figsize=(11, 4))
    names = [v for v in results if results[v]]
    for k, part in enumerate(("train", "ke", "ue")):
        means = [sum(r[part]["sr"] for r in results[v].values()) / len(results[v]) for v in names]
        ax_sr.bar([i + 0.27 * (k - 1) for i in range(len(names))], means, width=0.27, label=part.upper() if part != "train" else "train scans")
    ax_sr.set_xticks(range(len(names)), names, rotation=15)
    ax_sr.set_ylabel("SR (mean over seeds)")
    ax_sr.set_ylim(0, 1)
    ax_sr.legend()
    for v in names:
        for seed, r in results[v].items():
            if r["loss_curve"]:
                steps, loss = zip(*r["loss_curve"], strict=True)
                ax_loss.plot(steps, loss, label=f"{v} (seed {seed})", alpha=0.7)
    ax_loss.set_xlabel("lerobot-train step")
    ax_loss.set_ylabel("training loss")
    ax_loss.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", type=Path, default=Path("runs/main1"))
    ap.add_argument("--out", type=Path, default=Path("runs/bench_generalisation"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--tasks-per-scene", default="all", help="test tasks per scan: a number or 'all'")
    ap.add_argument("--train-tasks-per-scene", type=int, default=200)
    ap.add_argument("--steps", type=int, default=DemoConfig().train_steps)
    args = ap.parse_args()
    tasks = args.tasks_per_scene if args.tasks_per_scene == "all" else int(args.tasks_per_scene)
    args.out.mkdir(parents=True, exist_ok=True)
    ke, ue, train_json = demo_scans(args.demo)
    train = [Path(p) for p in json.loads(train_json)]
    parts = {"train": train, "ke": ke, "ue": ue}
    dataset = args.demo / "lerobot" / "aod_optimal_demo"
    optimal_dataset = args.out / "aod_optimal_demo_optimal_actions"
    if OPTIMAL_SET & set(args.variants) and not optimal_dataset.is_dir():
        # The main job's own 2,000 episodes (its sample), with observation.optimal_actions beside.
        recipe = json.loads((args.demo / "lerobot" / "aod_optimal_demo.recipe.json").read_text())
        aod(["dataset", "export", "--trajectories", str(args.demo / "expert" / "optimal_train_sample.jsonl"), "--repo-id", "local/aod_optimal_demo",
             "--root", str(optimal_dataset), "--resolution", "x".join(map(str, recipe["resolution"])), "--optimal-actions"])  # fmt: skip
    store = args.out / "results.json"
    results: dict = json.loads(store.read_text()) if store.is_file() else {}
    for seed in args.seeds:
        for variant in args.variants:
            runs = results.setdefault(variant, {})
            run = args.out / "runs" / f"{variant.replace(' + ', '_').replace(' ', '_')}_seed{seed}"
            ckpt = run / "checkpoints" / "last" / "pretrained_model"
            if str(seed) in runs:
                row = runs[str(seed)]
                if ckpt.is_dir() and ("box_sensitivity" not in row or "decisions" not in row):  # a run from before these measures
                    add_policy_measures(row, ckpt, parts)
                    save(results, store)
                continue
            data = optimal_dataset if variant in OPTIMAL_SET else dataset
            trained = train_lerobot("aod_bc", data, "local/aod_optimal_demo", run, args.steps, 64, seed, VARIANTS[variant])
            row = {"train_seconds": trained["seconds"], "samples_per_s": trained["samples_per_s"], "loss_curve": trained["loss_curve"]}
            row["train"] = evaluate(trained["ckpt"], train, args.train_tasks_per_scene, geometry=False)
            row["ke"] = evaluate(trained["ckpt"], ke, tasks, geometry=True)
            row["ue"] = evaluate(trained["ckpt"], ue, tasks, geometry=True)
            add_policy_measures(row, trained["ckpt"], parts)
            runs[str(seed)] = row
            print(f"{variant} seed {seed}: train {row['train']['sr']:.3f}, KE {row['ke']['sr']:.3f} ({row['ke']['tasks']} tasks), "
                  f"UE {row['ue']['sr']:.3f} ({row['ue']['tasks']} tasks), trained in {trained['seconds']:.0f} s", flush=True)  # fmt: skip
            save(results, store)
            plot(results, args.out / "generalisation.png")
    print(f"\n## aod_bc by inputs: {tasks} tasks per test scan, {args.train_tasks_per_scene} per train scan (mean ± std over seeds)\n")
    print(table(results) + "\n")
    print(lost_table(results) + "\n")
    print("Per-decision accuracy against the exact expert (200 task starts and 200 goal states per scan)\n")
    print(decision_table(results) + "\n")
    print("P(forward) by the box centre's offset from the image centre (policy / exact expert's share of states where forward is optimal)\n")
    print(sensitivity_table(results))


def save(results: dict, store: Path) -> None:
    keep_json(store, results, indent=2)


if __name__ == "__main__":
    main()
