"""The main job on the embedded default, end to end:

synthetic split -> optimal expert data -> LeRobot dataset -> stock `lerobot-train` of `aod_bc` ->
`aod eval` of Random, Forward, Expert and BC on KE and UE -> the results table.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from aod_lerobot.avdb.scene import load_scene
from aod_lerobot.avdb.synth import make_split
from aod_lerobot.avdb.viz import draw_map, draw_view


@dataclass
class DemoConfig:
    out: Path = Path("runs/demo")
    split: str = "synthetic"
    workers: int | None = None
    dataset_episodes: int = 2000
    train_steps: int = 2000
    batch_size: int = 64
    tasks_per_scene: int = 50
    seed: int = 0


def print_table(rows: list[dict], cols: list[str]) -> None:
    widths = [max(len(c), *(len(str(r[c])) for r in rows)) for c in cols]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True)))
    for r in rows:
        print("  ".join(str(r[c]).ljust(w) for c, w in zip(cols, widths, strict=True)))


def _scenes(cfg: DemoConfig) -> dict[str, list[Path]]:
    t0 = time.perf_counter()
    parts = make_split(cfg.split, cfg.out / "scenes", workers=cfg.workers)
    print(f"split {cfg.split} ready under {cfg.out / 'scenes'} in {time.perf_counter() - t0:.1f} s")
    pictures = cfg.out / "pictures"
    rows = []
    for part, paths in parts.items():
        for path in paths:
            scene = load_scene(path)
            rows.append({"part": part, **scene.summary()})
            draw_map(scene, pictures / f"{scene.name}_map.png")
            # The view with the most boxes shows the renderer and the annotations at once.
            best = max(range(len(scene)), key=lambda i: (len(scene.boxes[i]), sum(b.width * b.height for b in scene.boxes[i])))
            draw_view(scene, scene.image_names[best], pictures / f"{scene.name}_view.png")
    (cfg.out / "scenes_summary.json").write_text(json.dumps(rows, indent=2))
    print_table(rows, ["part", "scan", "images", "positions", "rotations", "instances", "boxes", "stn_edges", "empty_pointers"])
    return parts


def _expert_dataset(cfg: DemoConfig, train: list[Path]) -> Path:
    from aod_lerobot.datasets import export_dataset
    from aod_lerobot.expert import generate, write_trajectories
    from aod_lerobot.expert.generate import write_trajectory_meta

    report = generate(train, "optimal")
    traj = cfg.out / "expert" / "optimal_train.jsonl"
    write_trajectories(traj, report.trajectories)
    write_trajectory_meta(traj, train, report, 1.0)
    s = report.summary()
    print(f"expert optimal on train: {s['trajectories']} trajectories, APL {s['apl']}, in view {100 * s['in_view_share']:.1f}% -> {traj}")
    print(report.speed_line())
    longest = max(report.trajectories, key=len)
    draw_map(load_scene(next(p for p in train if p.name == longest.scene)), cfg.out / "pictures" / "expert_longest_path.png",
             path=longest.images, title=f"{longest.scene}: optimal path to {longest.target} ({len(longest)} steps)")  # fmt: skip
    root = cfg.out / "lerobot" / "aod_optimal_demo"
    recipe = dataset_recipe(cfg, report)
    if (root / "meta" / "info.json").is_file() and recipe_matches(root, recipe):
        print(f"LeRobot dataset already at {root} (same recipe)")
        return root
    sample = cfg.out / "expert" / "optimal_train_sample.jsonl"
    step = max(1, len(report.trajectories) // cfg.dataset_episodes)
    write_trajectories(sample, report.trajectories[::step][: cfg.dataset_episodes])
    write_trajectory_meta(sample, train, report, 1.0)
    r = export_dataset(sample, "local/aod_optimal_demo", root, overwrite=True)
    write_recipe(root, recipe)
    print(f"LeRobot dataset: {r['episodes']} episodes, {r['frames']} frames at {r['root']} ({r['bytes'] / 1e6:.1f} MB)")
    return root


def dataset_recipe(cfg: DemoConfig, report: object) -> dict:
    """What the demo dataset is made of: reused only when all of it matches."""
    return {"split": str(cfg.split), "episodes": cfg.dataset_episodes, "trajectories": len(report.trajectories), "strategy": report.strategy}


def _recipe_path(artefact: Path) -> Path:
    return artefact.with_name(artefact.name + ".recipe.json")


def recipe_matches(artefact: Path, recipe: dict) -> bool:
    path = _recipe_path(artefact)
    return path.is_file() and json.loads(path.read_text()) == recipe


def write_recipe(artefact: Path, recipe: dict) -> None:
    tmp = _recipe_path(artefact).with_suffix(".tmp")
    tmp.write_text(json.dumps(recipe, indent=2, sort_keys=True))
    tmp.replace(_recipe_path(artefact))


def lerobot_train_command(dataset_root: Path, output_dir: Path, steps: int, batch_size: int, seed: int) -> list[str]:
    """Stock lerobot-train with this project's policy type discovered as a plugin."""
    exe = Path(sys.executable).with_name("lerobot-train")
    return [
        str(exe), "--policy.type=aod_bc", "--policy.discover_packages_path=aod_lerobot", "--dataset.repo_id=local/aod_optimal_demo",
        f"--dataset.root={dataset_root}", f"--steps={steps}", f"--batch_size={batch_size}", f"--output_dir={output_dir}",
        "--policy.push_to_hub=false", "--policy.device=cpu", f"--save_freq={steps}", "--log_freq=100", "--num_workers=2",
        "--wandb.enable=false", f"--seed={seed}",
    ]  # fmt: skip


def _train_bc(cfg: DemoConfig, dataset_root: Path) -> Path:
    run = cfg.out / "bc"
    ckpt = run / "checkpoints" / "last" / "pretrained_model"
    recipe = {"dataset": json.loads(_recipe_path(dataset_root).read_text()), "steps": cfg.train_steps, "batch_size": cfg.batch_size, "seed": cfg.seed}
    if (ckpt / "model.safetensors").is_file() and recipe_matches(run, recipe):
        print(f"BC checkpoint already at {ckpt} (same recipe)")
        return ckpt
    if run.exists():
        shutil.rmtree(run)  # lerobot-train refuses an existing output folder unless resuming
    cmd = lerobot_train_command(dataset_root, run, cfg.train_steps, cfg.batch_size, cfg.seed)
    print("training BC:", " ".join(cmd))
    log = cfg.out / "bc_train.log"
    with log.open("w") as fh:
        proc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        raise RuntimeError(f"lerobot-train failed (exit {proc.returncode}); see {log}")
    write_recipe(run, recipe)
    return ckpt


def _evaluate(cfg: DemoConfig, parts: dict[str, list[Path]], bc: Path) -> list[dict]:
    from aod_lerobot.eval import make_agent, run_long_term, write_results

    rows = []
    for label, spec in (("Random", "random"), ("Forward", "forward"), ("Expert", "expert"), ("BC", str(bc))):
        agent = make_agent(spec, seed=cfg.seed)
        resolution = getattr(agent, "resolution", (160, 90))
        row = {"method": label}
        for part, key in (("KE", "ke_test"), ("UE", "ue_test")):
            summary, results = run_long_term(agent, parts[key], tasks_per_scene=cfg.tasks_per_scene, seed=cfg.seed, resolution=resolution)
            write_results(cfg.out / "eval" / f"{spec if spec in ('random', 'forward', 'expert') else 'bc'}_{part.lower()}", summary, results)
            row.update({f"{part} SR": round(summary["sr"], 3), f"{part} APL": _r(summary["apl"]), f"{part} ADT": _r(summary["adt"], 5)})
        rows.append(row)
    return rows


def _r(x: float, nd: int = 3) -> float | str:
    return "-" if x != x else round(x, nd)


def results_markdown(rows: list[dict]) -> str:
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(r[c]) for c in cols) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def run_demo(cfg: DemoConfig) -> list[dict]:
    cfg.out.mkdir(parents=True, exist_ok=True)
    parts = _scenes(cfg)
    dataset = _expert_dataset(cfg, parts["train"])
    bc = _train_bc(cfg, dataset)
    rows = _evaluate(cfg, parts, bc)
    table = results_markdown(rows)
    (cfg.out / "results.md").write_text(table)
    (cfg.out / "results.json").write_text(json.dumps(rows, indent=2))
    print("\n" + table)
    print(f"results: {cfg.out / 'results.md'}; per-run details under {cfg.out / 'eval'}; pictures under {cfg.out / 'pictures'}")
    return rows
