"""REINFORCE [10], `aod train reinforce`: on-policy batches of episodes, the returns' advantage over a
learned baseline (torchrl `ReinforceLoss` with a TD(1), i.e. Monte-Carlo, value estimator), the
classification reward of [6], [10]."""

from __future__ import annotations

import time
from pathlib import Path

import torch
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.random_utils import set_seed
from torchrl.objectives import ReinforceLoss
from torchrl.objectives.utils import ValueEstimators
from tqdm.auto import tqdm

from aod_lerobot.errors import AODInputError
from aod_lerobot.rl.checkpoint import load_checkpoint, save_checkpoint
from aod_lerobot.rl.common import collector_for, env_factory, episode_metrics, iteration_seed, policy_image_features, setup_run
from aod_lerobot.rl.configs import ReinforceTrainConfig
from aod_lerobot.rl.logging import MetricsLog, plot_learning_curves
from aod_lerobot.rl.modules import policy_and_baseline
from aod_lerobot.rl.rewards import run_reward
from aod_lerobot.rl.validation import validation_point


def train_reinforce(cfg: ReinforceTrainConfig) -> Path:
    cfg.validate()
    if cfg.policy.type != "aod_reinforce":
        raise AODInputError(f"aod train reinforce trains an aod_reinforce policy, got {cfg.policy.type!r} (pass --policy.type=aod_reinforce)")
    set_seed(cfg.seed)
    policy = make_policy(cfg.policy, env_cfg=cfg.env)
    preprocessor, postprocessor = make_pre_post_processors(cfg.policy, pretrained_path=cfg.policy.pretrained_path)
    run = setup_run(cfg, policy)
    policy.train()
    wrap = run_reward(cfg, cfg.reward.kind)
    from_features = policy.config.freeze_backbone
    features = policy_image_features(policy, run.scans, run.resolution, cfg.feature_cache_dir) if from_features else None
    env_fn = env_factory(cfg, policy, features, pixels=False if from_features else "uint8", wrap=wrap)
    env = env_fn()
    actor, critic = policy_and_baseline(policy, env.action_spec, from_features)
    loss = ReinforceLoss(actor, critic)
    loss.make_value_estimator(ValueEstimators.TDLambda, gamma=cfg.reinforce.gamma, lmbda=1.0)
    optimizers = {"policy": torch.optim.Adam(policy.get_optim_params(), lr=cfg.optimizer.lr)}
    start = load_checkpoint(cfg.checkpoint_path, optimizers) if cfg.resume else 0
    collector = collector_for(cfg, env, actor, env_fn)
    collector.update_policy_weights_()
    log = MetricsLog(cfg.output_dir, resume=cfg.resume)
    if cfg.env_eval_freq > 0 and start == 0:
        validation_point(log, policy, preprocessor, postprocessor, run.scans, cfg, 0, 0.0)
    it = iter(collector)
    last = None
    t0 = time.perf_counter()
    try:
        for step in tqdm(range(start + 1, cfg.steps + 1), desc=f"reinforce {cfg.job_name}", unit="it", initial=start, total=cfg.steps):
            iteration_seed(cfg.seed, step, collector)
            data = next(it)
            out = loss(data)
            total = out["loss_actor"] + cfg.reinforce.critic_coeff * out["loss_value"]
            optimizers["policy"].zero_grad(set_to_none=True)
            total.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(policy.get_optim_params(), cfg.reinforce.max_grad_norm)
            optimizers["policy"].step()
            collector.update_policy_weights_()
            metrics = {
                "kind": "train", "step": step, "frames": step * cfg.collector.frames_per_batch, "seconds": time.perf_counter() - t0,
                "loss_actor": out["loss_actor"].item(), "loss_value": out["loss_value"].item(), "grad_norm": float(grad_norm),
                "reward": data["next", "reward"].mean().item(), **episode_metrics(data),
            }  # fmt: skip
            if step % cfg.log_freq == 0 or step == cfg.steps:
                log.write(metrics)
            if cfg.env_eval_freq > 0 and (step % cfg.env_eval_freq == 0 or step == cfg.steps):
                validation_point(log, policy, preprocessor, postprocessor, run.scans, cfg, step, metrics["seconds"])
            if cfg.save_checkpoint and (step % cfg.save_freq == 0 or step == cfg.steps):
                last = save_checkpoint(cfg, step, policy, optimizers, preprocessor, postprocessor)
    finally:
        collector.shutdown()
        plot_learning_curves(cfg.output_dir, title=f"REINFORCE ({cfg.job_name})")
    return last
