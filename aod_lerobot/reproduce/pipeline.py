"""The paper's experiments as one plan: scans -> expert data (four strategies) -> LeRobot datasets ->
every training (BC and BC-G and GAIL-AOD's warm starts by stock `lerobot-train`; GAIL-AOD's
adversarial phase, the deep-RL baselines and the -C rewards' classifier by `aod train`) -> every
evaluation (the long-term harness) -> the report.

Per seed: Table III's learned rows; Table V's GAIL-AOD per expert strategy; Table VI's GAIL-AOD without
the graph feature (with and without Algorithm 1); Fig. 10's GAIL-AOD per sub-CMG radius n; Table VII's
u_th sweep on KE, within a scan and with the memory carried from scan 1 (`eval.known_env`).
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
from aod_lerobot.reproduce.profile import DEFAULT_N, Profile

DRL: dict[str, list[str]] = {
    "REINFORCE": ["reinforce", "--policy.type=aod_reinforce"],
    "DQN": ["dqn", "--policy.type=aod_dqn", "--policy.variant=dqn"],
    "DQN-C": ["dqn", "--policy.type=aod_dqn", "--policy.variant=dqn_c"],
    "D3QN": ["dqn", "--policy.type=aod_dqn", "--policy.variant=d3qn"],
    "D3QN-C": ["dqn", "--policy.type=aod_dqn", "--policy.variant=d3qn_c"],
}
DEFAULT_U_TH = 0.5  # eq. (7)'s threshold the main rows use (the paper's best)
CHECKPOINT = Path("checkpoints") / "last" / "pretrained_model"


def gail_variants(p: Profile) -> dict[str, tuple[str, int, bool]]:
    """GAIL-AOD trainings of one seed: name -> (expert strategy, sub-CMG radius n, graph feature input)."""
    out = {s: (s, DEFAULT_N, True) for s in p.strategies}
    out["no_gfe"] = ("optimal", DEFAULT_N, False)  # Table VI, rows without the state input
    out.update({f"n{n}": ("optimal", n, True) for n in p.n_steps if n != DEFAULT_N})
    return out


def strategy_label(strategy: str) -> str:
    """The row of GAIL-AOD + CMG trained on `strategy`'s expert data (Table V)."""
    return "Ours" if strategy == "optimal" else f"Ours [{strategy} expert]"


def n_label(n: int) -> str:
    """The row of GAIL-AOD + CMG trained and evaluated at sub-CMG radius `n` (Fig. 10)."""
    return "Ours" if n == DEFAULT_N else f"Ours n={n}"


def u_label(u: float) -> str:
    """The row of GAIL-AOD + CMG at threshold `u` with a fresh CMG per scan (Table VII)."""
    return "Ours" if u == DEFAULT_U_TH else f"Ours u_th={u}"


def carried_label(u: float) -> str:
    """The KE row at threshold `u` whose CMG is carried from scan 1 (Table VII, `eval.known_env`)."""
    return f"Ours u_th={u}, memory from scan 1"


def evaluations(p: Profile) -> dict[str, dict]:
    """Every evaluated row of one seed: label -> what runs (a policy spec key), whether Algorithm 1
    decides (`memory`), its u_th, the parts it runs on and whether KE carries scan 1's memory."""
    rows: dict[str, dict] = {}

    def add(label: str, policy: str, memory: bool = False, u_th: float = DEFAULT_U_TH, parts: tuple[str, ...] = ("ke", "ue"), carried: bool = False) -> None:
        rows[label] = {"policy": policy, "memory": memory, "u_th": u_th, "parts": parts, "carried": carried}

    add("Expert", "expert")
    add("Random", "random")
    add("Forward", "forward")
    for m in DRL:
        add(m, f"drl/{m}")
    add("BC", "bc")
    add("GAIL-AOD", "gail/optimal")
    add("BC-G", "bcg", memory=True)
    add("Ours", "gail/optimal", memory=True)
    for s in p.strategies:
        if s != "optimal":
            add(strategy_label(s), f"gail/{s}", memory=True)
    add("GAIL-AOD without GFE", "gail/no_gfe")
    add("GAIL-AOD without GFE + Algorithm 1", "gail/no_gfe", memory=True)
    for n in p.n_steps:
        if n != DEFAULT_N:
            add(n_label(n), f"gail/n{n}", memory=True)
    for u in p.u_th:
        if u != DEFAULT_U_TH:
            add(u_label(u), "gail/optimal", memory=True, u_th=u)
        add(carried_label(u), "gail/optimal", memory=True, u_th=u, parts=("ke",), carried=True)
    return rows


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
    lerobot = {"batch": p.batch_size, "seed": seed}
    images = out / "lerobot" / "optimal_images"
    plan.add(f"seed{seed}/bc", {**lerobot, "steps": p.bc_steps}, ["dataset/images"],
             partial(_lerobot_train, "aod_bc", images, d / "bc", p.bc_steps, p.batch_size, seed, ["--policy.use_cmg_feature=false"]))  # fmt: skip
    plan.add(f"seed{seed}/bcg", {**lerobot, "steps": p.bc_steps}, ["dataset/images"],
             partial(_lerobot_train, "aod_bc", images, d / "bcg", p.bc_steps, p.batch_size, seed, []))  # fmt: skip
    bc = d / "bc" / CHECKPOINT
    variants, rows = gail_variants(p), evaluations(p)
    for variant, (strategy, n, use_gfe) in variants.items():
        feats = f"seed{seed}/features/{strategy}_n{n}"
        if feats not in plan.steps:
            plan.add(feats, {"n_step": n, "resolution": p.resolution}, [f"expert/{strategy}", f"seed{seed}/bc"],
                     partial(_feature_dataset, out, p, strategy, n, bc, d / "lerobot" / f"features_{strategy}_n{n}"))  # fmt: skip
        root = d / "lerobot" / f"features_{strategy}_n{n}"
        extra = [f"--policy.pretrained_backbone_weights={bc}", f"--policy.lstm_hidden_size={p.gail_lstm}", f"--policy.gfe_n_step={n}",
                 f"--policy.use_cmg_feature={str(use_gfe).lower()}"]  # fmt: skip
        plan.add(f"seed{seed}/gail_warm/{variant}", {**lerobot, "steps": p.gail_warm_steps, "lstm": p.gail_lstm, "gfe": use_gfe}, [feats],
                 partial(_lerobot_train, "gail_aod", root, d / "gail_warm" / variant, p.gail_warm_steps, p.batch_size, seed, extra))  # fmt: skip
        flags = [f"--policy.path={d / 'gail_warm' / variant / CHECKPOINT}", "--dataset.repo_id=local/features", f"--dataset.root={root}",
                 f"--feature_cache_dir={out / 'feature_cache'}"]  # fmt: skip
        plan.add(f"seed{seed}/gail/{variant}", {"steps": p.gail_steps, "seed": seed}, [f"seed{seed}/gail_warm/{variant}"],
                 partial(_aod_train, out, p, "gail", flags, d / "gail" / variant, p.gail_steps, seed))  # fmt: skip
    w, h = p.resolution
    for method, (algo, *flags) in DRL.items():
        flags = [*flags, "--policy.push_to_hub=false", "--policy.device=cpu", f"--env.observation_width={w}", f"--env.observation_height={h}",
                 f"--reward.classifier_path={out / 'classifier'}"]  # fmt: skip
        plan.add(f"seed{seed}/drl/{method}", {"steps": p.drl_steps, "seed": seed}, ["scenes", "classifier"],
                 partial(_aod_train, out, p, algo, flags, d / "drl" / method, p.drl_steps, seed))  # fmt: skip
    checkpoints = {"bc": f"seed{seed}/bc", "bcg": f"seed{seed}/bcg", **{f"gail/{v}": f"seed{seed}/gail/{v}" for v in variants},
                   **{f"drl/{m}": f"seed{seed}/drl/{m}" for m in DRL}}  # fmt: skip
    for label, row in rows.items():
        policy = row["policy"]
        spec = policy if policy in ("expert", "random", "forward") else str(d / policy / CHECKPOINT)
        deps = [checkpoints[policy]] if policy in checkpoints else ["scenes"]
        for part in row["parts"]:
            name = f"seed{seed}/eval/{label}/{part}"
            settings = {"tasks": p.tasks_per_scene, "memory": row["memory"], "u_th": row["u_th"], "carried": row["carried"], "seed": seed}
            plan.add(name, settings, deps, partial(_evaluate, out, p, spec, part, row, seed, d / "eval" / _slug(label) / part))
    if seed == 0:  # Table IV: one seed's networks
        for method in ("REINFORCE", "DQN", "D3QN", "BC", "BC-G", "GAIL-AOD"):
            policy = rows[method]["policy"]
            plan.add(f"seed0/cost/{method}", {}, [checkpoints[policy]], partial(_cost, d / policy / CHECKPOINT))


def _slug(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_=." else "_" for c in label)


def _scans(out: Path, p: Profile, part: str) -> list[Path]:
    key = {"ke": "ke_test", "ue": "ue_test", "train": "train"}[part]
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
    return {"checkpoint": str(run / CHECKPOINT)}


def _aod_train(out: Path, p: Profile, algo: str, flags: list[str], run: Path, steps: int, seed: int) -> dict:
    """`aod train <algo>` with these flags, in this process."""
    from aod_lerobot.rl.logging import read_metrics
    from aod_lerobot.rl.train import main as train_main

    _fresh(run)
    scans = json.dumps([str(x) for x in _scans(out, p, "train")])
    argv = [*flags, f"--env.scene_dirs={scans}", f"--steps={steps}", f"--save_freq={steps}", f"--env_eval_freq={max(1, steps // 4)}",
            f"--eval_tasks_per_scene={p.val_tasks_per_scene}", f"--output_dir={run}", f"--seed={seed}"]  # fmt: skip
    with _logged(run.with_name(run.name + ".log"), ["aod", "train", algo, *argv]):
        train_main(algo, argv)
    val = [(r["step"], r["sr"]) for r in read_metrics(run) if r.get("kind") == "val"]
    return {"checkpoint": str(run / CHECKPOINT), "val_sr": val}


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

    agent, resolution = make_eval_agent(spec, seed, memory=row["memory"], u_th=row["u_th"], resolution=p.resolution)
    scans = _scans(out, p, part)
    carried = None
    if row["carried"]:
        carried = carry_memories(agent, scans, out / "scenes", tasks_per_scene=p.tasks_per_scene, seed=seed, resolution=resolution,
                                 save_to=dest / "memory_from", progress=False)  # fmt: skip
    summary, results = run_long_term(agent, scans, tasks_per_scene=p.tasks_per_scene, seed=seed, resolution=resolution, progress=False)
    if carried is not None:
        summary["memory_from"] = carried
    write_results(dest, summary, results)
    keep = ("sr", "spl", "apl", "adt", "tasks", "successes", "failures", "path_length_bins", "memory_share", "branch_share")
    return {**{k: summary[k] for k in keep}, "tasks_file": str(dest / "tasks.jsonl"), "optimal_apl": _optimal_apl(results),
            "divergence": first_divergences(results, scans)}  # fmt: skip


def _optimal_apl(results: list) -> float:
    """The exact expert's mean length over the tasks this method solved (APL on the same tasks)."""
    ok = [r.optimal_length for r in results if r.success]
    return sum(ok) / len(ok) if ok else float("nan")


def _cost(checkpoint: Path) -> dict:
    from aod_lerobot.eval.cost import decision_cost

    return decision_cost(checkpoint)


def run_reproduce(out: Path, p: Profile, seeds: int | None = None, *, progress: bool = True, command: str = "") -> Path:
    """Run (or resume) the whole plan under `out` and write `out/REPORT.md`; returns its path."""
    import time

    from aod_lerobot.reproduce.report import write_report

    out.mkdir(parents=True, exist_ok=True)
    seed_list = list(range(seeds or p.seeds))
    plan = build_plan(out, p, seed_list)
    t0 = time.perf_counter()
    plan.run(progress=progress)
    return write_report(out, p, plan, seed_list, command=command, wall_s=time.perf_counter() - t0)
