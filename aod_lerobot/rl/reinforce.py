"""REINFORCE [10], `aod train reinforce`: on-policy batches of episodes, the returns' advantage over a
learned baseline (torchrl `ReinforceLoss` with a TD(1), i.e. Monte-Carlo, value estimator), the
classification reward of [6], [10]."""

from __future__ import annotations

import time
from pathlib import Path

import torch
from torch.distributions import Categorical
from torchrl.objectives import ReinforceLoss
from torchrl.objectives.utils import ValueEstimators
from tqdm.auto import tqdm

from aod_lerobot.rl.checkpoint import load_checkpoint
from aod_lerobot.rl.common import IterationLog, collector_for, episode_metrics, iteration_seed, setup_online
from aod_lerobot.rl.configs import ReinforceTrainConfig
from aod_lerobot.rl.logging import plot_learning_curves
from aod_lerobot.rl.modules import policy_and_baseline
from aod_lerobot.rl.rewards import run_reward


def train_reinforce(cfg: ReinforceTrainConfig) -> Path:
    hint, reward = "--policy.type=aod_reinforce", lambda _: run_reward(cfg, cfg.reward.kind, cfg.reinforce.gamma)
    policy, preprocessor, postprocessor, run, env_fn, env, from_features, features = setup_online(cfg, "reinforce", "aod_reinforce", hint, reward)
    actor, critic = policy_and_baseline(policy, env.action_spec, from_features)
    loss = ReinforceLoss(actor, critic)
    loss.make_value_estimator(ValueEstimators.TDLambda, gamma=cfg.reinforce.gamma, lmbda=1.0)
    optimizers = {"policy": torch.optim.Adam(policy.get_optim_params(), lr=cfg.optimizer.lr)}
    start = load_checkpoint(cfg.checkpoint_path, optimizers) if cfg.resume else 0
    collector = collector_for(cfg, env, actor, env_fn)
    collector.update_policy_weights_()
    book = IterationLog(cfg, policy, (preprocessor, postprocessor), run.scans, optimizers, start, features)
    it = iter(collector)
    t0 = time.perf_counter() - book.log.seconds_before  # a resumed run's clock goes on
    try:
        for step in tqdm(range(start + 1, cfg.steps + 1), desc=f"reinforce {cfg.job_name}", unit="it", initial=start, total=cfg.steps):
            iteration_seed(cfg.seed, step, collector)
            t_collect = time.perf_counter()
            data = next(it)
            t_update = time.perf_counter()
            out = loss(data)
            total = out["loss_actor"] + cfg.reinforce.critic_coeff * out["loss_value"]
            if cfg.reinforce.entropy_coeff > 0:
                entropy = actor.get_dist(data.copy()).entropy().mean()  # a forward with gradients, on a copy: `data` keeps its keys
                total = total - cfg.reinforce.entropy_coeff * entropy
            else:  # for the log only: the batch's own logits, from these weights
                entropy = Categorical(logits=data["logits"]).entropy().mean()
            optimizers["policy"].zero_grad(set_to_none=True)
            total.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(policy.get_optim_params(), cfg.reinforce.max_grad_norm)
            optimizers["policy"].step()
            collector.update_policy_weights_()
            now = time.perf_counter()
            metrics = {
                "kind": "train", "step": step, "frames": step * cfg.collector.frames_per_batch, "seconds": now - t0, "collect_s": t_update - t_collect,
                "update_s": now - t_update, "frames_per_s": data.numel() / (now - t_collect),
                "loss_actor": out["loss_actor"].item(), "loss_value": out["loss_value"].item(), "entropy": entropy.item(), "grad_norm": float(grad_norm),
                "reward": data["next", "reward"].mean().item(), **episode_metrics(data),
            }  # fmt: skip
            book.end_iteration(step, metrics)
    finally:
        collector.shutdown()
        plot_learning_curves(cfg.output_dir, title=f"REINFORCE ({cfg.job_name})")
    return book.last
