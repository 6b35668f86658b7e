"""The main job on the embedded default, end to end:

synthetic split -> optimal expert data -> LeRobot dataset (images + the CMG feature) -> stock
`lerobot-train` of `aod_bc` -> the same data with the BC encoder's per-image features -> `aod train
gail`'s generator started as that BC (`--policy.init_from_bc`) -> `aod train gail`'s adversarial phase
(the batched env) -> `aod eval` of Random, Forward, Expert, BC, GAIL-AOD's warm start, GAIL-AOD, Ours
(GAIL-AOD + CMG) and Ours with the CMG's in-task loop vetoes on KE and UE -> the results table, with the time of
every stage.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from aod_lerobot.atomic import write_json
from aod_lerobot.avdb.scene import load_scene
from aod_lerobot.avdb.synth import make_split
from aod_lerobot.avdb.viz import draw_map, draw_view
from aod_lerobot.errors import AODInputError
from aod_lerobot.procs import die_with_parent

GAIL_STARTS = ("bc", "scratch")


@dataclass
class DemoConfig:
    out: Path = Path("runs/demo")
    split: str = "synthetic"
    workers: int | None = None
    dataset_episodes: int = 2000
    # The main job is short training on purpose (it must finish within 10 minutes on 2 CPU cores);
    # BENCHMARKS.md has what longer runs and the paper's LSTM of 1024 give.
    resolution: tuple[int, int] = (80, 45)  # chosen by the resolution study in BENCHMARKS.md
    train_steps: int = 2000  # lerobot-train steps of aod_bc
    # The policies read the target's distance from depth beside the paper's inputs, and decide done first from
    # it (aod_bc's and gail_aod's defaults: what lifts SR in unseen homes, BENCHMARKS.md issue 26); false: the
    # paper's inputs and its one head alone.
    use_distance: bool = True
    batch_size: int = 64
    # GAIL-AOD's generator starts as the BC ("bc": `--policy.init_from_bc`, the LSTM's and GFE's columns at
    # zero) or fresh on the BC's encoder ("scratch"), then `gail_warm_steps` behaviour-cloning steps on
    # expert windows. From scratch, 2,000 steps trailed BC by 0.14 / 0.21 SR (BENCHMARKS.md, issue 28).
    gail_start: str = "bc"
    gail_warm_steps: int = 0
    gail_steps: int = 40  # aod train gail iterations (4,096 frames each on the batched env)
    gail_lstm: int = 256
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
    from aod_lerobot.expert.sample import stratified_sample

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
    write_trajectories(sample, stratified_sample(report.trajectories, cfg.dataset_episodes, lambda t: t.scene, seed=cfg.seed))
    write_trajectory_meta(sample, train, report, 1.0)
    r = export_dataset(sample, "local/aod_optimal_demo", root, resolution=cfg.resolution, overwrite=True)
    write_recipe(root, recipe)
    print(f"LeRobot dataset: {r['episodes']} episodes, {r['frames']} frames at {r['root']} ({r['bytes'] / 1e6:.1f} MB)")
    return root


def dataset_recipe(cfg: DemoConfig, report: object) -> dict:
    """What the demo dataset is made of: reused only when all of it matches."""
    return {"split": str(cfg.split), "episodes": cfg.dataset_episodes, "trajectories": len(report.trajectories), "strategy": report.strategy,
            "resolution": list(cfg.resolution), "sample": "stratified by scan", "seed": cfg.seed}  # fmt: skip


def _recipe_path(artefact: Path) -> Path:
    return artefact.with_name(artefact.name + ".recipe.json")


def _read_recipe(artefact: Path) -> dict:
    return json.loads(_recipe_path(artefact).read_text())


def recipe_matches(artefact: Path, recipe: dict) -> bool:
    path = _recipe_path(artefact)
    return path.is_file() and json.loads(path.read_text()) == recipe


def write_recipe(artefact: Path, recipe: dict) -> None:
    write_json(_recipe_path(artefact), recipe, indent=2, sort_keys=True)


def lerobot_train_command(
    policy_type: str, dataset_root: Path, repo_id: str, output_dir: Path, steps: int, batch_size: int, seed: int, extra: list[str] | None = None,
) -> list[str]:  # fmt: skip
    """Stock lerobot-train with this project's policy type discovered as a plugin; its data workers start
    by fork where the dataset holds no videos (`dataloader_start_method`)."""
    exe = Path(sys.executable).with_name("lerobot-train")
    return [
        str(exe), f"--policy.type={policy_type}", "--policy.discover_packages_path=aod_lerobot", f"--dataset.repo_id={repo_id}",
        f"--dataset.root={dataset_root}", f"--steps={steps}", f"--batch_size={batch_size}", f"--output_dir={output_dir}",
        "--policy.push_to_hub=false", "--policy.device=cpu", f"--save_freq={steps}", "--log_freq=100", "--num_workers=2",
        "--wandb.enable=false", f"--seed={seed}", f"--dataloader_multiprocessing_context={dataloader_start_method(dataset_root)}",
        *(extra or []),
    ]  # fmt: skip


def dataloader_start_method(dataset_root: Path) -> str:
    """`fork` for a dataset without video features, else lerobot's default `spawn`.

    lerobot spawns its data workers because PyAV and torchcodec are not fork-safe; a spawned worker re-imports
    torch and lerobot, which costs a 20-step training more than the training itself (33 s against 15 s at
    2 workers on 2 cores, BENCHMARKS.md). Images in parquet decode with PIL, which forks safely. A dataset
    whose `meta/info.json` cannot be read keeps lerobot's default."""
    try:
        features = json.loads((Path(dataset_root) / "meta" / "info.json").read_text())["features"]
        videos = any(f.get("dtype") == "video" for f in features.values())
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return "spawn"
    return "spawn" if videos else "fork"


def _run_logged(cmd: list[str], log: Path, what: str) -> None:
    print(f"{what}:", " ".join(cmd))
    with log.open("w") as fh:
        proc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, preexec_fn=die_with_parent)
    if proc.returncode != 0:
        raise RuntimeError(f"{what} failed (exit {proc.returncode}); see {log}")


def _trained(run: Path, recipe: dict, cmd: list[str], log: Path, what: str) -> Path:
    """`run`'s last checkpoint, trained by `cmd` unless one made by the same recipe is there."""
    ckpt = run / "checkpoints" / "last" / "pretrained_model"
    if (ckpt / "model.safetensors").is_file() and recipe_matches(run, recipe):
        print(f"{what}: checkpoint already at {ckpt} (same recipe)")
        return ckpt
    if run.exists():
        shutil.rmtree(run)  # the trainers refuse an existing output folder unless resuming
    _run_logged(cmd, log, what)
    write_recipe(run, recipe)
    return ckpt


def _train_bc(cfg: DemoConfig, dataset_root: Path) -> Path:
    # aod_bc's done gate is on wherever it reads the distance: a BC trained before that default is not reused.
    recipe = {"dataset": _read_recipe(dataset_root), "steps": cfg.train_steps, "batch_size": cfg.batch_size, "seed": cfg.seed,
              "use_distance": cfg.use_distance, "done_from_distance": cfg.use_distance}  # fmt: skip
    cmd = lerobot_train_command("aod_bc", dataset_root, "local/aod_optimal_demo", cfg.out / "bc", cfg.train_steps, cfg.batch_size, cfg.seed,
                                ["--policy.use_cmg_feature=false", f"--policy.use_distance={str(cfg.use_distance).lower()}"])  # fmt: skip
    return _trained(cfg.out / "bc", recipe, cmd, cfg.out / "bc_train.log", "training BC (stock lerobot-train)")


def _feature_dataset(cfg: DemoConfig, bc: Path) -> Path:
    """The expert sample again, with the BC encoder's per-image features in place of the images."""
    from aod_lerobot.datasets import export_dataset

    root = cfg.out / "lerobot" / "aod_optimal_demo_features"
    sample = cfg.out / "expert" / "optimal_train_sample.jsonl"
    recipe = {"dataset": _read_recipe(cfg.out / "lerobot" / "aod_optimal_demo"), "bc": _read_recipe(cfg.out / "bc"), "resolution": list(cfg.resolution)}
    if (root / "meta" / "info.json").is_file() and recipe_matches(root, recipe):
        print(f"feature dataset already at {root} (same recipe)")
        return root
    r = export_dataset(sample, "local/aod_optimal_demo_features", root, resolution=cfg.resolution, overwrite=True, cmg_feature=True, image_features=str(bc),
                       images=False, feature_cache_dir=cfg.out / "feature_cache")  # fmt: skip
    write_recipe(root, recipe)
    print(f"LeRobot dataset with the BC encoder's features and observation.cmg: {r['frames']} frames in {r['seconds']:.1f} s at {r['root']}")
    return root


def _train_gail(cfg: DemoConfig, features: Path, bc: Path) -> tuple[Path, Path]:
    """GAIL-AOD's warm start (`aod train gail --steps=0`: behaviour cloning alone, written as a checkpoint)
    and its adversarial phase from that checkpoint."""
    from aod_lerobot.avdb.synth.generate import load_split
    from aod_lerobot.policies.gail_aod.configuration_gail_aod import start_as_bc_flags

    split = load_split(cfg.split)
    scans = json.dumps([str(cfg.out / "scenes" / s) for s in split["train"]])
    aod = str(Path(sys.executable).with_name("aod"))
    common = ["--dataset.repo_id=local/aod_optimal_demo_features", f"--dataset.root={features}", f"--env.scene_dirs={scans}", f"--seed={cfg.seed}",
              f"--feature_cache_dir={cfg.out / 'feature_cache'}"]  # fmt: skip
    if cfg.gail_start not in GAIL_STARTS:
        raise AODInputError(f"demo: gail_start must be one of {', '.join(GAIL_STARTS)}, got {cfg.gail_start!r}")
    if cfg.gail_start == "scratch" and cfg.gail_warm_steps == 0:
        raise AODInputError("demo: a generator started from scratch needs warm-start steps (--gail-warm-steps)")
    recipe = {"features": _read_recipe(features), "warm_steps": cfg.gail_warm_steps, "lstm": cfg.gail_lstm, "seed": cfg.seed, "warm_start": "aod train gail",
              "start": cfg.gail_start}  # fmt: skip
    # Started as the BC, the generator reads the BC's inputs; from scratch it is told the same ones.
    start = start_as_bc_flags(bc) if cfg.gail_start == "bc" else [f"--policy.use_distance={str(cfg.use_distance).lower()}"]
    cmd = [aod, "train", "gail", "--policy.type=gail_aod", f"--policy.pretrained_backbone_weights={bc}", f"--policy.lstm_hidden_size={cfg.gail_lstm}",
           "--policy.push_to_hub=false", *start, f"--gail.warm_start_steps={cfg.gail_warm_steps}", "--steps=0", "--env_eval_freq=1",
           f"--output_dir={cfg.out / 'gail_warm'}", *common]  # fmt: skip
    warm = _trained(cfg.out / "gail_warm", recipe, cmd, cfg.out / "gail_warm.log", "GAIL-AOD warm start (aod train gail, behaviour cloning)")
    recipe = {**recipe, "gail_steps": cfg.gail_steps}
    cmd = [aod, "train", "gail", f"--policy.path={warm}", f"--steps={cfg.gail_steps}", f"--save_freq={cfg.gail_steps}",
           f"--env_eval_freq={max(1, cfg.gail_steps // 4)}", f"--output_dir={cfg.out / 'gail'}", *common]  # fmt: skip
    gail = _trained(cfg.out / "gail", recipe, cmd, cfg.out / "gail_train.log", "GAIL-AOD adversarial phase (aod train gail)")
    return warm, gail


def _evaluate(cfg: DemoConfig, parts: dict[str, list[Path]], bc: Path, warm: Path, gail: Path) -> list[dict]:
    from aod_lerobot.eval import run_long_term, write_results
    from aod_lerobot.eval.agents import make_eval_agent

    rows = []
    # (label, policy, run name, memory decisions, in-task loop vetoes)
    methods = (("Random", "random", "random", False, False), ("Forward", "forward", "forward", False, False), ("Expert", "expert", "expert", False, False),
               ("BC", str(bc), "bc", False, False), ("GAIL-AOD (warm start)", str(warm), "gail_aod_warm", False, False),
               ("GAIL-AOD", str(gail), "gail_aod", False, False), ("Ours (GAIL-AOD + CMG)", str(gail), "ours", True, False),
               ("Ours + in-task loop vetoes", str(gail), "ours_loops", True, True))  # fmt: skip
    for label, spec, name, cmg, loops in methods:
        row = {"method": label}
        for part, key in (("KE", "ke_test"), ("UE", "ue_test")):
            # GAIL-AOD takes the CMG feature as an input (memory decisions off); Ours adds Algorithm 1, and the last
            # row its in-task loop vetoes (beyond the paper: the loops GAIL-AOD's phase leaves, broken where they close).
            agent, resolution = make_eval_agent(spec, cfg.seed, memory=cmg, resolution=cfg.resolution, task_loops=loops)
            summary, results = run_long_term(agent, parts[key], tasks_per_scene=cfg.tasks_per_scene, seed=cfg.seed, resolution=resolution)
            write_results(cfg.out / "eval" / f"{name}_{part.lower()}", summary, results)
            row.update({f"{part} SR": round(summary["sr"], 3), f"{part} SPL": _r(summary["spl"]), f"{part} APL": _r(summary["apl"]),
                        f"{part} ADT": _r(summary["adt"], 5)})  # fmt: skip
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
    stages: dict[str, float] = {}

    def timed(name: str, fn, *args):  # noqa: ANN001, ANN002, ANN202
        t0 = time.perf_counter()
        out = fn(*args)
        stages[name] = time.perf_counter() - t0
        return out

    parts = timed("scenes", _scenes, cfg)
    dataset = timed("expert data + LeRobot dataset", _expert_dataset, cfg, parts["train"])
    bc = timed("BC (lerobot-train)", _train_bc, cfg, dataset)
    features = timed("feature dataset (BC encoder)", _feature_dataset, cfg, bc)
    warm, gail = timed("GAIL-AOD (warm start + adversarial)", _train_gail, cfg, features, bc)
    rows = timed("evaluation", _evaluate, cfg, parts, bc, warm, gail)
    table = results_markdown(rows)
    (cfg.out / "results.md").write_text(table)
    (cfg.out / "results.json").write_text(json.dumps(rows, indent=2))
    (cfg.out / "stage_times.json").write_text(json.dumps(stages, indent=2))
    print("\n" + table)
    print("stage times: " + ", ".join(f"{k} {v:.0f} s" for k, v in stages.items()) + f"; total {sum(stages.values()):.0f} s")
    print(f"results: {cfg.out / 'results.md'}; per-run details under {cfg.out / 'eval'}; pictures under {cfg.out / 'pictures'}")
    return rows
