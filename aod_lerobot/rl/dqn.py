"""The Q-learning baselines of Table III, `aod train dqn` (the loop of torchrl's sota-implementations/dqn):

    collector frames (epsilon-greedy, torchrl `EGreedyModule`) -> a prioritized replay buffer (a
    torchrl `TensorDictReplayBuffer` with the proportional sampler of `rl/replay.py`: torchrl's own
    needs its C++ extension, which does not load on the locked stack) -> `DQNLoss` (a delayed target
    network, double Q for D3QN) on sampled batches, priorities updated from the TD errors -> hard
    target updates.

The reward is the box reward (DQN, D3QN) or the classification reward (DQN-C, D3QN-C), by the variant.
A resumed run restores the Q-network, its optimiser and the RNG; the replay buffer and the target
network start afresh from the restored weights.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import torch
from tensordict.nn import TensorDictSequential as Seq
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.modules import EGreedyModule
from torchrl.objectives import DQNLoss, HardUpdate
from tqdm.auto import tqdm

from aod_lerobot.rl.checkpoint import load_checkpoint
from aod_lerobot.rl.common import IterationLog, collector_for, episode_metrics, iteration_seed, setup_online
from aod_lerobot.rl.configs import DQNConfig, DQNTrainConfig
from aod_lerobot.rl.logging import plot_learning_curves
from aod_lerobot.rl.modules import q_value_actor
from aod_lerobot.rl.replay import ProportionalPrioritizedSampler
from aod_lerobot.rl.rewards import run_reward


def q_loss(policy: object, qnet: object, d: DQNConfig) -> DQNLoss:
    """torchrl's DQNLoss with a delayed target network; double Q-learning for the D3QN variants."""
    loss = DQNLoss(qnet, loss_function="l2", delay_value=True, double_dqn=policy.config.double_dqn)
    loss.make_value_estimator(gamma=d.gamma)
    return loss


def replay_buffer(d: DQNConfig) -> TensorDictReplayBuffer:
    """The proportional prioritized replay of DQN [9] (priorities from the TD errors)."""
    sampler = ProportionalPrioritizedSampler(d.buffer_size, alpha=d.prioritized_alpha, beta=d.prioritized_beta)
    return TensorDictReplayBuffer(storage=LazyTensorStorage(d.buffer_size), sampler=sampler, batch_size=d.batch_size, priority_key="td_error")


def train_dqn(cfg: DQNTrainConfig) -> Path:
    hint = "--policy.type=aod_dqn --policy.variant=..."
    reward = lambda p: run_reward(cfg, p.config.reward, cfg.dqn.gamma)  # noqa: E731
    policy, preprocessor, postprocessor, run, env_fn, env, from_features, features = setup_online(cfg, "dqn", "aod_dqn", hint, reward)
    qnet = q_value_actor(policy, env.action_spec_unbatched, from_features)
    d = cfg.dqn
    greedy = EGreedyModule(spec=env.action_spec_unbatched, annealing_num_steps=d.annealing_frames, eps_init=d.eps_start, eps_end=d.eps_end)
    explore = Seq(qnet, greedy)
    loss = q_loss(policy, qnet, d)
    updates = d.updates(cfg.collector.frames_per_batch)
    target = HardUpdate(loss, value_network_update_interval=max(1, round(d.target_update_frames / cfg.collector.frames_per_batch * updates)))
    buffer = replay_buffer(d)
    optimizers = {"policy": torch.optim.Adam(policy.get_optim_params(), lr=cfg.optimizer.lr)}
    start = load_checkpoint(cfg.checkpoint_path, optimizers) if cfg.resume else 0
    collector = collector_for(cfg, env, explore, env_fn)
    collector.update_policy_weights_()
    book = IterationLog(cfg, policy, (preprocessor, postprocessor), run.scans, optimizers, start, features)
    it = iter(collector)
    frames = start * cfg.collector.frames_per_batch
    t0 = time.perf_counter() - book.log.seconds_before  # a resumed run's clock goes on
    try:
        for step in tqdm(range(start + 1, cfg.steps + 1), desc=f"{policy.config.variant} {cfg.job_name}", unit="it", initial=start, total=cfg.steps):
            iteration_seed(cfg.seed, step, collector)
            t_collect = time.perf_counter()
            data = next(it)
            t_update = time.perf_counter()
            frames += data.numel()
            greedy.step(data.numel())
            buffer.extend(data.reshape(-1))
            losses = []
            if frames >= d.init_random_frames:
                for _ in range(updates):
                    sample = buffer.sample()
                    out = loss(sample)
                    optimizers["policy"].zero_grad(set_to_none=True)
                    out["loss"].backward()
                    torch.nn.utils.clip_grad_norm_(policy.get_optim_params(), d.max_grad_norm)
                    optimizers["policy"].step()
                    target.step()
                    buffer.update_priority(sample["index"], sample["td_error"])
                    losses.append(out["loss"].item())
            collector.update_policy_weights_()
            now = time.perf_counter()
            metrics = {
                "kind": "train", "step": step, "frames": frames, "seconds": now - t0, "collect_s": t_update - t_collect, "update_s": now - t_update,
                "frames_per_s": data.numel() / (now - t_collect), "q_loss": sum(losses) / len(losses) if losses else None,
                "epsilon": float(greedy.eps), "q_value": data["chosen_action_value"].mean().item(), **episode_metrics(data),
            }  # fmt: skip
            book.end_iteration(step, metrics)
    finally:
        collector.shutdown()
        plot_learning_curves(cfg.output_dir, title=f"{policy.config.variant.upper()} ({cfg.job_name})")
    logging.info("last checkpoint %s", book.last)
    return book.last
