"""The reproduction's steps: each a function of the plan's settings that writes its files under `OUT`
and returns its result (a JSON-able dict for its record). `reproduce.pipeline` (the paper's plan) and
`reproduce.study` (the learner studies) plan them."""

from __future__ import annotations

import json
import logging
import shutil
import sys
import zlib
from collections.abc import Iterator
from contextlib import contextmanager, redirect_stderr, redirect_stdout
from pathlib import Path

from aod_lerobot.atomic import write_json
from aod_lerobot.avdb.synth.generate import load_split, make_split
from aod_lerobot.demo import lerobot_train_command
from aod_lerobot.errors import AODInputError
from aod_lerobot.ranges import check_ranges
from aod_lerobot.reproduce.profile import PlanSettings

CHECKPOINT = Path("checkpoints") / "last" / "pretrained_model"
WEIGHTS = CHECKPOINT / "model.safetensors"  # written last by a saved policy: a training's product
# lerobot-train steps between a training step's checkpoints: what an interrupted step resumes from (a many-homes
# training is hours on 2 cores; a session is not). `aod train` steps save at each of their validations.
RESUME_EVERY = 1000


def sample_key(scene: str, start: str, target: str) -> int:
    """A stable order of tasks, the same for every strategy, so that each one's dataset holds the same tasks."""
    return zlib.crc32(f"{scene}/{start}/{target}".encode())


def slug(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_=." else "_" for c in label)


def split_spec(p: PlanSettings) -> dict:
    """The plan's split, its train scans cut to the first `train_homes` where a study sets it (a point of
    the scaling figure: every point shares the split's test scans)."""
    spec = load_split(p.split)
    n = getattr(p, "train_homes", None)
    return spec if n is None else {**spec, "train": spec["train"][:n]}


def scans_of(out: Path, p: PlanSettings, part: str) -> list[Path]:
    key = {"ke": "ke_test", "ue": "ue_test", "train": "train"}[part.removesuffix("_all")]
    return [out / "scenes" / s for s in split_spec(p)[key]]


# -- steps --------------------------------------------------------------------------------------
def make_scenes(out: Path, p: PlanSettings) -> dict:
    from aod_lerobot.reproduce.stats import split_statistics

    parts = make_split(p.split, out / "scenes", progress=False, train_homes=getattr(p, "train_homes", None))
    return {"parts": {k: [x.name for x in v] for k, v in parts.items()}, "statistics": split_statistics(parts, out / "pictures")}


def expert_data(out: Path, p: PlanSettings, strategy: str) -> dict:
    from aod_lerobot.expert import generate, write_trajectories
    from aod_lerobot.expert.generate import write_trajectory_meta

    train = scans_of(out, p, "train")
    report = generate(train, strategy, progress=False)
    path = out / "expert" / f"{strategy}.jsonl"
    write_trajectories(path, report.trajectories)
    write_trajectory_meta(path, train, report, 1.0)
    from aod_lerobot.expert.sample import stratified_sample

    ordered = sorted(report.trajectories, key=lambda t: sample_key(t.scene, t.start, t.target))
    sample = stratified_sample(ordered, p.dataset_episodes, lambda t: t.scene, order=lambda t: sample_key(t.scene, t.start, t.target))
    write_trajectories(path.with_name(f"{strategy}_sample.jsonl"), sample)
    write_trajectory_meta(path.with_name(f"{strategy}_sample.jsonl"), train, report, 1.0)
    s = report.summary()
    lengths = [len(t) for t in report.trajectories]
    return {"tasks": s["tasks"], "trajectories": s["trajectories"], "apl": s["apl"], "in_view_share": s["in_view_share"], "sample": len(sample),
            "max_length": max(lengths, default=0), "skipped": dict(s["skipped"])}  # fmt: skip


def image_dataset_root(out: Path, optimal: bool = False, move_outcomes: bool = False) -> Path:
    """Where `image_dataset` writes: `lerobot/optimal_images`, `lerobot/optimal_images_sets` with `optimal`,
    `lerobot/optimal_images_outcomes` with `move_outcomes`."""
    return out / "lerobot" / ("optimal_images_sets" if optimal else "optimal_images_outcomes" if move_outcomes else "optimal_images")


def image_dataset(out: Path, p: PlanSettings, optimal: bool = False, move_outcomes: bool = False) -> dict:
    """The optimal expert data's image dataset; `optimal`: with the exact expert's optimal actions beside
    each frame (for `--policy.optimal_set_loss`); `move_outcomes`: with each move's outcome for the target's
    view (for `--policy.move_outcome_loss`)."""
    from aod_lerobot.datasets import export_dataset

    root = image_dataset_root(out, optimal, move_outcomes)
    r = export_dataset(out / "expert" / "optimal_sample.jsonl", "local/aod_optimal", root, resolution=p.resolution,
                       overwrite=True, cmg_feature=True, progress=False, optimal=optimal, move_outcomes=move_outcomes)  # fmt: skip
    return {"episodes": r["episodes"], "frames": r["frames"], "seconds": r["seconds"]}


def feature_dataset(out: Path, p: PlanSettings, strategy: str, n: int, bc: Path, root: Path) -> dict:
    from aod_lerobot.cmg import GFEConfig
    from aod_lerobot.datasets import export_dataset

    r = export_dataset(out / "expert" / f"{strategy}_sample.jsonl", "local/features", root, resolution=p.resolution, overwrite=True, cmg_feature=True,
                       gfe=GFEConfig(n_step=n), image_features=str(bc), images=False, feature_cache_dir=out / "feature_cache", progress=False)  # fmt: skip
    return {"episodes": r["episodes"], "frames": r["frames"], "seconds": r["seconds"]}


@contextmanager
def _logged(log: Path, cmd: list[str], append: bool = False) -> Iterator[None]:
    """Everything a training prints goes to `log` (the command it stands for on the first line; a resumed
    one's log goes on after the interrupted one's), and the logging handlers it installs go away with it, so
    that the plan's progress display stays one line."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("a" if append else "w") as fh, redirect_stdout(fh), redirect_stderr(fh):
        fh.write(("resumed: " if append else "") + " ".join(cmd) + "\n")
        try:
            yield
        except BaseException as exc:
            raise RuntimeError(f"{cmd[0]} {' '.join(cmd[1:3])} failed; see {log}") from exc
        finally:
            root.handlers[:] = handlers
            root.setLevel(level)


def _fresh(run: Path) -> None:
    if run.exists():
        shutil.rmtree(run)  # the trainers refuse an existing output folder unless resuming
    run.parent.mkdir(parents=True, exist_ok=True)


def _resume_or_start(run: Path, argv: list[str]) -> int | None:
    """The step `run`'s last checkpoint holds when an interrupted run of these very `argv` left it (the trainer
    then goes on from there: `--resume=true --config_path=...`); otherwise None, and `run` is emptied for a
    fresh start. The argv are kept beside the run, so a checkpoint of other settings is never resumed."""
    marker = run.with_name(run.name + ".argv.json")
    state = run / "checkpoints" / "last" / "training_state" / "training_step.json"
    if marker.is_file() and json.loads(marker.read_text()) == argv and state.is_file() and (run / CHECKPOINT / "train_config.json").is_file():
        return int(json.loads(state.read_text())["step"])
    _fresh(run)
    write_json(marker, argv)
    return None


def _resume_flags(run: Path) -> list[str]:
    return ["--resume=true", f"--config_path={run / CHECKPOINT / 'train_config.json'}"]


def lerobot_train(policy_type: str, dataset: Path, run: Path, steps: int, batch: int, seed: int, extra: list[str]) -> dict:
    """Stock lerobot-train, in this process: the same entry point as the console script (its `train`,
    after registering plugins), without paying its start-up per training."""
    from lerobot.scripts import lerobot_train as stock_train
    from lerobot.utils.import_utils import register_third_party_plugins

    cmd = lerobot_train_command(policy_type, dataset, "local/" + dataset.name, run, steps, batch, seed, extra)
    argv = [*cmd[1:], f"--save_freq={min(steps, RESUME_EVERY)}"]  # the last flag wins
    resumed = _resume_or_start(run, argv)
    with _logged(run.with_name(run.name + ".log"), ["lerobot-train", *argv], append=resumed is not None):
        saved = sys.argv
        # lerobot's resume reads every setting from the checkpoint's train_config.json and its data order is
        # sample-exact (dropout's masks after it are drawn afresh).
        sys.argv = ["lerobot-train", *(argv if resumed is None else _resume_flags(run))]
        try:
            register_third_party_plugins()
            stock_train.train()
        finally:
            sys.argv = saved
    return {"checkpoint": f"{run.parent.name}/{run.name}/{CHECKPOINT}", **({"resumed_from": resumed} if resumed is not None else {})}


def average_weights(run: Path, from_step: int, dest: Path) -> dict:
    """A bc row's checkpoints from `from_step` on, averaged into one saved policy at `dest` (`policies.averaging`)."""
    from aod_lerobot.policies.averaging import average_checkpoints, run_checkpoints

    paths = run_checkpoints(run, from_step)
    average_checkpoints(paths, dest, overwrite=True)
    return {"checkpoints": [int(x.parent.name) for x in paths], "policy": f"{dest.parent.name}/{dest.name}"}


def aod_train(out: Path, p: PlanSettings, algo: str, flags: list[str], run: Path, steps: int | None, seed: int, *, frames: int | None = None) -> dict:
    """`aod train <algo>` with these flags, in this process: `steps` iterations, or a frame budget."""
    from aod_lerobot.rl.logging import last_quarter_gauges, read_metrics
    from aod_lerobot.rl.train import main as train_main

    scans = json.dumps([str(x) for x in scans_of(out, p, "train")])
    w, h = p.resolution
    length = [f"--collector.total_frames={frames}"] if frames is not None else [f"--steps={steps}"]
    budget = frames // 4096 if frames is not None else steps
    every = max(1, (budget or 4) // 8)
    argv = [*flags, f"--env.scene_dirs={scans}", f"--env.observation_width={w}", f"--env.observation_height={h}", *length,
            f"--save_freq={every}", f"--env_eval_freq={every}", f"--eval_tasks_per_scene={p.val_tasks_per_scene}", f"--output_dir={run}",
            f"--seed={seed}"]  # fmt: skip
    resumed = _resume_or_start(run, argv)
    with _logged(run.with_name(run.name + ".log"), ["aod", "train", algo, *argv], append=resumed is not None):
        # `aod train` refuses a resume whose settings differ from the checkpoint's; a DQN's replay buffer starts afresh.
        train_main(algo, argv if resumed is None else _resume_flags(run))
    rows = read_metrics(run)
    val = [(r["step"], r["frames"], r["seconds"], r["sr"]) for r in rows if r.get("kind") == "val"]
    train = [r for r in rows if r.get("kind") == "train"]
    return {"checkpoint": str((run / CHECKPOINT).relative_to(out)), "val_sr": val, "frames": train[-1]["frames"] if train else 0,
            "seconds": train[-1]["seconds"] if train else 0.0, "failures": _rollout_failures(train), "gauges": last_quarter_gauges(rows),
            **({"resumed_from": resumed} if resumed is not None else {})}  # fmt: skip


def _rollout_failures(train: list[dict]) -> dict:
    """Why the last iterations' rollouts ended in failure (the batched env's failure codes)."""
    keys = sorted({k for r in train for k in r if k.startswith("fail_")})
    tail = train[-max(1, len(train) // 10) :]
    return {k.removeprefix("fail_"): sum(r.get(k, 0) for r in tail) for k in keys}


def drl_flags(classifier: Path, cache: str) -> list[str]:
    """What every deep-RL baseline's `aod train` is given besides its own flags: the instance classifier as
    its frozen encoder and as the "-C" rewards' confidence, on the CPU, not pushed."""
    return ["--policy.push_to_hub=false", "--policy.device=cpu", f"--reward.classifier_path={classifier}",
            f"--policy.pretrained_backbone_weights={classifier}", cache]  # fmt: skip


def drl_key(algo: str) -> dict:
    """What a deep-RL step's key adds for its algorithm, so that the records kept under an older default run
    again: the Q-learners' dense reward became potential-based (`envs.rewards`; REINFORCE kept the plain one), and
    REINFORCE gained an entropy bonus (`rl.configs.ReinforceConfig`)."""
    from aod_lerobot.rl.configs import ReinforceConfig

    return {"dense_reward": "potential"} if algo == "dqn" else {"entropy_coeff": ReinforceConfig().entropy_coeff}


def train_classifier(out: Path, p: PlanSettings) -> dict:
    from aod_lerobot.rl.train import main as train_main

    run = out / "classifier"
    _fresh(run)
    scans = json.dumps([str(x) for x in scans_of(out, p, "train")])
    argv = [f"--env.scene_dirs={scans}", f"--env.split_file={p.split}", f"--env.scenes_root={out / 'scenes'}", f"--steps={p.classifier_steps}",
            f"--output_dir={run}"]  # fmt: skip
    with _logged(out / "classifier.log", ["aod", "train", "classifier", *argv]):
        train_main("classifier", argv)
    return {"accuracy": json.loads((run / "metrics.json").read_text())["accuracy"]}


def evaluate(out: Path, p: PlanSettings, spec: str, part: str, row: dict, seed: int, dest: Path, tasks: int | str) -> dict:
    """One row on one part's scans (`part`: train, ke or ue, a suffix `_all` allowed), `tasks` per scan."""
    from aod_lerobot.eval import run_long_term, write_results
    from aod_lerobot.eval.agents import make_eval_agent
    from aod_lerobot.eval.analysis import failure_geometry, load_scenes
    from aod_lerobot.eval.batched import can_batch, run_batched
    from aod_lerobot.eval.known_env import carry_memories
    from aod_lerobot.reproduce.stats import first_divergences

    # A row without the memory's decisions has neither veto (the study's check refuses them there).
    agent, resolution = make_eval_agent(spec, seed, memory=row["memory"], u_th=row["u_th"], resolution=p.resolution, mode=row["mode"],
                                        map_plans=row.get("map_plans", True), task_loops=row.get("task_loops", False),
                                        view_veto=row.get("view_veto"), view_occlusion=row.get("view_occlusion", False))  # fmt: skip
    configure_policy(agent, row.get("policy_config", {}), spec)
    scans = scans_of(out, p, part)
    carried = None
    if row["carried"]:
        carried = carry_memories(agent, scans, out / "scenes", tasks_per_scene=p.tasks_per_scene, seed=seed, resolution=resolution,
                                 save_to=dest / "memory_from", progress=False)  # fmt: skip
    if not row["memory"] and can_batch(agent):
        # Without memory the tasks are independent: all at once on the batched env (the harness's sequences and
        # outcomes, `eval.batched`), and ADT — one decision's time — from the harness on a sample.
        summary, results = run_batched(agent, scans, tasks_per_scene=tasks, seed=seed, resolution=resolution, progress=False)
        sample_agent, _ = make_eval_agent(spec, seed, resolution=p.resolution)
        configure_policy(sample_agent, row.get("policy_config", {}), spec)
        sample, _ = run_long_term(sample_agent, scans, tasks_per_scene=p.adt_tasks_per_scene, seed=seed, resolution=resolution, progress=False)
        summary |= {"adt": sample["adt"], "adt_tasks": sample["tasks"], "evaluated": "batched"}
    else:
        summary, results = run_long_term(agent, scans, tasks_per_scene=tasks, seed=seed, resolution=resolution, progress=False)
        summary["evaluated"] = "harness"
    if carried is not None:
        summary["memory_from"] = carried
    write_results(dest, summary, results)
    # Where the failures happened (the move that lost the target, the box before it, SR by the task's length),
    # while the per-task files exist; on the train scans too, whose per-decision reliability is the gap's other end.
    scenes = load_scenes(scans)  # loaded once for both analyses
    geometry = {"geometry": failure_geometry(results, scenes)}
    keep = ("sr", "spl", "apl", "adt", "tasks", "successes", "failures", "path_length_bins", "memory_share", "branch_share", "evaluated",
            "sr_first_quarter", "sr_last_quarter", "tasks_with_veto")  # fmt: skip
    return {**{k: summary[k] for k in keep}, "tasks_file": str((dest / "tasks.jsonl").relative_to(out)), "optimal_apl": _optimal_apl(results),
            "divergence": first_divergences(results, scans, scenes), "sequence": outcome_sequences(results),
            **geometry, **({"memory_from": carried} if carried is not None else {})}  # fmt: skip


# The parts each policy measure is taken on: a move's accuracy in every part, the box sensitivity in the homes
# trained on and the unseen ones (issue 26's comparison).
MEASURE_PARTS = {"decisions": ("train", "ke", "ue"), "box_sensitivity": ("train", "ue")}


def policy_measures(out: Path, p: PlanSettings, spec: str, seed: int, states: int) -> dict:
    """How a saved `aod_bc` decides against the exact expert, at `states` states per scan of each part
    (`eval.analysis`): the per-decision accuracy (task starts: a move among the optimal ones; goal states:
    `done`) and P(forward) by the box's offset from the image centre beside the expert's share."""
    from aod_lerobot.eval.agents import LeRobotAgent
    from aod_lerobot.eval.analysis import action_probability_by_box, decision_accuracy

    agent = LeRobotAgent(spec)
    measure = {"decisions": decision_accuracy, "box_sensitivity": action_probability_by_box}
    return {k: {part: measure[k](agent, scans_of(out, p, part), n_states=states, seed=seed) for part in parts} for k, parts in MEASURE_PARTS.items()}


def configure_policy(agent: object, changes: dict, spec: str) -> None:
    """Set fields of the saved policy's config for this evaluation (a study row's `policy_config`), the CMG
    wrapper looked through; a field the config lacks is an error naming it."""
    if not changes:
        return
    policy = getattr(getattr(agent, "inner", agent), "policy", None)
    if policy is None:
        raise AODInputError(f"{spec}: policy_config {changes!r} needs a saved lerobot policy, not {getattr(agent, 'name', agent)!r}")
    for name, value in changes.items():
        if not hasattr(policy.config, name):
            raise AODInputError(f"{spec}: policy_config field {name!r} is not a field of {policy.config.type}'s config")
        setattr(policy.config, name, value)
    check_ranges(policy.config, f"{spec}: policy_config field ")


def outcome_sequences(results: list) -> dict[str, dict[str, str]]:
    """Per scan, in task-sequence order, each task's outcome ("1" success) and whether a veto fired in it:
    what the kept record needs to compare two rows task by task (outcomes a veto changed, the worst scan)
    once the per-task files are gone."""
    per: dict[str, dict[str, str]] = {}
    for r in sorted(results, key=lambda r: (r.scene, r.index)):
        s = per.setdefault(r.scene, {"success": "", "veto": ""})
        s["success"] += "1" if r.success else "0"
        s["veto"] += "1" if "veto" in r.branches else "0"
    return per


def _optimal_apl(results: list) -> float:
    """The exact expert's mean length over the tasks this method solved (APL on the same tasks)."""
    ok = [r.optimal_length for r in results if r.success]
    return sum(ok) / len(ok) if ok else float("nan")


def decision_cost_of(checkpoint: Path) -> dict:
    from aod_lerobot.eval.cost import decision_cost

    return decision_cost(checkpoint)
