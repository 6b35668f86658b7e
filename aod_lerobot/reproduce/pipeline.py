"""The paper's experiments as one plan: scans -> expert data (four strategies) -> LeRobot datasets ->
every training (BC and BC-G by stock `lerobot-train`; GAIL-AOD's warm starts, its adversarial phases on
the batched env, DAgger, the deep-RL baselines and the instance classifier by `aod train`) -> every
evaluation (the batched env for rows without memory, else the long-term harness). The step functions live in
`reproduce/steps.py`. The report (`reproduce/report.py`) reads the results; the rows
both use live in `reproduce/rows.py`.

Each step's settings name every profile field and input that changes what it writes, so that its key
moves exactly when its output would (`tests/test_reproduce.py` changes each field and checks).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

from aod_lerobot.policies.gail_aod.configuration_gail_aod import start_as_bc_flags
from aod_lerobot.reproduce.plan import Plan
from aod_lerobot.reproduce.profile import PlanSettings, Profile, adt_settings
from aod_lerobot.reproduce.rows import DRL, DRL_REWARD, PAPER_INPUTS, evaluations, gail_start, gail_variants
from aod_lerobot.reproduce.steps import (
    CHECKPOINT,
    WEIGHTS,
    aod_train,
    decision_cost_of,
    drl_flags,
    drl_key,
    evaluate,
    expert_data,
    feature_dataset,
    image_dataset,
    image_dataset_root,
    lerobot_train,
    make_scenes,
    slug,
    split_spec,
    train_classifier,
)


def build_plan(out: Path, p: Profile, seeds: list[int], *, keep: Path | None = None, stamp: dict | None = None) -> Plan:
    """The plan of these seeds: files under `out`, step records under `keep` (default `out`)."""
    plan = Plan(out, keep, stamp or {})
    plan_data(plan, out, p, p.strategies)
    plan.add(
        "classifier", {"steps": p.classifier_steps}, ["scenes"], partial(train_classifier, out, p), [out / "classifier" / "metrics.json"], reproducible=False
    )
    for seed in seeds:
        _plan_seed(plan, out, p, seed)
    return plan


def plan_data(plan: Plan, out: Path, p: PlanSettings, strategies: tuple[str, ...]) -> None:
    """The steps every seed reads: the split's scans, each strategy's expert data and the optimal data's
    image dataset (`lerobot/optimal_images`); a study (`reproduce.study`) plans the same."""
    split = split_spec(p)
    scans = [out / "scenes" / s for part in ("train", "ke_test", "ue_test") for s in split[part]]
    plan.add("scenes", {"split": split}, [], partial(make_scenes, out, p), scans)
    for s in strategies:
        plan.add(f"expert/{s}", {"strategy": s, "episodes": p.dataset_episodes}, ["scenes"], partial(expert_data, out, p, s),
                 [out / "expert" / f"{s}.jsonl", out / "expert" / f"{s}_sample.jsonl"])  # fmt: skip
    plan.add("dataset/images", {"resolution": p.resolution}, ["expert/optimal"], partial(image_dataset, out, p),
             [image_dataset_root(out) / "meta" / "info.json"])  # fmt: skip


def _plan_seed(plan: Plan, out: Path, p: Profile, seed: int) -> None:
    d = out / f"seed{seed}"
    res = {"resolution": p.resolution}
    lerobot = {"batch": p.batch_size, "seed": seed, "steps": p.bc_steps}
    images = image_dataset_root(out)
    plan.add(f"seed{seed}/bc", lerobot, ["dataset/images"],
             partial(lerobot_train, "aod_bc", images, d / "bc", p.bc_steps, p.batch_size, seed, ["--policy.use_cmg_feature=false", *PAPER_INPUTS]),
             [d / "bc" / WEIGHTS], reproducible=False)  # fmt: skip
    plan.add(f"seed{seed}/bcg", lerobot, ["dataset/images"],
             partial(lerobot_train, "aod_bc", images, d / "bcg", p.bc_steps, p.batch_size, seed, [*PAPER_INPUTS]), [d / "bcg" / WEIGHTS],
             reproducible=False)  # fmt: skip
    bc = d / "bc" / CHECKPOINT
    cache = f"--feature_cache_dir={out / 'feature_cache'}"
    train_run = {"val_tasks": p.val_tasks_per_scene, "seed": seed}
    for variant, (strategy, n, use_gfe) in gail_variants(p, seed).items():
        feats = f"seed{seed}/features/{strategy}_n{n}"
        root = d / "lerobot" / f"features_{strategy}_n{n}"
        if feats not in plan.steps:
            plan.add(feats, {"n_step": n, **res}, [f"expert/{strategy}", f"seed{seed}/bc"], partial(feature_dataset, out, p, strategy, n, bc, root),
                     [root / "meta" / "info.json"])  # fmt: skip
        data = ["--dataset.repo_id=local/features", f"--dataset.root={root}", cache]
        policy = [f"--policy.pretrained_backbone_weights={bc}", f"--policy.lstm_hidden_size={p.gail_lstm}", f"--policy.gfe_n_step={n}",
                  f"--policy.use_cmg_feature={str(use_gfe).lower()}", "--policy.push_to_hub=false", *PAPER_INPUTS]  # fmt: skip
        start = gail_start(strategy)
        if start == "bc":
            warm, warm_settings = ["--policy.type=gail_aod", *policy, *data, *start_as_bc_flags(bc)], {"start": "bc"}
        else:
            warm, warm_settings = ["--policy.type=gail_aod", *policy, *data, f"--gail.warm_start_steps={p.gail_warm_steps}"], {"steps": p.gail_warm_steps}
        plan.add(f"seed{seed}/gail_warm/{variant}", {**warm_settings, "lstm": p.gail_lstm, "gfe": use_gfe, **train_run}, [feats],
                 partial(aod_train, out, p, "gail", warm, d / "gail_warm" / variant, 0, seed), [d / "gail_warm" / variant / WEIGHTS],
                 reproducible=False)  # fmt: skip
        frames = p.gail_frames if variant == "optimal" else p.variant_frames
        adv = [f"--policy.path={d / 'gail_warm' / variant / CHECKPOINT}", *data]
        plan.add(f"seed{seed}/gail/{variant}", {"frames": frames, **train_run}, [f"seed{seed}/gail_warm/{variant}"],
                 partial(aod_train, out, p, "gail", adv, d / "gail" / variant, None, seed, frames=frames), [d / "gail" / variant / WEIGHTS],
                 reproducible=False)  # fmt: skip
    # DAgger with the exact expert: BC + DAgger, and GAIL-AOD from a DAgger warm start.
    feats = d / "lerobot" / "features_optimal_n3"
    dagger = {"iterations": p.dagger_iterations, "updates": p.dagger_updates, **train_run}
    updates = f"--dagger.updates_per_iteration={p.dagger_updates}"
    plan.add(f"seed{seed}/dagger/bc", dagger, [f"seed{seed}/bc"],
             partial(aod_train, out, p, "dagger", [f"--policy.path={bc}", cache, updates], d / "dagger" / "bc", p.dagger_iterations, seed),
             [d / "dagger" / "bc" / WEIGHTS], reproducible=False)  # fmt: skip
    flags = [f"--policy.path={d / 'gail_warm' / 'optimal' / CHECKPOINT}", "--dataset.repo_id=local/features", f"--dataset.root={feats}", cache, updates]
    plan.add(f"seed{seed}/dagger/gail_warm", dagger, [f"seed{seed}/gail_warm/optimal"],
             partial(aod_train, out, p, "dagger", flags, d / "dagger" / "gail_warm", p.dagger_iterations, seed),
             [d / "dagger" / "gail_warm" / WEIGHTS], reproducible=False)  # fmt: skip
    flags = [f"--policy.path={d / 'dagger' / 'gail_warm' / CHECKPOINT}", "--dataset.repo_id=local/features", f"--dataset.root={feats}", cache]
    plan.add(f"seed{seed}/gail/dagger", {"frames": p.gail_frames, **train_run}, [f"seed{seed}/dagger/gail_warm"],
             partial(aod_train, out, p, "gail", flags, d / "gail" / "dagger", None, seed, frames=p.gail_frames),
             [d / "gail" / "dagger" / WEIGHTS], reproducible=False)  # fmt: skip
    for method, (algo, *flags) in DRL.items():
        flags = [*flags, *drl_flags(out / "classifier", cache)]
        if algo == "reinforce":
            flags.append(f"--reward.kind={DRL_REWARD[method]}")
        plan.add(f"seed{seed}/drl/{method}", {"frames": p.drl_frames, **drl_key(algo), **res, **train_run}, ["scenes", "classifier"],
                 partial(aod_train, out, p, algo, flags, d / "drl" / method, None, seed, frames=p.drl_frames),
                 [d / "drl" / method / WEIGHTS], reproducible=False)  # fmt: skip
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
            settings |= adt_settings(p, row["memory"])
            dest = d / "eval" / slug(label) / part
            plan.add(f"seed{seed}/eval/{label}/{part}", settings, deps, partial(evaluate, out, p, spec, part, row, seed, dest, tasks))
    if seed == 0:  # Table IV: one seed's networks
        rows = evaluations(p, seed)
        for method in ("REINFORCE", "DQN", "D3QN", "BC", "BC-G", "GAIL-AOD"):
            policy = rows[method]["policy"]
            plan.add(f"seed0/cost/{method}", {}, [f"seed0/{policy}"], partial(decision_cost_of, d / policy / CHECKPOINT))
