"""GAIL-AOD's adversarial phase, `aod train gail` (the loop of torchrl's sota-implementations/gail,
with A2C in place of PPO, as the paper's A3C generator):

    collector frames -> discriminator update (GAILLoss, expert frames of the LeRobot dataset against
    the collected ones) -> reward r = -log(1 - D(s, a)) in place of the env's -> GAE advantages ->
    A2CLoss for actor and critic -> next iteration.

The generator starts from a warm start (`--policy.path`, e.g. behaviour cloning by stock
`lerobot-train --policy.type=gail_aod`) or from scratch (`--policy.type=gail_aod`).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.random_utils import set_seed
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.modules import set_recurrent_mode
from torchrl.objectives import A2CLoss, GAILLoss
from torchrl.objectives.value import GAE
from tqdm.auto import tqdm

from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.gail_aod.configuration_gail_aod import OBS_IMAGE, OBS_IMAGE_FEATURES, OBS_STATE
from aod_lerobot.policies.gail_aod.modeling_gail_aod import GAILAODPolicy, onehot
from aod_lerobot.rl.checkpoint import load_checkpoint
from aod_lerobot.rl.common import IterationLog, collector_for, env_factory, episode_metrics, iteration_seed, policy_image_features, setup_run
from aod_lerobot.rl.configs import GAILConfig, GAILTrainConfig
from aod_lerobot.rl.logging import plot_learning_curves
from aod_lerobot.rl.modules import actor_critic, discriminator_module

EPS = 1e-8


def gail_reward(d: torch.Tensor, kind: str) -> torch.Tensor:
    """The generator's reward from D(s, a), the discriminator's probability that (s, a) is the expert's."""
    d = d.clamp(EPS, 1 - EPS)
    if kind == "gail":
        return -torch.log(1 - d)
    if kind == "airl":
        return torch.log(d) - torch.log(1 - d)
    if kind == "log_d":
        return torch.log(d)
    raise AODInputError(f"unknown GAIL reward {kind!r}")


FINE_TUNE_LR = 3e-5


def generator_lr(cfg: GAILTrainConfig) -> float:
    if cfg.gail.generator_lr is not None:
        return cfg.gail.generator_lr
    return FINE_TUNE_LR if cfg.policy.pretrained_path else cfg.optimizer.lr


class ExpertFrames:
    """The expert's (discriminator observation, one-hot action) pairs of a LeRobot dataset, in a torchrl
    replay buffer (states and actions only: no image is decoded unless the discriminator sees them)."""

    def __init__(self, dataset: LeRobotDataset, policy: GAILAODPolicy) -> None:
        cols = [OBS_STATE, "action"]
        needs_images = policy.config.discriminator_input == "state+image"
        if needs_images and OBS_IMAGE_FEATURES in dataset.meta.features:
            cols.append(OBS_IMAGE_FEATURES)
        data = dataset.hf_dataset.select_columns(cols).with_format("torch")[:]
        state = data[OBS_STATE].float()
        feats = None
        if needs_images:
            feats = data[OBS_IMAGE_FEATURES].float() if OBS_IMAGE_FEATURES in cols else self._encode(dataset, policy)
        obs = policy.discriminator_observation(state, feats)
        act = onehot(data["action"], policy.config.n_actions)
        self.size = len(obs)
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(self.size), sampler=RandomSampler())
        self.buffer.extend(TensorDict({"observation": obs, "action": act}, batch_size=[self.size]))

    @staticmethod
    @torch.no_grad()
    def _encode(dataset: LeRobotDataset, policy: GAILAODPolicy) -> torch.Tensor:
        images = dataset.hf_dataset.select_columns([OBS_IMAGE]).with_format("torch")
        out = []
        for a in range(0, len(images), 256):
            batch = images[a : a + 256][OBS_IMAGE].float()
            batch = batch / 255.0 if batch.max() > 1.5 else batch
            out.append(policy.encoder(batch))
        return torch.cat(out)

    def sample(self, n: int) -> TensorDict:
        return self.buffer.sample(n)


def discriminator_step(loss: GAILLoss, optimizer: torch.optim.Optimizer, expert: ExpertFrames, policy_obs: torch.Tensor,
                       policy_act: torch.Tensor, cfg: GAILConfig) -> dict:  # fmt: skip
    """One update of D on `discriminator_batch_size` expert frames against as many collected ones."""
    n = min(cfg.discriminator_batch_size, len(policy_obs))
    idx = torch.randperm(len(policy_obs))[:n]
    td = expert.sample(n)
    td.set(loss.tensor_keys.collector_observation, policy_obs[idx])
    td.set(loss.tensor_keys.collector_action, policy_act[idx])
    out = loss(td)
    optimizer.zero_grad(set_to_none=True)
    out["loss"].backward()
    optimizer.step()
    return {"d_loss": out["loss"].item(), **({"d_gp": out["gp_loss"].item()} if "gp_loss" in out.keys() else {})}


def train_gail(cfg: GAILTrainConfig) -> Path:
    """Run `cfg.steps` iterations (from its checkpoint when resuming); returns the last checkpoint."""
    cfg.validate()
    set_seed(cfg.seed)
    dataset = LeRobotDataset(cfg.dataset.repo_id, root=cfg.dataset.root, revision=cfg.dataset.revision)
    if cfg.policy.type != "gail_aod":
        raise AODInputError(f"aod train gail trains a gail_aod policy, got {cfg.policy.type!r} (pass --policy.type=gail_aod or a gail_aod --policy.path)")
    policy: GAILAODPolicy = make_policy(cfg.policy, ds_meta=dataset.meta)
    preprocessor, postprocessor = make_pre_post_processors(cfg.policy, pretrained_path=cfg.policy.pretrained_path, dataset_stats=dataset.meta.stats)
    run = setup_run(cfg, policy)
    policy.train()

    # Rollouts read a frozen encoder's per-image features unless the encoder trains in this phase.
    from_features = policy.config.image_key == OBS_IMAGE_FEATURES or not cfg.gail.train_encoder
    if from_features:
        for p in policy.encoder.parameters():
            p.requires_grad_(False)
    features = policy_image_features(policy, run.scans, run.resolution, cfg.feature_cache_dir) if from_features else None
    env_fn = env_factory(cfg, policy, features, pixels=not from_features, lstm_hidden=policy.config.lstm_hidden_size)
    env = env_fn()
    actor, critic, _ = actor_critic(policy, env.action_spec, from_features)

    expert = ExpertFrames(dataset, policy)
    d_loss_module = GAILLoss(discriminator_module(policy), use_grad_penalty=cfg.gail.use_grad_penalty, gp_lambda=cfg.gail.gp_lambda)
    adv = GAE(gamma=cfg.a2c.gamma, lmbda=cfg.a2c.gae_lambda, value_network=critic, average_gae=True, shifted=True, deactivate_vmap=True)
    a2c = A2CLoss(actor, critic, entropy_coeff=cfg.a2c.entropy_coeff, critic_coeff=cfg.a2c.critic_coeff, loss_critic_type=cfg.a2c.loss_critic_type,
                  separate_losses=cfg.a2c.separate_losses)  # fmt: skip
    bc_batches = ExpertWindows(cfg, policy, preprocessor) if cfg.gail.bc_weight > 0 else None
    optimizers = {
        "policy": torch.optim.Adam(policy.get_optim_params(), lr=generator_lr(cfg)),
        "discriminator": torch.optim.Adam(policy.discriminator.parameters(), lr=cfg.gail.discriminator_lr),
    }
    start = load_checkpoint(cfg.checkpoint_path, optimizers) if cfg.resume else 0

    collector = collector_for(cfg, env, actor, env_fn)
    collector.update_policy_weights_()  # remote collectors start from these weights too
    book = IterationLog(cfg, policy, (preprocessor, postprocessor), run.scans, optimizers, start)
    it = iter(collector)
    bar = tqdm(range(start + 1, cfg.steps + 1), desc=f"gail {cfg.job_name}", unit="it", initial=start, total=cfg.steps)
    t0 = time.perf_counter()
    try:
        for step in bar:
            iteration_seed(cfg.seed, step, collector)
            data = next(it)
            metrics = update(policy, data, expert, d_loss_module, adv, a2c, optimizers, cfg, step, bc_batches)
            collector.update_policy_weights_()
            metrics.update(kind="train", step=step, frames=step * cfg.collector.frames_per_batch, seconds=time.perf_counter() - t0)
            bar.set_postfix(d=f"{metrics['d_expert']:.2f}/{metrics['d_policy']:.2f}", succ=f"{metrics['rollout_success']:.2f}")
            book.end_iteration(step, metrics)
    finally:
        collector.shutdown()
        plot_learning_curves(cfg.output_dir, title=f"GAIL-AOD ({cfg.job_name})")
    return book.last


class ExpertWindows:
    """Batches of expert windows (the policy's own delta indices) for the BC term, drawn from
    (seed, iteration) alone so that a resumed run draws what an uninterrupted one would."""

    def __init__(self, cfg: GAILTrainConfig, policy: GAILAODPolicy, preprocessor: object) -> None:
        from lerobot.datasets.factory import resolve_delta_timestamps

        meta = LeRobotDataset(cfg.dataset.repo_id, root=cfg.dataset.root).meta
        self.dataset = LeRobotDataset(cfg.dataset.repo_id, root=cfg.dataset.root, delta_timestamps=resolve_delta_timestamps(policy.config, meta))
        self.batch_size, self.seed, self.preprocessor = cfg.gail.bc_batch_size, cfg.seed, preprocessor

    def batch(self, step: int) -> dict:
        g = torch.Generator().manual_seed(int(np.random.SeedSequence([self.seed, step, 1]).generate_state(1)[0]))
        idx = torch.randint(len(self.dataset), (self.batch_size,), generator=g).tolist()
        return self.preprocessor(torch.utils.data.default_collate([self.dataset[i] for i in idx]))


def update(
    policy: GAILAODPolicy, data: TensorDict, expert: ExpertFrames, d_loss: GAILLoss, adv: GAE, a2c: A2CLoss, optimizers: dict, cfg: GAILTrainConfig,
    step: int = 1, bc_batches: ExpertWindows | None = None,
) -> dict:  # fmt: skip
    """One iteration's updates from one collected batch [envs, time]."""
    flat = data.reshape(-1)
    d_obs = policy.discriminator_observation(flat[OBS_STATE], flat.get(OBS_IMAGE_FEATURES, None))
    d_act = onehot(flat["action"], policy.config.n_actions)
    out = {}
    imitation = cfg.gail.reward != "env"
    for _ in range(cfg.gail.discriminator_updates if imitation else 0):
        out.update(discriminator_step(d_loss, optimizers["discriminator"], expert, d_obs, d_act, cfg.gail))
    with torch.no_grad():
        d_policy = policy.discriminator(d_obs, d_act).reshape(data.shape + (1,))
        e = expert.sample(min(len(flat), expert.size))
        d_expert = policy.discriminator(e["observation"], e["action"]).mean()
        env_reward = data["next", "reward"].float()
        if imitation:
            data["next", "reward"] = gail_reward(d_policy, cfg.gail.reward) + cfg.gail.success_reward_weight * env_reward
        with set_recurrent_mode(True):
            data = adv(data)
    with set_recurrent_mode(True):
        loss = a2c(data)
    warming = step <= cfg.a2c.critic_warmup
    total = loss["loss_critic"] + (0.0 if warming else loss["loss_objective"] + loss["loss_entropy"])
    bc = {}
    if bc_batches is not None:
        bc_loss, info = policy.forward(bc_batches.batch(step))
        total = total + cfg.gail.bc_weight * bc_loss
        bc = {"bc_loss": bc_loss.item(), "bc_accuracy": info["accuracy"]}
    opt = optimizers["policy"]
    opt.zero_grad(set_to_none=True)
    total.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(policy.get_optim_params(), cfg.a2c.max_grad_norm)
    opt.step()
    return {
        **out, **bc, "d_expert": d_expert.item(), "d_policy": d_policy.mean().item(), "reward": data["next", "reward"].mean().item(),
        "loss_objective": loss["loss_objective"].item(), "loss_critic": loss["loss_critic"].item(), "entropy": loss["entropy"].item(),
        "grad_norm": float(grad_norm), **episode_metrics(data),
    }  # fmt: skip
