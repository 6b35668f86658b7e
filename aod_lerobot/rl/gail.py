"""GAIL-AOD, `aod train gail` (the loop of torchrl's sota-implementations/gail, with A2C in place of PPO,
as the paper's A3C generator):

    [warm start: behaviour cloning on in-memory expert windows, `--gail.warm_start_steps`]
    collector frames -> discriminator updates (GAILLoss: expert transitions of the LeRobot dataset
    against the collected ones) -> the reward from D, its per-step offset removed (absorbing state or
    batch-centred) [+ the env's success reward] -> values from the recurrent states stored at
    collection -> GAE advantages -> A2CLoss (+ a behaviour-cloning term) -> next iteration.

The generator starts from a warm start (`--policy.path`, e.g. behaviour cloning by stock
`lerobot-train --policy.type=gail_aod`, or this command's own warm start) or from scratch.

Every iteration logs, besides the losses, the gauges that show a stuck discriminator at a glance:
D's AUC on expert against policy transitions and — the batched env knows the exact expert's action in
every state — D's AUC at ranking the policy's non-optimal actions below its optimal ones, the
policy's agreement with the expert on its own states, and its P(done) at goal states.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.random_utils import set_seed
from tensordict import TensorDict
from torchrl.modules import set_recurrent_mode
from torchrl.objectives import A2CLoss, GAILLoss
from torchrl.objectives.value import GAE
from tqdm.auto import tqdm

from aod_lerobot.avdb.scene import DONE
from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.gail_aod.configuration_gail_aod import OBS_IMAGE_FEATURES, OBS_STATE
from aod_lerobot.policies.gail_aod.modeling_gail_aod import GAILAODPolicy, onehot
from aod_lerobot.rl.checkpoint import load_checkpoint, save_checkpoint
from aod_lerobot.rl.common import (
    IterationLog,
    collector_for,
    env_factory,
    episode_metrics,
    iteration_seed,
    policy_image_features,
    resolve_sizes,
    rollout_cmg_state,
    setup_run,
)
from aod_lerobot.rl.configs import GAILConfig, GAILTrainConfig
from aod_lerobot.rl.expert import WARM_START, ExpertData
from aod_lerobot.rl.logging import MetricsLog, plot_gail_gauges, plot_learning_curves
from aod_lerobot.rl.modules import actor_critic, critic_head, discriminator_module

EPS = 1e-8
FINE_TUNE_LR = 3e-5
WARM_START_GRAD_CLIP = 10.0  # lerobot's AdamConfig default, as lerobot-train clips a gail_aod warm start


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


def imitation_reward(
    d: torch.Tensor, d_absorbing: torch.Tensor | None, terminated: torch.Tensor, cfg: GAILConfig, gamma: float
) -> torch.Tensor:  # fmt: skip
    """The reward of each transition from D, with its per-step offset removed as `cfg.offset` says.

    `absorbing` (DAC): an ended episode goes on forever in the absorbing state, whose reward r_a is D's
    judgement of that state, so a terminal step also earns the value of the rest, gamma r_a / (1 - gamma).
    Ending is then worth what going on at D's level is, instead of nothing against a positive rate.
    """
    r = gail_reward(d, cfg.reward)
    if cfg.offset == "centred":
        return r - r.mean()
    if cfg.offset == "absorbing":
        r_abs = gail_reward(d_absorbing, cfg.reward).reshape(())
        return r + terminated.to(r.dtype) * gamma * r_abs / (1 - gamma)
    return r


def advantage_module(cfg: GAILTrainConfig) -> GAE:
    """GAE at the config's gamma and lambda, on the values `store_values` puts in the batch."""
    return GAE(gamma=cfg.a2c.gamma, lmbda=cfg.a2c.gae_lambda, value_network=None, average_gae=True)


def generator_lr(cfg: GAILTrainConfig) -> float:
    if cfg.gail.generator_lr is not None:
        return cfg.gail.generator_lr
    return FINE_TUNE_LR if (cfg.policy.pretrained_path or cfg.gail.warm_start_steps > 0) else cfg.optimizer.lr


def auc(pos: torch.Tensor, neg: torch.Tensor) -> float:
    """The probability that a positive scores above a negative (ties count half); nan without both."""
    if pos.numel() == 0 or neg.numel() == 0:
        return math.nan
    neg = neg.reshape(-1).double().sort().values
    pos = pos.reshape(-1).double()
    below = torch.searchsorted(neg, pos, right=False).double()
    ties = torch.searchsorted(neg, pos, right=True).double() - below
    return float((below + 0.5 * ties).sum() / (pos.numel() * neg.numel()))


def warm_start(policy: GAILAODPolicy, expert: ExpertData, cfg: GAILTrainConfig, log: MetricsLog) -> None:
    """Behaviour cloning of the generator on in-memory expert windows, as stock lerobot-train trains a
    gail_aod warm start (Adam at the policy's learning rate, gradients clipped at 10)."""
    g = cfg.gail
    params = policy.get_optim_params()
    opt = torch.optim.Adam(params, lr=g.warm_start_lr or policy.config.optimizer_lr)
    policy.train()
    t0 = time.perf_counter()
    every = max(1, g.warm_start_steps // 20)
    bar = tqdm(range(1, g.warm_start_steps + 1), desc=f"gail warm start {cfg.job_name}", unit="step")
    for s in bar:
        loss, info = policy.forward(expert.sample_windows(g.warm_start_batch_size, cfg.seed, s, WARM_START))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, WARM_START_GRAD_CLIP)
        opt.step()
        if s % every == 0 or s == g.warm_start_steps:
            sps = s * g.warm_start_batch_size / (time.perf_counter() - t0)
            bar.set_postfix(loss=f"{loss.item():.3f}", acc=f"{info['accuracy']:.2f}", smp_s=f"{sps:.0f}")
            log.write({"kind": "warm", "step": s, "bc_loss": loss.item(), "bc_accuracy": info["accuracy"], "samples_per_s": sps,
                       "seconds": time.perf_counter() - t0})  # fmt: skip


class DiscriminatorData:
    """D's two pools: the expert's transitions (built once) and each batch's collected ones."""

    def __init__(self, policy: GAILAODPolicy, expert: ExpertData) -> None:
        self.policy = policy
        self.expert_obs, self.expert_act = expert.discriminator_pool(policy)

    def policy_pool(self, flat: TensorDict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(observations, one-hot actions) of the collected transitions (the absorbing state of each
        episode that ended appended), and D's observations of the transitions alone."""
        p = self.policy
        end = flat["next", "terminated"]
        obs = p.discriminator_observation(flat[OBS_STATE], flat.get(OBS_IMAGE_FEATURES, None), flat["next", OBS_STATE], end)
        act = onehot(flat["action"], p.config.n_actions)
        if not p.config.discriminator_absorbing:
            return obs, act, obs
        a_obs, a_act = p.absorbing_observation(int(end.sum()))
        return torch.cat([obs, a_obs]), torch.cat([act, a_act]), obs

    def step(self, loss: GAILLoss, optimizer: torch.optim.Optimizer, policy_obs: torch.Tensor, policy_act: torch.Tensor, n: int) -> dict:
        """One update of D on `n` expert transitions against `n` collected ones."""
        n = min(n, len(policy_obs))
        e = torch.randint(len(self.expert_obs), (n,))
        p = torch.randperm(len(policy_obs))[:n]
        td = TensorDict({"observation": self.expert_obs[e], "action": self.expert_act[e]}, batch_size=[n])
        td.set(loss.tensor_keys.collector_observation, policy_obs[p])
        td.set(loss.tensor_keys.collector_action, policy_act[p])
        out = loss(td)
        optimizer.zero_grad(set_to_none=True)
        out["loss"].backward()
        optimizer.step()
        return {"d_loss": out["loss"].item(), **({"d_gp": out["gp_loss"].item()} if "gp_loss" in out.keys() else {})}

    @torch.no_grad()
    def expert_scores(self, n: int) -> torch.Tensor:
        idx = torch.randint(len(self.expert_obs), (n,))
        return self.policy.discriminator(self.expert_obs[idx], self.expert_act[idx]).reshape(-1)


def discriminator_updates(cfg: GAILTrainConfig, step: int) -> int:
    """D's updates at this iteration: the warm-up's spread over the critic's warm-up iterations, then k."""
    g, warmup = cfg.gail, cfg.a2c.critic_warmup
    if cfg.gail.reward == "env":
        return 0
    if step <= warmup and g.discriminator_warmup_updates > 0:
        return g.discriminator_warmup_updates // warmup + (1 if step <= g.discriminator_warmup_updates % warmup else 0)
    return g.discriminator_updates


def train_gail(cfg: GAILTrainConfig) -> Path:
    """Run the warm start (if any) and `cfg.steps` iterations (from the checkpoint when resuming); returns
    the last checkpoint."""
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
    backend = resolve_sizes(cfg, from_features)
    features = policy_image_features(policy, run.scans, run.resolution, cfg.feature_cache_dir) if from_features else None
    expert = ExpertData(dataset, policy, preprocessor)
    optimizers = {
        "policy": torch.optim.Adam(
            [
                {"params": [p for p in policy.get_optim_params() if not any(p is q for q in policy.critic.parameters())], "lr": generator_lr(cfg)},
                {"params": list(policy.critic.parameters()), "lr": cfg.a2c.critic_lr},
            ]
        ),  # fmt: skip
        "discriminator": torch.optim.Adam(policy.discriminator.parameters(), lr=cfg.gail.discriminator_lr),
    }
    start = load_checkpoint(cfg.checkpoint_path, optimizers) if cfg.resume else 0
    warmed = start == 0 and cfg.gail.warm_start_steps > 0
    if warmed:
        warm_start(policy, expert, cfg, MetricsLog(cfg.output_dir, resume=False))
    if cfg.steps == 0:
        book = IterationLog(cfg, policy, (preprocessor, postprocessor), run.scans, optimizers, start, features, append=warmed)
        last = save_checkpoint(cfg, 0, policy, optimizers, preprocessor, postprocessor)
        plot_learning_curves(cfg.output_dir, title=f"GAIL-AOD warm start ({cfg.job_name})")
        return last

    env_fn = env_factory(cfg, policy, features, pixels=not from_features, lstm_hidden=policy.config.lstm_hidden_size, oracle=backend == "batched")
    env = env_fn()
    actor, value_net, _ = actor_critic(policy, env.action_spec, from_features)
    critic = critic_head(policy) if cfg.a2c.separate_losses else value_net
    d_data = DiscriminatorData(policy, expert) if cfg.gail.reward != "env" else None
    d_loss = GAILLoss(discriminator_module(policy), use_grad_penalty=cfg.gail.use_grad_penalty, gp_lambda=cfg.gail.gp_lambda)
    adv = advantage_module(cfg)
    # The critic head reads the features the value pass stored (detached): it trains the head only, as
    # separate_losses=True asks, without a second pass through the LSTM.
    a2c = A2CLoss(actor, critic, entropy_coeff=cfg.a2c.entropy_coeff, critic_coeff=cfg.a2c.critic_coeff, loss_critic_type=cfg.a2c.loss_critic_type,
                  separate_losses=cfg.a2c.separate_losses and critic is value_net)  # fmt: skip

    collector = collector_for(cfg, env, actor, env_fn)
    collector.update_policy_weights_()  # remote collectors start from these weights too
    extra = rollout_cmg_state(env, cfg.checkpoint_path if cfg.resume and start > 0 else None)
    book = IterationLog(cfg, policy, (preprocessor, postprocessor), run.scans, optimizers, start, features, extra_state=extra, append=warmed)
    it = iter(collector)
    bar = tqdm(range(start + 1, cfg.steps + 1), desc=f"gail {cfg.job_name}", unit="it", initial=start, total=cfg.steps)
    t0 = time.perf_counter() - book.log.seconds_before  # a resumed run's clock goes on
    try:
        for step in bar:
            iteration_seed(cfg.seed, step, collector)
            t_collect = time.perf_counter()
            data = next(it)
            t_update = time.perf_counter()
            metrics = update(policy, data, expert, d_data, d_loss, value_net, adv, a2c, optimizers, cfg, step)
            collector.update_policy_weights_()
            now = time.perf_counter()
            frames = step * cfg.collector.frames_per_batch
            metrics.update(kind="train", step=step, frames=frames, seconds=now - t0, collect_s=t_update - t_collect, update_s=now - t_update,
                           frames_per_s=data.numel() / (now - t_collect))  # fmt: skip
            shown = {"d": f"{metrics['d_expert']:.2f}/{metrics['d_policy']:.2f}"} if "d_expert" in metrics else {}
            bar.set_postfix(**shown, succ=f"{metrics['rollout_success']:.2f}", fps=f"{metrics['frames_per_s']:.0f}")
            book.end_iteration(step, metrics)
    finally:
        collector.shutdown()
        plot_learning_curves(cfg.output_dir, title=f"GAIL-AOD ({cfg.job_name})")
        plot_gail_gauges(cfg.output_dir, title=f"GAIL-AOD ({cfg.job_name})")
    logging.info("last checkpoint %s", book.last)
    return book.last


@torch.no_grad()
def store_values(policy: GAILAODPolicy, value_net: object, data: TensorDict) -> None:
    """V(s) and V(s') of every collected frame. The collection stored the trunk's features of every
    frame, computed with the weights this update starts from, so V(s) is the critic head on them and
    V(s') the head on the next frame's, except where the next state is not the next frame (the
    batch's last step, a truncated episode): there one LSTM step from the recurrent state stored at
    collection gives them. A terminated step's V(s') is never read (GAE does not bootstrap it)."""
    feats = data["features"]
    nxt = torch.empty_like(feats)
    nxt[:, :-1] = feats[:, 1:]
    need = data["next", "truncated"].squeeze(-1).clone()
    need[:, -1] = True
    rows = data["next"][need]
    if "is_init" not in rows.keys():
        rows.set("is_init", torch.zeros(*rows.shape, 1, dtype=torch.bool))
    with set_recurrent_mode(False):
        nxt[need] = value_net(rows.select(*value_net.in_keys, strict=False).copy())["features"]
    data.set("state_value", policy.critic(feats))
    data.set(("next", "state_value"), policy.critic(nxt))


def update(
    policy: GAILAODPolicy, data: TensorDict, expert: ExpertData, d_data: DiscriminatorData | None, d_loss: GAILLoss, value_net: object, adv: GAE,
    a2c: A2CLoss, optimizers: dict, cfg: GAILTrainConfig, step: int = 1,
) -> dict:  # fmt: skip
    """One iteration's updates from one collected batch [envs, time]."""
    flat = data.reshape(-1)
    out: dict = {}
    imitation = d_data is not None
    transitions = None
    if imitation:
        p_obs, p_act, transitions = d_data.policy_pool(flat)
        for _ in range(discriminator_updates(cfg, step)):
            out.update(d_data.step(d_loss, optimizers["discriminator"], p_obs, p_act, cfg.gail.discriminator_batch_size))
    env_reward = data["next", "reward"].float()
    with torch.no_grad():
        if imitation:
            d_policy = policy.discriminator(transitions, onehot(flat["action"], policy.config.n_actions)).reshape(data.shape + (1,))
            d_abs = policy.discriminator(*policy.absorbing_observation(1)) if policy.config.discriminator_absorbing else None
            reward = imitation_reward(d_policy, d_abs, data["next", "terminated"], cfg.gail, cfg.a2c.gamma)
            data["next", "reward"] = reward + cfg.gail.success_reward_weight * env_reward
            out.update(gauges(policy, d_data, flat, d_policy.reshape(-1), cfg.gail.discriminator_batch_size))
            if d_abs is not None:
                out["d_absorbing"] = d_abs.item()
        store_values(policy, value_net, data)
        data = adv(data)
    opt = optimizers["policy"]
    params = policy.get_optim_params()
    warming = step <= cfg.a2c.critic_warmup
    if warming:  # the critic alone, several steps on this batch: its loss falls before the actor moves
        first = None
        for _ in range(cfg.a2c.critic_warmup_updates):
            loss_c, _ = a2c.loss_critic(data)
            loss_c = loss_c.mean()
            first = loss_c.item() if first is None else first
            opt.zero_grad(set_to_none=True)
            loss_c.backward()
            torch.nn.utils.clip_grad_norm_(params, cfg.a2c.max_grad_norm)
            opt.step()
        out["loss_critic_before"] = first
    with set_recurrent_mode(cfg.a2c.recurrent):
        loss = a2c(data)
    total = loss["loss_critic"] + (0.0 if warming else loss["loss_objective"] + loss["loss_entropy"])
    if cfg.gail.bc_weight > 0:
        bc_loss, info = policy.forward(expert.sample_windows(cfg.gail.bc_batch_size, cfg.seed, step))
        total = total + cfg.gail.bc_weight * bc_loss
        out.update(bc_loss=bc_loss.item(), bc_accuracy=info["accuracy"])
    opt.zero_grad(set_to_none=True)
    total.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(params, cfg.a2c.max_grad_norm)
    opt.step()
    return {
        **out, "reward": data["next", "reward"].mean().item(), "loss_objective": loss["loss_objective"].item(), "loss_critic": loss["loss_critic"].item(),
        "entropy": loss["entropy"].item(), "grad_norm": float(grad_norm), **oracle_gauges(flat), **episode_metrics(data),
    }  # fmt: skip


def gauges(policy: GAILAODPolicy, d_data: DiscriminatorData, flat: TensorDict, d_policy: torch.Tensor, n: int) -> dict:
    """D on expert and policy transitions, its AUC between them, and — where the batch knows the
    exact expert's action — its AUC at ranking the policy's optimal actions above its other ones."""
    d_expert = d_data.expert_scores(min(len(d_policy), max(n, 512)))
    out = {"d_expert": d_expert.mean().item(), "d_policy": d_policy.mean().item(), "d_auc": auc(d_expert, d_policy)}
    if "expert_action" in flat.keys():
        opt = flat["expert_action"].reshape(-1)
        known = opt >= 0
        right = flat["action"].reshape(-1) == opt
        out["d_rank_auc"] = auc(d_policy[known & right], d_policy[known & ~right])
    return out


def oracle_gauges(flat: TensorDict) -> dict:
    """The policy's agreement with the exact expert on its own states (its greedy action, from the
    collection's logits) and its P(done) at goal states."""
    if "expert_action" not in flat.keys() or "logits" not in flat.keys():
        return {}
    opt = flat["expert_action"].reshape(-1)
    logits = flat["logits"].reshape(-1, flat["logits"].shape[-1])
    known = opt >= 0
    goal = opt == DONE
    return {
        "agreement": (logits.argmax(-1)[known] == opt[known]).float().mean().item() if known.any() else math.nan,
        "p_done_goal": torch.softmax(logits[goal], -1)[:, DONE].mean().item() if goal.any() else math.nan,
        "action_optimal": (flat["action"].reshape(-1)[known] == opt[known]).float().mean().item() if known.any() else math.nan,
    }
