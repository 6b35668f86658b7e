"""The paper's experiments as one plan: scans -> expert data (four strategies) -> LeRobot datasets ->
every training (BC and BC-G by stock `lerobot-train`; GAIL-AOD's warm starts, its adversarial phases on
the batched env, DAgger, the deep-RL baselines and the instance classifier by `aod train`) -> every
evaluation (the long-term harness). The report (`reproduce/report.py`) reads the results; the rows
both use live in `reproduce/rows.py`.

Each step's settings name every profile field and input that changes what it writes, so that its key
moves exactly when its output would (`tests/test_reproduce.py` changes each field and checks).
"""

from __future__ import annotations

import json
import logging
import shutil
import sys
import zlib
from collections.abc import Iterator
from contextlib import contextmanager, redirect_stderr, redirect_stdout
from functools import partial
from pathlib import Path

from aod_lerobot.avdb.synth.generate import load_split, make_split
from aod_lerobot.demo import lerobot_train_command
from aod_lerobot.reproduce.plan import Plan
from aod_lerobot.reproduce.profile import Profile
from aod_lerobot.reproduce.rows import DRL, DRL_REWARD, evaluations, gail_variants

CHECKPOINT = Path("checkpoints") / "last" / "pretrained_model"


def sample_key(scene: str, start: str, target: str) -> int:
    """A stable order of tasks, the same for every strategy, so that each one's dataset holds the same tasks."""
    return zlib.crc32(f"{scene}/{start}/{target}".encode())


def build_plan(out: Path, p: Profile, seeds: list[int]) -> Plan:
    plan = Plan(out)
    split = load_split(p.split)
    plan.add("scenes", {"split": split}, [], partial(_scenes, out, p))
    for s in p.strategies:
        plan.add(f"expert/{s}", {"strategy": s, "episodes": p.dataset_episodes}, ["scenes"], partial(_expert, out, p, s))
    plan.add("dataset/images", {"resolution": p.resolution}, ["expert/optimal"], partial(_image_dataset, out, p))
    plan.add("classifier", {"steps": p.classifier_steps}, ["scenes"], partial(_classifier, out, p))
    for seed in seeds:
        _plan_seed(plan, out, p, seed)
    return plan


def _plan_seed(plan: Plan, out: Path, p: Profile, seed: int) -> None:
    d = out / f"seed{seed}"
    res = {"resolution": p.resolution}
    lerobot = {"batch": p.batch_size, "seed": seed, "steps": p.bc_steps}
    images = out / "lerobot" / "optimal_images"
    plan.add(f"seed{seed}/bc", lerobot, ["dataset/images"],
             partial(_lerobot_train, "aod_bc", images, d / "bc", p.bc_steps, p.batch_size, seed, ["--policy.use_cmg_feature=false"]))  # fmt: skip
    plan.add(f"seed{seed}/bcg", lerobot, ["dataset/images"], partial(_lerobot_train, "aod_bc", images, d / "bcg", p.bc_steps, p.batch_size, seed, []))
    bc = d / "bc" / CHECKPOINT
    cache = f"--feature_cache_dir={out / 'feature_cache'}"
    train_run = {"val_tasks": p.val_tasks_per_scene, "seed": seed}
    for variant, (strategy, n, use_gfe) in gail_variants(p, seed).items():
        feats = f"seed{seed}/features/{strategy}_n{n}"
        root = d / "lerobot" / f"features_{strategy}_n{n}"
        if feats not in plan.steps:
            plan.add(feats, {"n_step": n, **res}, [f"expert/{strategy}", f"seed{seed}/bc"], partial(_feature_dataset, out, p, strategy, n, bc, root))
        data = ["--dataset.repo_id=local/features", f"--dataset.root={root}", cache]
        policy = [f"--policy.pretrained_backbone_weights={bc}", f"--policy.lstm_hidden_size={p.gail_lstm}", f"--policy.gfe_n_step={n}",
                  f"--policy.use_cmg_feature={str(use_gfe).lower()}", "--policy.push_to_hub=false"]  # fmt: skip
        warm = ["--policy.type=gail_aod", *policy, *data, f"--gail.warm_start_steps={p.gail_warm_steps}"]
        plan.add(f"seed{seed}/gail_warm/{variant}", {"steps": p.gail_warm_steps, "lstm": p.gail_lstm, "gfe": use_gfe, **train_run}, [feats],
                 partial(_aod_train, out, p, "gail", warm, d / "gail_warm" / variant, 0, seed))  # fmt: skip
        frames = p.gail_frames if variant == "optimal" else p.variant_frames
        adv = [f"--policy.path={d / 'gail_warm' / variant / CHECKPOINT}", *data]
        plan.add(f"seed{seed}/gail/{variant}", {"frames": frames, **train_run}, [f"seed{seed}/gail_warm/{variant}"],
                 partial(_aod_train, out, p, "gail", adv, d / "gail" / variant, None, seed, frames=frames))  # fmt: skip
    # DAgger with the exact expert: BC + DAgger, and GAIL-AOD from a DAgger warm start.
    feats = d / "lerobot" / "features_optimal_n3"
    dagger = {"iterations": p.dagger_iterations, "updates": p.dagger_updates, **train_run}
    updates = f"--dagger.updates_per_iteration={p.dagger_updates}"
    plan.add(f"seed{seed}/dagger/bc", dagger, [f"seed{seed}/bc"],
             partial(_aod_train, out, p, "dagger", [f"--policy.path={bc}", cache, updates], d / "dagger" / "bc", p.dagger_iterations, seed))  # fmt: skip
    flags = [f"--policy.path={d / 'gail_warm' / 'optimal' / CHECKPOINT}", "--dataset.repo_id=local/features", f"--dataset.root={feats}", cache, updates]
    plan.add(f"seed{seed}/dagger/gail_warm", dagger, [f"seed{seed}/gail_warm/optimal"],
             partial(_aod_train, out, p, "dagger", flags, d / "dagger" / "gail_warm", p.dagger_iterations, seed))  # fmt: skip
    flags = [f"--policy.path={d / 'dagger' / 'gail_warm' / CHECKPOINT}", "--dataset.repo_id=local/features", f"--dataset.root={feats}", cache]
    plan.add(f"seed{seed}/gail/dagger", {"frames": p.gail_frames, **train_run}, [f"seed{seed}/dagger/gail_warm"],
             partial(_aod_train, out, p, "gail", flags, d / "gail" / "dagger", None, seed, frames=p.gail_frames))  # fmt: skip
    for method, (algo, *flags) in DRL.items():
        flags = [*flags, "--policy.push_to_hub=false", "--policy.device=cpu", f"--reward.classifier_path={out / 'classifier'}",
                 f"--policy.pretrained_backbone_weights={out / 'classifier'}", cache]  # fmt: skip
        if algo == "reinforce":
            flags.append(f"--reward.kind={DRL_REWARD[method]}")
        plan.add(f"seed{seed}/drl/{method}", {"frames": p.drl_frames, **res, **train_run}, ["scenes", "classifier"],
                 partial(_aod_train, out, p, algo, flags, d / "drl" / method, None, seed, frames=p.drl_frames))  # fmt: skip
    trainings = [name.split("/", 1)[1] for name in plan.steps if name.startswith(f"seed{seed}/") and "/eval/" not in name]
    for label, row in evaluations(p, seed).items():
        policy = row["policy"]
        spec = policy if policy in ("expert", "random", "forward") else str(d / policy / CHECKPOINT)
        deps = [f"seed{seed}/{policy}"] if policy in trainings else ["scenes"]
        for part in row["parts"]:
            tasks = "all" if part.endswith("_all") else p.tasks_per_scene
            settings = {"tasks": tasks, "memory": row["memory"], "u_th": row["u_th"], "carried": row["carried"], "seed": seed}
            if row["mode"] != "paper":  # settings recorded before the lifelong mode existed stay valid
                settings["mode"] = row["mode"]
            plan.add(f"seed{seed}/eval/{label}/{part}", settings, deps, partial(_evaluate, out, p, spec, part, row, seed, d / "eval" / _slug(label) / part))
    if seed == 0:  # Table IV: one seed's networks
        rows = evaluations(p, seed)
        for method in ("REINFORCE", "DQN", "D3QN", "BC", "BC-G", "GAIL-AOD"):
            policy = rows[method]["policy"]
            plan.add(f"seed0/cost/{method}", {}, [f"seed0/{policy}"], partial(_cost, d / policy / CHECKPOINT))


def _slug(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_=." else "_" for c in label)


def _scans(out: Path, p: Profile, part: str) -> list[Path]:
    key = {"ke": "ke_test", "ue": "ue_test", "train": "train"}[part.removesuffix("_all")]
    return [out / "scenes" / s for s in load_split(p.split)[key]]


# -- steps --------------------------------------------------------------------------------------
def _scenes(out: Path, p: Profile) -> dict:
    from aod_lerobot.reproduce.stats import split_statistics

    parts = make_split(p.split, out / "scenes", progress=False)
    return {"parts": {k: [x.name for x in v] for k, v in parts.items()}, "statistics": split_statistics(parts, out / "pictures")}


def _expert(out: Path, p: Profile, strategy: str) -> dict:
    from aod_lerobot.expert import generate, write_trajectories
    from aod_lerobot.expert.generate import write_trajectory_meta

    train = _scans(out, p, "train")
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


def _image_dataset(out: Path, p: Profile) -> dict:
    from aod_lerobot.datasets import export_dataset

    r = export_dataset(out / "expert" / "optimal_sample.jsonl", "local/aod_optimal", out / "lerobot" / "optimal_images", resolution=p.resolution,
                       overwrite=True, cmg_feature=True, progress=False)  # fmt: skip
    return {"episodes": r["episodes"], "frames": r["frames"], "seconds": r["seconds"]}


def _feature_dataset(out: Path, p: Profile, strategy: str, n: int, bc: Path, root: Path) -> dict:
    from aod_lerobot.cmg import GFEConfig
    from aod_lerobot.datasets import export_dataset

    r = export_dataset(out / "expert" / f"{strategy}_sample.jsonl", "local/features", root, resolution=p.resolution, overwrite=True, cmg_feature=True,
                       gfe=GFEConfig(n_step=n), image_features=str(bc), images=False, feature_cache_dir=out / "feature_cache", progress=False)  # fmt: skip
    return {"episodes": r["episodes"], "frames": r["frames"], "seconds": r["seconds"]}


@contextmanager
def _logged(log: Path, cmd: list[str]) -> Iterator[None]:
    """Everything a training prints goes to `log` (the command it stands for on the first line), and
    the logging handlers it installs go away with it, so that the plan's progress display stays one line."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("w") as fh, redirect_stdout(fh), redirect_stderr(fh):
        fh.write(" ".join(cmd) + "\n")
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


def _lerobot_train(policy_type: str, dataset: Path, run: Path, steps: int, batch: int, seed: int, extra: list[str]) -> dict:
    """Stock lerobot-train, in this process: the same entry point as the console script (its `train`,
    after registering plugins), without paying its start-up per training."""
    from lerobot.scripts import lerobot_train
    from lerobot.utils.import_utils import register_third_party_plugins

    _fresh(run)
    cmd = lerobot_train_command(policy_type, dataset, "local/" + dataset.name, run, steps, batch, seed, extra)
    saved = sys.argv
    with _logged(run.with_name(run.name + ".log"), ["lerobot-train", *cmd[1:]]):
        sys.argv = ["lerobot-train", *cmd[1:]]
        try:
            register_third_party_plugins()
            lerobot_train.train()
        finally:
            sys.argv = saved
    return {"checkpoint": f"{run.parent.name}/{run.name}/{CHECKPOINT}"}


def _aod_train(out: Path, p: Profile, algo: str, flags: list[str], run: Path, steps: int | None, seed: int, *, frames: int | None = None) -> dict:
    """`aod train <algo>` with these flags, in this process: `steps` iterations, or a frame budget."""
    from aod_lerobot.rl.logging import read_metrics
    from aod_lerobot.rl.train import main as train_main

    _fresh(run)
    scans = json.dumps([str(x) for x in _scans(out, p, "train")])
    w, h = p.resolution
    length = [f"--collector.total_frames={frames}"] if frames is not None else [f"--steps={steps}"]
    budget = frames // 4096 if frames is not None else steps
    argv = [*flags, f"--env.scene_dirs={scans}", f"--env.observation_width={w}", f"--env.observation_height={h}", *length,
            f"--save_freq={max(1, budget or 1)}", f"--env_eval_freq={max(1, (budget or 4) // 8)}", f"--eval_tasks_per_scene={p.val_tasks_per_scene}",
            f"--output_dir={run}", f"--seed={seed}"]  # fmt: skip
    with _logged(run.with_name(run.name + ".log"), ["aod", "train", algo, *argv]):
        train_main(algo, argv)
    rows = read_metrics(run)
    val = [(r["step"], r["frames"], r["seconds"], r["sr"]) for r in rows if r.get("kind") == "val"]
    train = [r for r in rows if r.get("kind") == "train"]
    return {"checkpoint": str((run / CHECKPOINT).relative_to(out)), "val_sr": val, "frames": train[-1]["frames"] if train else 0,
            "seconds": train[-1]["seconds"] if train else 0.0, "failures": _rollout_failures(train)}  # fmt: skip


def _rollout_failures(train: list[dict]) -> dict:
    """Why the last iterations' rollouts ended in failure (the batched env's failure codes)."""
    keys = sorted({k for r in train for k in r if k.startswith("fail_")})
    tail = train[-max(1, len(train) // 10) :]
    return {k.removeprefix("fail_"): sum(r.get(k, 0) for r in tail) for k in keys}


def _classifier(out: Path, p: Profile) -> dict:
    from aod_lerobot.rl.train import main as train_main

    run = out / "classifier"
    _fresh(run)
    scans = json.dumps([str(x) for x in _scans(out, p, "train")])
    argv = [f"--env.scene_dirs={scans}", f"--env.split_file={p.split}", f"--env.scenes_root={out / 'scenes'}", f"--steps={p.classifier_steps}",
            f"--output_dir={run}"]  # fmt: skip
    with _logged(out / "classifier.log", ["aod", "train", "classifier", *argv]):
        train_main("classifier", argv)
    return {"accuracy": json.loads((run / "metrics.json").read_text())["accuracy"]}


def _evaluate(out: Path, p: Profile, spec: str, part: str, row: dict, seed: int, dest: Path) -> dict:
    from aod_lerobot.eval import run_long_term, write_results
    from aod_lerobot.eval.agents import make_eval_agent
    from aod_lerobot.eval.known_env import carry_memories
    from aod_lerobot.reproduce.stats import first_divergences

    agent, resolution = make_eval_agent(spec, seed, memory=row["memory"], u_th=row["u_th"], resolution=p.resolution, mode=row["mode"])
    scans = _scans(out, p, part)
    carried = None
    if row["carried"]:
        carried = carry_memories(agent, scans, out / "scenes", tasks_per_scene=p.tasks_per_scene, seed=seed, resolution=resolution,
                                 save_to=dest / "memory_from", progress=False)  # fmt: skip
    tasks = "all" if part.endswith("_all") else p.tasks_per_scene
    summary, results = run_long_term(agent, scans, tasks_per_scene=tasks, seed=seed, resolution=resolution, progress=False)
    if carried is not None:
        summary["memory_from"] = carried
    write_results(dest, summary, results)
    keep = ("sr", "spl", "apl", "adt", "tasks", "successes", "failures", "path_length_bins", "memory_share", "branch_share")
    return {**{k: summary[k] for k in keep}, "tasks_file": str((dest / "tasks.jsonl").relative_to(out)), "optimal_apl": _optimal_apl(results),
            "divergence": first_divergences(results, scans)}  # fmt: skip


def _optimal_apl(results: list) -> float:
    """The exact expert's mean length over the tasks this method solved (APL on the same tasks)."""
    ok = [r.optimal_length for r in results if r.success]
    return sum(ok) / len(ok) if ok else float("nan")


def _cost(checkpoint: Path) -> dict:
    from aod_lerobot.eval.cost import decision_cost

    return decision_cost(checkpoint)
