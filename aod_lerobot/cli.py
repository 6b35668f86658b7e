"""The `aod` command: scenes, and (as the project grows) expert data, datasets, training and evaluation."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import NoReturn

from aod_lerobot.cmg.memory import CMG_MODES
from aod_lerobot.cmg.odometry import ODOMETRY_MODELS
from aod_lerobot.demo import GAIL_STARTS, DemoConfig
from aod_lerobot.errors import AODInputError, ConfigFieldError
from aod_lerobot.ranges import COUNT, DECAY, NON_NEGATIVE, NON_NEGATIVE_INT, POSITIVE, SEED, UNIT, Range

ROTATIONS = Range(4, integer=True)  # fewer headings leave forward moves that reach no neighbour


def _resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"resolution must look like 320x180, got {text!r}") from exc
    if not (COUNT.contains(w) and COUNT.contains(h)):
        raise argparse.ArgumentTypeError(f"resolution must be at least 1x1 pixels, got {text}")
    return w, h


def _cmd_scenes_make(args: argparse.Namespace) -> int:
    from aod_lerobot.avdb.scene import find_scans, load_scene
    from aod_lerobot.avdb.synth import SynthConfig, make_homes, make_split

    t0 = time.perf_counter()
    if args.train_homes is not None and not args.split:
        raise AODInputError("--train-homes needs --split (the split whose first N train scans to render)")
    if args.split:
        overrides = {"resolution": args.resolution, "rotations": args.rotations, "seed": args.seed, "textured": False if args.untextured else None}
        parts = make_split(args.split, args.out, workers=args.workers, overwrite=args.overwrite, train_homes=args.train_homes, **overrides)
        paths = [p for ps in parts.values() for p in ps]
        for part, ps in parts.items():
            print(f"{part}: {', '.join(p.name for p in ps)}")
    else:
        cfg = SynthConfig()
        if args.resolution:
            cfg.resolution = args.resolution
        if args.rotations is not None:
            cfg.rotations = args.rotations
        cfg.textured = not args.untextured
        paths = make_homes(args.out, args.homes, args.scans, seed=args.seed or 0, cfg=cfg, workers=args.workers, overwrite=args.overwrite)
    dt = time.perf_counter() - t0
    n = sum(len(load_scene(p)) for p in find_scans(paths))
    print(f"wrote {len(paths)} scans, {n} images in {dt:.1f} s ({n / dt:.0f} images/s) under {args.out}")
    return 0


def _cmd_scenes_info(args: argparse.Namespace) -> int:
    from aod_lerobot.avdb.scene import find_scans, load_scene
    from aod_lerobot.demo import print_table

    rows = []
    for scan in find_scans(args.dirs):
        scene = load_scene(scan, strict=not args.lenient)
        rows.append(scene.summary())
        for err in scene.skipped:
            print(f"skipped: {err}", file=sys.stderr)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print_table(
        rows,
        [
            "scan",
            "images",
            "positions",
            "rotations",
            "translation_step_m",
            "instances",
            "boxes",
            "stn_edges",
            "empty_pointers",
            "image_size",
            "skipped_records",
        ],
    )
    return 0


def _cmd_scenes_show(args: argparse.Namespace) -> int:
    from aod_lerobot.avdb.scene import load_scene
    from aod_lerobot.avdb.viz import draw_map, draw_view

    scene = load_scene(args.scan)
    out = draw_view(scene, args.image, args.out) if args.image else draw_map(scene, args.out)
    print(f"wrote {out}")
    return 0


def _cmd_show_episode(args: argparse.Namespace) -> int:
    from aod_lerobot.eval.viewer import show_episode

    print(f"wrote {show_episode(args.tasks, args.index, args.out, args.scenes)}")
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from aod_lerobot.rl.train import main as train_main

    last = train_main(args.algorithm, args.flags)
    print(f"written: {last}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from aod_lerobot.demo import run_demo

    run_demo(DemoConfig(out=args.out, split=args.split, workers=args.workers, dataset_episodes=args.dataset_episodes, resolution=args.resolution,
                        train_steps=args.train_steps, use_distance=not args.paper_inputs, gail_start=args.gail_start,
                        gail_warm_steps=args.gail_warm_steps, gail_steps=args.gail_steps, gail_lstm=args.gail_lstm,
                        tasks_per_scene=args.tasks_per_scene, seed=args.seed))  # fmt: skip
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from aod_lerobot.reproduce.run import load_plan_file, run_reproduce

    if args.scaling:
        from aod_lerobot.reproduce.scaling import load_series, write_scaling_report

        kept_root = Path("docs") / "reproduction"
        keep = args.keep or kept_root / f"{load_series(args.scaling)[0].split}_scaling"
        print(f"wrote {write_scaling_report(keep, args.scaling, kept_root=kept_root, command='aod reproduce ' + ' '.join(sys.argv[2:]))}")
        return 0
    profile = load_plan_file(args.profile)
    out = args.out or Path("runs") / "reproduce" / profile.profile
    keep = args.keep or Path("docs") / "reproduction" / profile.profile
    command = "aod reproduce " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["reproduce"] else f"aod reproduce --profile {args.profile}"
    print(f"wrote {run_reproduce(out, profile, args.seeds, keep=keep, rerun=args.rerun, only=args.only, ray=args.ray, command=command,
                                trust_rebuilt=args.trust_rebuilt, report_only=args.report_only)}")  # fmt: skip
    return 0


def _cmd_expert_generate(args: argparse.Namespace) -> int:
    from aod_lerobot.expert import generate, write_trajectories
    from aod_lerobot.expert.generate import write_trajectory_meta

    report = generate(args.scenes, args.strategy, max_tasks=args.max_tasks, targets=args.targets, goal_distance=args.goal_distance, seed=args.seed)
    n = write_trajectories(args.out, report.trajectories)
    write_trajectory_meta(args.out, args.scenes, report, args.goal_distance)
    summary = report.summary()
    print(f"tasks: {summary['tasks']}, trajectories: {n} -> {args.out}")
    print("skipped: " + (", ".join(f"{k} {v}" for k, v in sorted(summary["skipped"].items())) or "none"))
    print(f"APL: {summary['apl']}, states with the target in view: {100 * summary['in_view_share']:.1f}%")
    print(report.speed_line())
    return 0


def _gfe(args: argparse.Namespace, base: object | None = None) -> object:
    """The GFE settings: the flags given, else `base` (a policy's own), else the project default."""
    from dataclasses import replace

    from aod_lerobot.cmg import GFEConfig

    cfg = base or GFEConfig()
    given = {k: v for k, v in (("n_step", args.n_step), ("time_unit", args.gfe_time_unit), ("tau", args.gfe_tau)) if v is not None}
    return replace(cfg, **given)


def _cmd_dataset_export(args: argparse.Namespace) -> int:
    from aod_lerobot.datasets import export_dataset

    r = export_dataset(args.trajectories, args.repo_id, args.root, scenes=args.scenes, resolution=args.resolution, overwrite=args.overwrite,
                       cmg_feature=args.cmg_feature, gfe=_gfe(args), cmg_sequence_length=args.cmg_sequence_length, seed=args.seed,
                       image_features=args.image_features, encoder=args.encoder, images=not args.no_images, feature_cache_dir=args.feature_cache_dir,
                       writer=args.writer, optimal=args.optimal_actions, move_outcomes=args.move_outcomes)  # fmt: skip
    print(
        f"dataset {args.repo_id} at {r['root']}: {r['episodes']} episodes, {r['frames']} frames in {r['seconds']:.1f} s "
        f"({r['frames'] / r['seconds']:.0f} frames/s), {r['bytes'] / 1e6:.1f} MB on disk"
    )
    return 0


def _cmd_dataset_push(args: argparse.Namespace) -> int:
    from aod_lerobot.datasets import push_dataset

    push_dataset(args.root, args.repo_id, private=args.private)
    print(f"pushed {args.root} to {args.repo_id}")
    return 0


def _cmd_dataset_pull(args: argparse.Namespace) -> int:
    from aod_lerobot.datasets import pull_dataset

    ds = pull_dataset(args.repo_id, args.root)
    print(f"pulled {args.repo_id} to {ds.root}: {ds.num_episodes} episodes, {ds.num_frames} frames")
    return 0


def _cmd_policy_average(args: argparse.Namespace) -> int:
    from aod_lerobot.policies.averaging import average_checkpoints, run_checkpoints

    if bool(args.run) == bool(args.checkpoints):
        raise AODInputError("aod policy average: give either --run (a lerobot-train output folder) or the checkpoint folders, not both")
    paths = run_checkpoints(args.run, args.from_step) if args.run else args.checkpoints
    out = average_checkpoints(paths, args.out, overwrite=args.overwrite)
    print(f"averaged {len(paths)} checkpoints ({paths[0]} ... {paths[-1]}) into {out}")
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from aod_lerobot.avdb.scene import find_scans
    from aod_lerobot.avdb.synth.generate import split_scans
    from aod_lerobot.eval import make_agent, run_long_term

    scans = find_scans(args.scenes) if args.scenes else split_scans(args.split_file, args.split, args.scenes_root)
    if args.memory_dir is not None and not args.memory_continue:
        held = [args.memory_dir / f"{p.name}.cmg.json" for p in scans if (args.memory_dir / f"{p.name}.cmg.json").is_file()]
        if held:
            raise AODInputError(f"--memory-dir {args.memory_dir} already holds the memory of {', '.join(p.name for p in held)} (an earlier or a killed "
                                "run's): this task sequence would start from it. Pass --memory-continue if meant, or an empty --memory-dir")  # fmt: skip
    if args.cmg_mode != "paper" and not args.cmg:
        raise AODInputError(f"--cmg-mode {args.cmg_mode} is a mode of the memory's decisions: pass --cmg too")
    if args.cmg_task_loops and not args.cmg:
        raise AODInputError("--cmg-task-loops is a veto of the memory's decisions: pass --cmg too")
    if args.view_occlusion and args.view_veto is None:
        raise AODInputError("--view-occlusion counts occluders in the view veto: pass --view-veto SHARE too")
    agent = make_agent(args.policy, seed=args.seed, view_veto=args.view_veto, view_occlusion=args.view_occlusion)
    resolution = getattr(agent, "resolution", (160, 90))  # a learned policy sees what it was trained on
    if args.batched:
        from aod_lerobot.eval.batched import can_batch, run_batched

        if args.cmg or args.memory_dir is not None or args.memory_from is not None or not can_batch(agent):
            raise AODInputError("--batched evaluates a policy without memory (a saved lerobot policy that reads no CMG feature, or the expert): "
                                "leave out --cmg, --memory-dir and --memory-from, or run without --batched")  # fmt: skip
        summary, results = run_batched(agent, scans, tasks_per_scene=args.tasks_per_scene, seed=args.seed, resolution=resolution, max_steps=args.max_steps,
                                       batch_size=args.batch_size)  # fmt: skip
        return _report_eval(args.out, summary, results)
    if args.cmg or getattr(agent, "uses_cmg_feature", False):
        from aod_lerobot.cmg import CMGAgent, CMGConfig

        if not args.cmg:
            print(f"{agent.name} takes the CMG feature (observation.cmg): it runs with the feature of a live CMG, memory decisions off "
                  "(--cmg adds Algorithm 1's plan and remembered actions)")  # fmt: skip
        config = CMGConfig(args.cmg_odometry, args.odometry_noise, args.view_tol, _gfe(args, getattr(agent, "gfe_config", None)), args.seed,
                           args.cmg_mode)  # fmt: skip
        agent = CMGAgent(agent, u_th=args.u_th, config=config, memory_dir=args.memory_dir, use_memory=args.cmg, task_loops=args.cmg_task_loops)
    carried = None
    if args.memory_from:
        from aod_lerobot.eval.known_env import carry_memories

        carried = carry_memories(agent, scans, args.memory_from, tasks_per_scene=args.tasks_per_scene, seed=args.seed, resolution=resolution,
                                 max_steps=args.max_steps, save_to=args.out / "memory_from")  # fmt: skip
        for scan, r in carried.items():
            print(f"{scan} starts from the memory of {r['from']} ({r['nodes']} nodes, {r['remembered']} remembered actions; {r['origin']})")
    summary, results = run_long_term(agent, scans, tasks_per_scene=args.tasks_per_scene, seed=args.seed, resolution=resolution, max_steps=args.max_steps)
    if carried is not None:
        summary["memory_from"] = carried
    return _report_eval(args.out, summary, results)


def _report_eval(out: Path, summary: dict, results: list) -> int:
    from aod_lerobot.eval import markdown_table, write_results

    path = write_results(out, summary, results)
    print(markdown_table(summary))
    print(f"failures: {summary['failures']}")
    print(f"results: {path}")
    return 0


def _tasks_per_scene(text: str) -> int | str:
    if text == "all":
        return text
    try:
        n = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a number of tasks or 'all', got {text!r}") from exc
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected at least one task, got {n}")
    return n


def _gfe_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--n-step", type=NON_NEGATIVE_INT.arg(), default=None, help="sub-CMG radius of the graph feature (default: the policy's, else 3)")
    p.add_argument("--gfe-time-unit", choices=["decision", "task"], default=None, help="unit of t in eq. (3) (default: the policy's, else task)")
    p.add_argument("--gfe-tau", type=DECAY.arg(), default=None, help="decay constant of eq. (3) in those units (default: the policy's, else 50)")


class _Parser(argparse.ArgumentParser):
    """argparse whose errors are one line naming the flag, like the project's input errors (subcommands
    inherit the class through add_subparsers)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="aod", description="Long-term active object detection on AVDB scenes.")
    p.add_argument("--debug", action="store_true", help="show the full traceback of input errors too")
    sub = p.add_subparsers(dest="command", required=True)

    scenes = sub.add_parser("scenes", help="make, inspect and draw AVDB scans").add_subparsers(dest="scenes_command", required=True)
    mk = scenes.add_parser("make", help="generate synthetic homes in the AVDB layout")
    mk.add_argument("--out", required=True, type=Path)
    mk.add_argument("--split", help="generate a whole split from configs/splits (e.g. synthetic)")
    mk.add_argument("--train-homes", type=COUNT.arg(), help="with --split: render only its first N train scans (and every test scan)")
    mk.add_argument("--homes", type=COUNT.arg(), default=1)
    mk.add_argument("--scans", type=COUNT.arg(), default=2)
    mk.add_argument("--seed", type=SEED.arg(), default=None)
    mk.add_argument("--resolution", type=_resolution, default=None, help="WxH, default 320x180")
    mk.add_argument("--rotations", type=ROTATIONS.arg(), default=None, help="headings per position, default 12")
    mk.add_argument("--workers", type=COUNT.arg(), default=None)
    mk.add_argument("--untextured", action="store_true", help="plain walls, floor and ceiling: views of different places look alike")
    mk.add_argument("--overwrite", action="store_true")
    mk.set_defaults(func=_cmd_scenes_make)

    info = scenes.add_parser("info", help="summarise scan folders (real or synthetic)")
    info.add_argument("dirs", nargs="+", type=Path, help="scan folders or roots holding them")
    info.add_argument("--lenient", action="store_true", help="skip bad records and report them")
    info.add_argument("--json", action="store_true")
    info.set_defaults(func=_cmd_scenes_info)

    show = scenes.add_parser("show", help="draw the top-down map, or one first-person view")
    show.add_argument("scan", type=Path)
    show.add_argument("--out", required=True, type=Path)
    show.add_argument("--image", help="an image name: draw that view with its boxes instead of the map")
    show.set_defaults(func=_cmd_scenes_show)

    show_cmds = sub.add_parser("show", help="draw evaluation runs").add_subparsers(dest="show_command", required=True)
    ep = show_cmds.add_parser("episode", help="one task of an aod eval run: frames, path on the map, the branch of each decision")
    ep.add_argument("--tasks", required=True, type=Path, help="an aod eval run's tasks.jsonl")
    ep.add_argument("--index", required=True, type=NON_NEGATIVE_INT.arg(), help="the task's line in that file (0-based)")
    ep.add_argument("--out", required=True, type=Path, help="FILE.png (map + strip of frames) or FILE.gif (step by step)")
    ep.add_argument("--scenes", type=Path, default=None, help="where the scans are (default: as the run's results.json records)")
    ep.set_defaults(func=_cmd_show_episode)

    expert = sub.add_parser("expert", help="expert trajectories").add_subparsers(dest="expert_command", required=True)
    gen = expert.add_parser("generate", help="plan expert trajectories on scans and write them as JSON lines")
    gen.add_argument("--scenes", nargs="+", required=True, type=Path, help="scan folders or roots holding them")
    gen.add_argument("--strategy", required=True, choices=["paper", "astar", "heuristic", "optimal"])
    gen.add_argument("--out", required=True, type=Path)
    gen.add_argument("--max-tasks", type=COUNT.arg(), default=None, help="a seeded sample of this many tasks")
    gen.add_argument("--targets", nargs="+", default=None, help="instance names (default: every target of each scan)")
    gen.add_argument("--goal-distance", type=POSITIVE.arg(), default=1.0, help="metres")
    gen.add_argument("--seed", type=SEED.arg(), default=0)
    gen.set_defaults(func=_cmd_expert_generate)

    dataset = sub.add_parser("dataset", help="LeRobot datasets of expert trajectories").add_subparsers(dest="dataset_command", required=True)
    ex = dataset.add_parser("export", help="build a LeRobotDataset from a trajectory file")
    ex.add_argument("--trajectories", required=True, type=Path)
    ex.add_argument("--repo-id", required=True)
    ex.add_argument("--root", required=True, type=Path)
    ex.add_argument("--scenes", nargs="+", type=Path, default=None, help="scan folders (default: those the trajectory file's sidecar names)")
    ex.add_argument("--resolution", type=_resolution, default=(160, 90), help="WxH of observation.image, default 160x90")
    ex.add_argument("--overwrite", action="store_true")
    ex.add_argument("--cmg-feature", action="store_true", help="add observation.cmg, the CMG graph feature (for BC-G)")
    ex.add_argument("--cmg-sequence-length", type=COUNT.arg(), default=50,
                    help="tasks per long-term sequence the feature is built over (eval's tasks per scan)")  # fmt: skip
    ex.add_argument("--seed", type=SEED.arg(), default=0, help="order of the long-term sequences")
    ex.add_argument("--image-features", default=None, metavar="SOURCE",
                    help="add observation.view_features: a saved policy folder whose encoder is taken (e.g. an aod_bc checkpoint), a weights file, "
                         "or 'none' for a freshly initialised --encoder")  # fmt: skip
    ex.add_argument("--encoder", default="cnn", help="encoder of --image-features (cnn, torchvision:<name>, timm:<name>)")
    ex.add_argument("--no-images", action="store_true", help="leave observation.image out (with --image-features)")
    ex.add_argument("--feature-cache-dir", type=Path, default=None, help="per-image feature cache (default ~/.cache/aod_lerobot/image_features)")
    ex.add_argument("--writer", choices=["fast", "lerobot"], default="fast", help="fast: one pass (default); lerobot: lerobot's own writer, slower")
    ex.add_argument("--optimal-actions", action="store_true",
                    help="add observation.optimal_actions: every action optimal at the frame's state (the exact expert's ties), "
                         "the label of --policy.optimal_set_loss")  # fmt: skip
    ex.add_argument("--move-outcomes", action="store_true",
                    help="add observation.move_outcomes: per move, whether it keeps the target in view (the scan's graph), "
                         "the label of --policy.move_outcome_loss")  # fmt: skip
    _gfe_flags(ex)
    ex.set_defaults(func=_cmd_dataset_export)
    push = dataset.add_parser("push", help="upload a dataset folder to the Hugging Face Hub")
    push.add_argument("--root", required=True, type=Path)
    push.add_argument("--repo-id", required=True)
    push.add_argument("--private", action="store_true")
    push.set_defaults(func=_cmd_dataset_push)
    pull = dataset.add_parser("pull", help="download a dataset from the Hugging Face Hub")
    pull.add_argument("--repo-id", required=True)
    pull.add_argument("--root", type=Path, default=None)
    pull.set_defaults(func=_cmd_dataset_pull)

    pol = sub.add_parser("policy", help="saved lerobot policies").add_subparsers(dest="policy_command", required=True)
    avg = pol.add_parser("average", help="one policy whose weights are the mean of one training's checkpoints (stochastic weight averaging)")
    avg.add_argument("checkpoints", nargs="*", type=Path, help="pretrained_model folders of one training, oldest first")
    avg.add_argument("--run", type=Path, default=None, help="instead: a lerobot-train output folder; its checkpoints/NNNNNN/pretrained_model")
    avg.add_argument("--from-step", type=NON_NEGATIVE_INT.arg(), default=0, help="with --run: average the checkpoints of this step and later")
    avg.add_argument("--out", type=Path, required=True, help="the averaged policy's folder (a pretrained_model like any other)")
    avg.add_argument("--overwrite", action="store_true")
    avg.set_defaults(func=_cmd_policy_average)

    ev = sub.add_parser("eval", help="long-term evaluation: SR, APL, ADT per eqs. (8)-(10)")
    ev.add_argument("--policy", required=True, help="random, forward, expert, or a saved lerobot policy folder (pretrained_model)")
    where = ev.add_mutually_exclusive_group(required=True)
    where.add_argument("--split", choices=["ke", "ue", "train"], help="a part of --split-file")
    where.add_argument("--scenes", nargs="+", type=Path, help="scan folders or roots holding them")
    ev.add_argument("--split-file", default="synthetic", help="a split in configs/splits (or a path), default synthetic")
    ev.add_argument("--scenes-root", type=Path, default=Path("runs/demo/scenes"), help="where the split's scans are (synthetic ones are made there)")
    ev.add_argument("--tasks-per-scene", type=_tasks_per_scene, default=50, help="a number, or 'all': every task of each scan once, in a seeded order")
    ev.add_argument("--max-steps", type=COUNT.arg(), default=100)
    ev.add_argument("--seed", type=SEED.arg(), default=0)
    ev.add_argument("--out", required=True, type=Path)
    ev.add_argument("--batched", action="store_true",
                    help="many tasks a step on the scans' lookup tables (a policy without memory; the same results, no single-decision ADT)")  # fmt: skip
    ev.add_argument("--batch-size", type=COUNT.arg(), default=256, help="tasks stepped together with --batched")
    ev.add_argument("--cmg", action="store_true", help="wrap the policy in the CMG memory (Algorithm 1)")
    ev.add_argument("--cmg-mode", choices=CMG_MODES, default="paper",
                    help="paper: Algorithm 1 as published (memory of successes); lifelong: also remembers failures (their actions are vetoed "
                         "on a later visit) and where each target was seen, and plans on the robot's own map first")  # fmt: skip
    ev.add_argument("--cmg-task-loops", action="store_true",
                    help="with --cmg (either mode): also veto a move this task already made from the same node and view, breaking a "
                         "loop in the task where it first closes (off by default)")  # fmt: skip
    ev.add_argument("--view-veto", type=UNIT.arg(), default=None, metavar="SHARE",
                    help="veto the policy's moves that the camera model says leave at most this share of the target's box in view, or "
                         "that the feasible-move mask rules out; it takes its best other (avdb/camera.py; e.g. 0.25; off by default)")  # fmt: skip
    ev.add_argument("--view-occlusion", action="store_true",
                    help="with --view-veto: what the depth image shows standing between the robot and the target after a move hides "
                         "that part of the box too (avdb.camera.occluded_share)")  # fmt: skip
    ev.add_argument("--u-th", type=UNIT.arg(), default=0.5, help="IoU threshold of eq. (7)")
    ev.add_argument("--cmg-odometry", choices=ODOMETRY_MODELS, default="measured",
                    help="measured: each move's pose change as odometry reports it (ours, default); eq6: the paper's idealised model")  # fmt: skip
    ev.add_argument("--odometry-noise", type=NON_NEGATIVE.arg(), default=0.0, help="relative Gaussian odometry noise (0.05 = 5%% of each move)")
    ev.add_argument("--view-tol", type=NON_NEGATIVE.arg(), default=None,
                    help="also require the stored view to match within this mean difference (off by default)")  # fmt: skip
    _gfe_flags(ev)
    ev.add_argument("--memory-dir", type=Path, default=None, help="load and save each scan's CMG here (survives restarts)")
    ev.add_argument("--memory-continue", action="store_true",
                    help="start each scan's task sequence from the memory --memory-dir already holds (refused otherwise)")  # fmt: skip
    ev.add_argument("--memory-from", type=Path, default=None, metavar="DIR",
                    help="known-environment protocol (with --cmg): each scan starts from the CMG of its home's first scan, read from "
                         "DIR/<scan>.cmg.json or built by running this policy's task sequence in DIR/<scan>/ first")  # fmt: skip
    ev.set_defaults(func=_cmd_eval)

    tr = sub.add_parser("train", help="train a policy with torchrl (lerobot-style flags: aod train gail --help)", add_help=False)
    tr.add_argument("algorithm", choices=["gail", "dqn", "reinforce", "dagger", "classifier"],
                    help="gail: GAIL-AOD (warm start + adversarial phase); dqn: DQN / D3QN (-C); reinforce: REINFORCE; dagger: DAgger with the "
                         "exact expert; classifier: the -C rewards' classifier")  # fmt: skip
    tr.add_argument("flags", nargs=argparse.REMAINDER, help="--policy.type/--policy.path, --dataset.*, --env.*, --steps, --output_dir, ...")
    tr.set_defaults(func=_cmd_train)

    rep = sub.add_parser("reproduce", help="the paper's experiments end to end: every table and figure, in KEEP/REPORT.md")
    rep.add_argument("--profile", default="quick", help="tiny, quick or full, or a study (configs/reproduce/NAME.json), or such a file")
    rep.add_argument("--seeds", type=NON_NEGATIVE_INT.arg(), nargs="+", default=None,
                     help="the training seeds to run, e.g. 0, or 1 2 (default: 0 to the profile's seeds - 1); the report covers every seed kept")  # fmt: skip
    rep.add_argument("--out", type=Path, default=None, help="work folder: scans, datasets, checkpoints (default runs/reproduce/PROFILE)")
    rep.add_argument("--keep", type=Path, default=None,
                     help="kept results: each step's record, the figures, REPORT.md; commit it (default docs/reproduction/PROFILE)")  # fmt: skip
    rep.add_argument("--rerun", action="append", default=[], metavar="GLOB",
                     help="run the steps matching this pattern again although their records are current (after a code change), e.g. 'seed*/drl/*'")  # fmt: skip
    rep.add_argument("--only", action="append", default=[], metavar="GLOB",
                     help="run only the steps matching this pattern that lack a current record, and the ones they read; the rest is left for a "
                          "later run, e.g. '*BC_with_depth*' for one row of a study and its evaluations")  # fmt: skip
    rep.add_argument("--trust-rebuilt", action="store_true",
                     help="keep the records that read a finished step rebuilt here for its files even where it did not make the same files "
                          "(a training on another CPU); by default they run again")  # fmt: skip
    rep.add_argument("--ray", default=None, metavar="ADDRESS", help="run the steps as Ray tasks on this cluster ('auto', 'HOST:PORT'; 'local': a cluster "
                     "of this machine's cores); the work folder must be one every worker sees")  # fmt: skip
    rep.add_argument("--report-only", action="store_true",
                     help="run nothing: write KEEP/REPORT.md from the kept records (every kept seed, or --seeds), e.g. after a study file gained rows "
                          "whose steps have not run")  # fmt: skip
    rep.add_argument("--scaling", nargs="+", default=None, metavar="STUDY",
                     help="train nothing: draw test SR against the number of train homes from these studies' kept records (e.g. many_homes_4 "
                     "many_homes_16 many_homes_64), in KEEP/SCALING.md (default docs/reproduction/SPLIT_scaling)")  # fmt: skip
    rep.set_defaults(func=_cmd_reproduce)

    demo = sub.add_parser("demo", help="the main job on the embedded default (synthetic split)")
    demo.add_argument("--out", type=Path, default=Path("runs/demo"))
    demo.add_argument("--split", default="synthetic")
    demo.add_argument("--workers", type=COUNT.arg(), default=None)
    demo.add_argument("--dataset-episodes", type=COUNT.arg(), default=2000, help="episodes of the demo LeRobot dataset")
    demo.add_argument("--resolution", type=_resolution, default=DemoConfig.resolution, help="WxH the policies see")
    demo.add_argument("--train-steps", type=COUNT.arg(), default=DemoConfig.train_steps, help="lerobot-train steps of the BC baseline")
    demo.add_argument("--paper-inputs", action="store_true",
                      help="the policies read the paper's inputs alone (image, box, feasible moves), not the target's distance from depth as well, and "
                           "decide done with the moves, not first from that distance")  # fmt: skip
    demo.add_argument("--gail-start", choices=GAIL_STARTS, default=DemoConfig.gail_start,
                      help="GAIL-AOD's generator starts as the BC (bc: --policy.init_from_bc) or fresh on its encoder (scratch)")  # fmt: skip
    demo.add_argument("--gail-warm-steps", type=NON_NEGATIVE_INT.arg(), default=DemoConfig.gail_warm_steps,
                      help="GAIL-AOD warm start: behaviour-cloning steps on expert windows (after the start)")  # fmt: skip
    demo.add_argument("--gail-steps", type=COUNT.arg(), default=DemoConfig.gail_steps, help="aod train gail iterations of the adversarial phase")
    demo.add_argument("--gail-lstm", type=COUNT.arg(), default=DemoConfig.gail_lstm, help="GAIL-AOD's LSTM hidden size")
    demo.add_argument("--tasks-per-scene", type=COUNT.arg(), default=50)
    demo.add_argument("--seed", type=SEED.arg(), default=0)
    demo.set_defaults(func=_cmd_demo)
    return p


def _check_output_paths(args: argparse.Namespace) -> None:
    """An output path under a regular file cannot be created: say so before any work starts."""
    for name in ("out", "root", "memory_dir"):
        value = getattr(args, name, None)
        if not isinstance(value, Path):
            continue
        for parent in value.parents:
            if parent.exists() and not parent.is_dir():
                raise AODInputError(f"--{name.replace('_', '-')} {value}: {parent} is a file, not a folder")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        _check_output_paths(args)
        return int(args.func(args) or 0)
    except (AODInputError, ConfigFieldError, FileNotFoundError, FileExistsError) as exc:
        # The project's own input errors end with one line naming the file, record and field; anything
        # else is a bug and keeps its traceback.
        if args.debug:
            raise
        print(f"aod: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
