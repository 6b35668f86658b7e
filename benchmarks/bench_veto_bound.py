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

Each cell (seed, veto, part) is written to `OUT/cells/` as it finishes and read back on a rerun. `--accuracy`
also writes how well the camera's view veto (`avdb.camera.view_losing_moves`, `aod eval --view-veto`) foresees
the losing moves on the study's scans, move by move, against the scans' own outcomes (`OUT/camera_accuracy.md`:
by motion model, with and without the depth image's occluders), and what it misses (`OUT/camera_misses.md`:
the losses an occluder causes, and whether the depth image showed it). `--cost SHARE` times the veto.
`--scans-of PLAN` writes the accuracy and misses alone, on the scans of any plan (e.g. `full`), with no policy.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch
from common import kept_sr, mean_std, save_figure
from tqdm import tqdm

from aod_lerobot.atomic import write_text
from aod_lerobot.avdb.scene import MOVES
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
    ap.add_argument("--study", help="a kept study (configs/reproduce/NAME.json) with the row")
    ap.add_argument("--row", help="the row whose policy is evaluated (a bc or gail row)")
    ap.add_argument("--scans-of", metavar="PLAN", help="only the camera's accuracy and misses, on the scans of any plan (a study or a "
                    "reproduction profile, e.g. full) in WORK/PLAN; no policy")  # fmt: skip
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--vetoes", nargs="+", choices=list(VETOES), default=list(VETOES))
    ap.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS))
    ap.add_argument("--work", type=Path, default=Path("runs/reproduce"), help="where the study ran (WORK/<study>)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (leave the other core to a run beside it)")
    ap.add_argument("--out", type=Path, default=Path("docs/generalisation/veto_bound"))
    ap.add_argument("--table", action="store_true", help="only write the table and figure from the kept cells")
    ap.add_argument("--accuracy", action="store_true", help="also the camera model's recall and precision of the losing moves, per move")
    ap.add_argument(
        "--cost",
        type=float,
        default=None,
        metavar="SHARE",
        help="also time the UE evaluation of the first seed without the camera's view veto, with it at SHARE and with its occlusion, alternating",
    )
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    if args.scans_of:
        from aod_lerobot.reproduce.run import load_plan_file

        plan = load_plan_file(args.scans_of)
        camera_judgement(plan, args.work / plan.profile, args.out)
        return
    if not (args.study and args.row):
        ap.error("--study and --row, or --scans-of")
    cells = args.out / "cells"
    cells.mkdir(parents=True, exist_ok=True)
    study = load_study(plan_file(args.study))
    row = study.row(args.row)
    if not args.table:
        run_cells(study, row.row, args, cells)
    if any(cells.glob(f"{study.profile}__{slug(row.row)}__*.json")):
        write_summary(study.profile, row.row, cells, args.out)
    if args.accuracy:
        camera_judgement(study, args.work / study.profile, args.out)
    if args.cost is not None:
        veto_cost(study, row.row, args.seeds[0], args.cost, args.work / study.profile, args.out)


def veto_cost(study: object, row: str, seed: int, share: float, out: Path, dest: Path, repeats: int = 2) -> None:
    """Wall time of one every-task UE evaluation without the view veto, with it, and with its occlusion,
    alternating on loaded scans (the depth images decoded once, in the first run with occlusion, as in any
    evaluation: the first is reported apart, the ratios are of the best of the rest)."""
    ckpt = str(out / f"seed{seed}" / slug(row) / CHECKPOINT)
    loaded: dict = {}
    variants = {"without": {}, "with": {"view_veto": share}, "with occlusion": {"view_veto": share, "view_occlusion": True}}
    times: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(repeats + 1):
        for name, how in variants.items():
            agent, res = make_eval_agent(ckpt, seed, resolution=study.resolution, **how)
            t0 = time.perf_counter()
            run_batched(agent, scans_of(out, study, "ue"), tasks_per_scene=study.tasks_per_scene, seed=seed, resolution=res, progress=False, loaded=loaded)
            times[name].append(time.perf_counter() - t0)
    best = {name: min(t[1:]) for name, t in times.items()}
    ratio = {name: best[name] / best["without"] for name in variants}
    kept = {"seed": seed, "share": share, "seconds": times, "best_after_the_first": best, "ratio_of_best": ratio}
    write_text(dest / "veto_cost.json", json.dumps(kept, indent=1))
    print(f"UE every task, seed {seed}: " + ", ".join(f"{name} {best[name]:.1f} s (ratio {ratio[name]:.2f})" for name in variants)
          + f"; the first run with occlusion {times['with occlusion'][0]:.1f} s (its depth images decoded)")  # fmt: skip


MODELS = ("heading", "heading + occlusion", "median", "edge")


def camera_judgement(study: object, out: Path, dest: Path, thresholds: tuple[float, ...] = (0.0, 0.25, 0.5), margin: float = 0.85) -> None:
    """How well the camera's view veto foresees the losing moves, and what it misses, in one pass over each part's
    scans (every state with the target in view and its distance known, every feasible move).

    `camera_accuracy.md`: of the moves that lose the target, the share the camera model vetoes (recall), and of
    the moves it vetoes, the share that do lose it (precision), per move and threshold, by motion model: the
    veto's (`heading`: each move's median motion at the image's heading, `Scene.heading_motions`), the same with
    the depth image's occluders (`heading + occlusion`, `avdb.camera.occluded_share`), one median motion per move
    (`median`, `Scene.move_motions`) and where each edge of the scan ends (`edge`, `Scene.pointer_motions`, which
    no robot knows before it moves: the reference).

    `camera_misses.md`: each move that loses the target while the model (`heading` motions, share 0, no
    occlusion) keeps some of the box in view is `occluded` when the next image's depth inside the predicted box is
    nearer than `margin` of the target's predicted depth, and its occluder in the current view when the depth
    image now, moved with the camera, hides at least half of that box (the veto's occlusion). Occluders out of the
    current view are what no single-view judge sees; the misses left keep the box unoccluded and lose its
    annotation (cut at the image's edge or too small)."""
    import numpy as np

    from aod_lerobot.envs.aod_env import LoadedScan
    from aod_lerobot.envs.batched import scan_tables

    accuracy: dict = {}
    misses: dict = {}
    for part in ("train", "ue"):
        for scan in tqdm(scans_of(out, study, part), desc=f"camera judgement ({part})", unit="scan"):
            loaded = LoadedScan(scan, tuple(study.resolution), 1.0, True)
            tables = scan_tables(loaded.scene, loaded.tasks)
            k, i = np.nonzero(tables.in_view & (tables.state[:, :, 15] > 0))
            truth = losing_moves(tables, k, i)[:, : len(MOVES)]
            feasible = tables.next_image[i] >= 0
            _count_accuracy(accuracy, part, loaded.scene, tables, k, i, truth, feasible, thresholds)
            _count_misses(misses, part, loaded.scene, tables, k, i, truth, feasible, margin)
    _write_accuracy(accuracy, thresholds, dest)
    _write_misses(misses, dest)


def _count_accuracy(counts: dict, part: str, sc: object, tables: object, k: object, i: object, truth: object, feasible: object,
                    thresholds: tuple[float, ...]) -> None:  # fmt: skip
    """Add one scan's (vetoed and lost, vetoed, lost) per (part, model, threshold, move) to `counts`."""
    import numpy as np

    from aod_lerobot.avdb.camera import view_losing_moves

    edge = np.where(np.isnan(sc.pointer_motions), sc.heading_motions, sc.pointer_motions)
    motions = {"heading": sc.heading_motions[i], "median": sc.move_motions, "edge": edge[i]}
    for model in MODELS:
        for th in thresholds:
            if model == "heading + occlusion":  # in chunks: each state's depth image is a point cloud
                said = np.concatenate([view_losing_moves(tables.state[k[a : a + 1024], i[a : a + 1024]], motions["heading"][a : a + 1024], th,
                                                         sc.depth_grid(i[a : a + 1024])) for a in range(0, len(i), 1024)])  # fmt: skip
            else:
                said = view_losing_moves(tables.state[k, i], motions[model], th)
            for m, move in enumerate(MOVES):
                c = counts.setdefault((part, model, th, move), [0, 0, 0])
                f = feasible[:, m]
                c[0] += int((said[f, m] & truth[f, m]).sum())
                c[1] += int(said[f, m].sum())
                c[2] += int(truth[f, m].sum())


def _count_misses(counts: dict, part: str, sc: object, tables: object, k: object, i: object, truth: object, feasible: object, margin: float) -> None:
    """Add one scan's (missed losses, occluded, occluder in view now) per (part, move) to `counts`."""
    import numpy as np

    from aod_lerobot.avdb.camera import occluded_share, predicted_box, view_losing_moves

    motions = sc.heading_motions[i]
    said = view_losing_moves(tables.state[k, i], motions, 0.0)
    for m, move in enumerate(MOVES):
        c = counts.setdefault((part, move), [0, 0, 0])
        for j in np.nonzero(truth[:, m] & feasible[:, m] & ~said[:, m])[0].tolist():
            state = tables.state[k[j], i[j]]
            box, z = predicted_box(state, motions[j, m])
            occluded = _nearer_inside(sc.depth_grid([int(tables.next_image[i[j], m])])[0], box[0], margin * z[0])
            c[0] += 1
            c[1] += int(occluded)
            c[2] += int(occluded and occluded_share(sc.depth_grid([int(i[j])]), state, motions[j, m], margin)[0] >= 0.5)


def _write_accuracy(counts: dict, thresholds: tuple[float, ...], dest: Path) -> None:
    lines = ["| scans | motions | share | " + " | ".join(f"{m} recall / precision" for m in MOVES) + " | all moves |",
             "|---|---|---|" + "---|" * (len(MOVES) + 1)]  # fmt: skip
    for part in ("train", "ue"):
        for model in MODELS:
            for th in thresholds:
                cells, tot = [], [0, 0, 0]
                for move in MOVES:
                    hit, said, lost = counts[(part, model, th, move)]
                    tot = [a + b for a, b in zip(tot, (hit, said, lost), strict=True)]
                    cells.append(f"{hit / max(1, lost):.2f} / {f'{hit / said:.2f}' if said else '-'} ({lost})")
                cells.append(f"{tot[0] / max(1, tot[2]):.2f} / {tot[0] / max(1, tot[1]):.2f} ({tot[2]})")
                lines.append(f"| {part} | {model} | {th:g} | " + " | ".join(cells) + " |")
    write_text(dest / "camera_accuracy.json", json.dumps({"|".join(map(str, key)): v for key, v in counts.items()}, indent=1))
    write_text(dest / "camera_accuracy.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


def _write_misses(counts: dict, dest: Path) -> None:
    lines = ["| scans | move | missed losses | occluded in the next image | of those, the occluder in the current view |", "|---|---|---|---|---|"]
    for part in ("train", "ue"):
        tot = [0, 0, 0]
        for move in MOVES:
            n, occ, seen = counts[(part, move)]
            tot = [a + b for a, b in zip(tot, (n, occ, seen), strict=True)]
            if n:
                lines.append(f"| {part} | {move} | {n} | {occ / n:.2f} | {seen / max(1, occ):.2f} |")
        lines.append(f"| {part} | all | {tot[0]} | {tot[1] / max(1, tot[0]):.2f} | {tot[2] / max(1, tot[1]):.2f} |")
    write_text(dest / "camera_misses.json", json.dumps({f"{p}|{m}": v for (p, m), v in counts.items()}, indent=1))
    write_text(dest / "camera_misses.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


def _pixels_of(box: object, shape: tuple[int, int]) -> tuple[slice, slice]:
    """The rows and columns of an image of `shape` inside `box` (fractions), clipped, at least one of each."""
    import numpy as np

    h, w = shape
    u1, v1, u2, v2 = np.clip(box, 0, 1)
    a, c = min(int(u1 * w), w - 1), min(int(v1 * h), h - 1)
    return slice(c, max(c + 1, int(np.ceil(v2 * h)))), slice(a, max(a + 1, int(np.ceil(u2 * w))))


def _nearer_inside(depth: object, box: object, z: float) -> bool:
    """Whether the median valid depth inside `box` is nearer than `z`."""
    import numpy as np

    patch = depth[_pixels_of(box, depth.shape)]
    valid = patch[patch > 0]
    return bool(valid.size and np.median(valid) < z)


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
    a.legend(title="veto", fontsize=8, loc="lower left")
    b.set_xticks([i + 0.4 - width / 2 for i in range(len(KINDS))], [k.replace("_", " ") for k in KINDS], rotation=20, fontsize=8)
    b.set_ylabel("UE failures, seeds pooled")
    fig.suptitle(f"{summary['study']}: {summary['row']} with a perfect judge of each move's outcome")
    save_figure(fig, path)


if __name__ == "__main__":
    main()
