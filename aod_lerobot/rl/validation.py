"""Validation during training: the long-term harness on tasks of the train scans (never the test
scans), with the policy in memory run exactly as `aod eval` runs a saved one."""

from __future__ import annotations

from pathlib import Path

from aod_lerobot.eval.agents import LeRobotAgent
from aod_lerobot.eval.harness import run_long_term

VALIDATION_SEED_OFFSET = 10_000  # validation task sequences differ from the test evaluation's (seed 0)


def validate(
    policy: object, preprocessor: object, postprocessor: object, scans: list[Path], tasks_per_scene: int, seed: int, *, envs: dict | None = None,
    image_features: dict | None = None,
) -> dict:  # fmt: skip
    """SR, APL, ... of `policy` on `tasks_per_scene` seeded tasks of each scan (its CMG feature, if it
    takes one, from the live memory; memory decisions off: this is the policy's own SR). `envs` keeps
    the scans loaded between validation points; `image_features`, the frozen encoder's per-image
    features, spare running the encoder on every frame."""
    # Each module's own mode, not the policy's: a trainer keeps a frozen encoder in eval mode under a policy in
    # train mode, and validation must leave the next update as it found it.
    modes = [(m, m.training) for m in policy.modules()]
    agent = LeRobotAgent.from_policy(policy, preprocessor, postprocessor)
    try:
        runner = agent
        if agent.uses_cmg_feature:
            from aod_lerobot.cmg import CMGAgent

            runner = CMGAgent(agent, use_memory=False)
        summary, _ = run_long_term(runner, scans, tasks_per_scene=tasks_per_scene, seed=seed + VALIDATION_SEED_OFFSET, resolution=agent.resolution,
                                   progress=False, envs=envs, image_features=image_features)  # fmt: skip
    finally:
        for module, training in modes:
            module.training = training
        policy.reset()
    return summary


def validation_point(
    log: object, policy: object, pre: object, post: object, scans: list[Path], cfg: object, step: int, seconds: float, *, envs: dict | None = None,
    image_features: dict | None = None,
) -> dict:  # fmt: skip
    """Validate and write the point of the learning curve (a "val" line of the run's metrics)."""
    import logging

    v = validate(policy, pre, post, scans, cfg.eval_tasks_per_scene, cfg.seed, envs=envs, image_features=image_features)
    log.write({"kind": "val", "step": step, "frames": step * cfg.collector.frames_per_batch, "seconds": seconds, "sr": v["sr"], "spl": v["spl"],
               "apl": v["apl"], "failures": v["failures"]})  # fmt: skip
    logging.info("step %d: validation SR %.3f", step, v["sr"])
    return v
