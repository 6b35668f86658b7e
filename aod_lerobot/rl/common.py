"""Pieces every `aod train` loop shares: the run's scans and resolution, per-image features, the
env, the collector and the per-iteration seeding that makes a resumed run take the same next step.

Each iteration starts its rollouts from fresh resets (`reset_at_each_iter`) seeded from (seed, step),
and the torch generator is reseeded the same way, so an iteration depends only on the weights,
optimisers and the step: a run resumed from its checkpoint at step k computes exactly the step
k + 1 an uninterrupted run computes (single-process collector; with `--collector.num_workers > 1`
the workers' own streams are seeded once at the start). Episodes longer than a batch are cut there
and bootstrapped by the critic. The CMG of a policy that takes the CMG feature lives beside the batched
env, in the training process, and is saved with each checkpoint (`rollout_cmg_state`), so that a resumed
run goes on from the same graphs; on the gym backend it lives in the env processes and is rebuilt after a
resume (that run is exact only without the CMG feature).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.random_utils import set_seed

from aod_lerobot.avdb.scene import load_scene
from aod_lerobot.cmg.memory import CMGConfig
from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.checks import policy_resolution
from aod_lerobot.policies.image_features import DEFAULT_CACHE, scan_features
from aod_lerobot.rl.checkpoint import save_checkpoint
from aod_lerobot.rl.configs import RLTrainConfig
from aod_lerobot.rl.envs import EnvReward, env_scans, make_env, resolve_backend
from aod_lerobot.rl.logging import MetricsLog
from aod_lerobot.rl.validation import validation_point


@dataclass
class Run:
    scans: list[Path]
    resolution: tuple[int, int]


def setup_run(cfg: RLTrainConfig, policy: object | None = None) -> Run:
    """The train scans, and the resolution: the policy's own where it has one (a warm start's, or the one a
    dataset's per-image features were computed at), and the env is set to it: features of the same encoder
    at another resolution are other features."""
    known = None  # a policy that learns its resolution from the env
    if policy is not None:
        try:
            known = policy_resolution(policy.config)
        except AODInputError:
            pass
    if known is not None:
        w, h = known
        if (w, h) != (cfg.env.observation_width, cfg.env.observation_height):
            logging.info("env resolution set to the policy's %dx%d", w, h)
            cfg.env.observation_width, cfg.env.observation_height = w, h
            cfg.env.__post_init__()  # the env's features (the pixels' shape) follow, so the saved config resumes unchanged
    scans = env_scans(cfg.env)
    if not scans:
        raise AODInputError("no training scans: set --env.split or --env.scene_dirs")
    return Run(scans, (cfg.env.observation_width, cfg.env.observation_height))


def policy_image_features(policy: object, scans: list[Path], resolution: tuple[int, int], cache_dir: Path | None) -> dict[str, np.ndarray]:
    """Per scan, the policy's (frozen) encoder's features of every image, through the cache."""
    encoder = policy.encoder
    was = encoder.training
    encoder.eval()
    try:
        return {p.name: scan_features(load_scene(p), encoder, resolution, cache_dir or DEFAULT_CACHE) for p in scans}
    finally:
        encoder.train(was)


def cmg_config_of(policy: object) -> CMGConfig | None:
    cfg = policy.config
    if not getattr(cfg, "uses_cmg", False) and "observation.cmg" not in cfg.input_features:
        return None
    return CMGConfig(gfe=cfg.gfe_config())


def resolve_sizes(cfg: RLTrainConfig, from_features: bool) -> str:
    """The run's backend (`--env.backend`, or batched on per-image features), the collector's sizes for
    it, and `--steps` from `--collector.total_frames` when a frame budget is given."""
    backend = resolve_backend(cfg.env, from_features)
    cfg.env.backend = backend
    cfg.collector.resolve(backend)
    cfg.collector.validate()
    if cfg.collector.total_frames is not None:
        cfg.steps = -(-cfg.collector.total_frames // cfg.collector.frames_per_batch)
    return backend


def env_factory(cfg: RLTrainConfig, policy: object, features: dict | None, *, pixels: bool | str, reward: EnvReward | None = None,
                lstm_hidden: int | None = None, oracle: bool = False):  # noqa: ANN201 # fmt: skip
    """A picklable function building the full transformed env (for collector worker processes too);
    `oracle`: the batched env also gives the exact expert's action of every state (`expert_action`)."""
    c = cfg.collector
    return partial(_full_env, cfg.env, c.num_envs, c.parallel, c.max_steps, pixels, cmg_config_of(policy), features, reward, lstm_hidden, cfg.seed, oracle,
                   c.cmg_sequence_length)  # fmt: skip


def _full_env(env_cfg, num_envs, parallel, max_steps, pixels, cmg, features, reward, lstm_hidden, seed, oracle=False, cmg_sequence_length=None):  # noqa: ANN001, ANN202
    env = make_env(env_cfg, num_envs=num_envs, parallel=parallel, max_steps=max_steps, pixels=pixels, cmg=cmg, image_features=features, reward=reward,
                   backend=env_cfg.backend or "gym", seed=seed, oracle=oracle, cmg_sequence_length=cmg_sequence_length)  # fmt: skip
    if lstm_hidden:
        from torchrl.modules import LSTMModule

        primer_of = LSTMModule(input_size=1, hidden_size=lstm_hidden, in_keys=["x", "recurrent_state_h", "recurrent_state_c"],
                               out_keys=["y", ("next", "recurrent_state_h"), ("next", "recurrent_state_c")])  # fmt: skip
        env.append_transform(primer_of.make_tensordict_primer())
    return env


CMG_STATE_FILE = "rollout_cmg.pt"


def rollout_cmg_state(env: object, checkpoint: Path | None) -> dict:
    """The checkpoint writer of the batched env's rollout CMGs (for `IterationLog(extra_state=...)`), after
    loading them from `checkpoint` when resuming; empty where the env keeps no CMG in this process."""
    import torch

    from aod_lerobot.envs.batched import BatchedAODEnv

    base = getattr(env, "base_env", None)
    # Only the batched env holds its CMGs here; a ParallelEnv would forward the attribute to its workers.
    cmg = base.cmg if isinstance(base, BatchedAODEnv) else None
    if cmg is None:
        return {}
    if checkpoint is not None:
        path = Path(checkpoint) / "training_state" / CMG_STATE_FILE
        if path.is_file():
            cmg.load_state_dict(torch.load(path, weights_only=True))
    return {CMG_STATE_FILE: lambda path: torch.save(cmg.state_dict(), path)}


def collector_for(cfg: RLTrainConfig, env: object, policy_module: object, env_fn: object = None):  # noqa: ANN201
    """torchrl's Collector; MultiSyncCollector with `--collector.num_workers > 1`; RayCollector with
    `--collector.distributed=ray`. One batch per iteration, from fresh resets."""
    from torchrl.collectors import Collector, MultiSyncCollector

    c = cfg.collector
    total = (cfg.steps + 1) * c.frames_per_batch
    if c.distributed == "ray":
        try:
            from torchrl.collectors.distributed import RayCollector
        except ImportError as exc:  # pragma: no cover - depends on the optional extra
            raise AODInputError("--collector.distributed=ray needs ray (pip install 'aod_lerobot[ray]')") from exc
        _allow_slow_ray_workers()
        return RayCollector([env_fn] * c.num_workers, policy_module, frames_per_batch=c.frames_per_batch, total_frames=total,
                            num_collectors=c.num_workers, collector_kwargs={"reset_at_each_iter": True})  # fmt: skip
    if c.num_workers > 1:
        if env_fn is None:
            raise AODInputError("--collector.num_workers > 1 needs an env factory")
        return MultiSyncCollector([env_fn] * c.num_workers, policy_module, frames_per_batch=c.frames_per_batch, total_frames=total, reset_at_each_iter=True)
    return Collector(env, policy_module, frames_per_batch=c.frames_per_batch, total_frames=total, reset_at_each_iter=True)


def _allow_slow_ray_workers(seconds: float = 600.0) -> None:
    """torchrl 0.14's Ray weight sync waits 60 s (`weight_update._ray._DIST_TIMEOUT`) for every worker to join
    its process group, and a worker first imports torch, torchrl and this package and builds its env: on a
    loaded 2-core machine that took longer, and the run died with a DistStoreError before its first batch.
    The wait is only an upper bound, so a longer one costs nothing when workers are quick."""
    from datetime import timedelta

    try:
        from torchrl.weight_update import _ray
    except ImportError:  # pragma: no cover - another torchrl layout: its own default stands
        return
    if isinstance(getattr(_ray, "_DIST_TIMEOUT", None), timedelta):
        _ray._DIST_TIMEOUT = max(_ray._DIST_TIMEOUT, timedelta(seconds=seconds))


def iteration_seed(seed: int, step: int, collector: object) -> None:
    """Seed this iteration's env resets and action sampling from (seed, step)."""
    s = int(np.random.SeedSequence([seed, step]).generate_state(1)[0] % (2**31))
    torch.manual_seed(s)
    env = getattr(collector, "env", None)
    if env is not None:
        env.set_seed(s)


def episode_metrics(data: object) -> dict:
    """What the episodes that ended in a collected batch did: how many, success share, mean length and return."""
    done = data["next", "done"].squeeze(-1)
    n = int(done.sum())
    if not n:
        return {"episodes": 0, "rollout_success": float("nan"), "episode_length": float("nan"), "episode_reward": float("nan")}
    success = data["next", "is_success"].squeeze(-1)[done].float() if ("next", "is_success") in data.keys(True) else torch.zeros(n)
    return {
        "episodes": n, "rollout_success": success.mean().item(), "episode_length": data["next", "step_count"].squeeze(-1)[done].float().mean().item(),
        "episode_reward": data["next", "episode_reward"].squeeze(-1)[done].float().mean().item(),
    }  # fmt: skip


class OnlineRun(NamedTuple):
    """What a deep-RL loop (no expert dataset) starts from."""

    policy: object
    preprocessor: object
    postprocessor: object
    run: Run
    env_fn: object
    env: object
    from_features: bool
    features: dict | None


def setup_online(cfg: RLTrainConfig, command: str, policy_type: str, hint: str, reward: Callable[[object], EnvReward]) -> OnlineRun:
    """The policy (fresh or `--policy.path`), its processors, the train scans and the env of `aod train <command>`;
    `reward(policy)` gives the env's reward. A frozen encoder runs once per scan image, not per frame."""
    cfg.validate()
    if cfg.policy.type != policy_type:
        raise AODInputError(f"aod train {command} trains an {policy_type} policy, got {cfg.policy.type!r} (pass {hint})")
    set_seed(cfg.seed)
    if cfg.policy.encoder == "classifier" and not cfg.policy.pretrained_backbone_weights and not cfg.policy.pretrained_path:
        from aod_lerobot.rl.rewards import run_classifier

        cfg.policy.pretrained_backbone_weights = run_classifier(cfg)  # the fair encoder: the instance classifier's trunk
    policy = make_policy(cfg.policy, env_cfg=cfg.env)
    preprocessor, postprocessor = make_pre_post_processors(cfg.policy, pretrained_path=cfg.policy.pretrained_path)
    run = setup_run(cfg, policy)
    policy.train()
    from_features = bool(policy.config.freeze_backbone)
    resolve_sizes(cfg, from_features)
    features = policy_image_features(policy, run.scans, run.resolution, cfg.feature_cache_dir) if from_features else None
    env_fn = env_factory(cfg, policy, features, pixels=False if from_features else "uint8", reward=reward(policy))
    return OnlineRun(policy, preprocessor, postprocessor, run, env_fn, env_fn(), from_features, features)


class IterationLog:
    """An `aod train` loop's metrics, validation and checkpoints at lerobot-train's frequencies (`log_freq`,
    `env_eval_freq`, `save_freq`, and always at the last step); `last` is the latest checkpoint written."""

    def __init__(
        self, cfg: RLTrainConfig, policy: object, processors: tuple[object, object], scans: list[Path], optimizers: dict, start: int,
        image_features: dict | None = None, extra_state: dict | None = None, append: bool = False,
    ) -> None:  # fmt: skip
        """`append`: keep what this run already logged (its warm start) in a new run's metrics."""
        self.cfg, self.policy, self.processors, self.scans, self.optimizers = cfg, policy, processors, scans, optimizers
        self.extra_state = extra_state
        self.log = MetricsLog(cfg.output_dir, resume=cfg.resume or append, from_step=start if cfg.resume else None)
        self.last: Path | None = None
        # Validation evaluates the same scans every time: they stay loaded, and a frozen encoder's features are read, not recomputed.
        self.val = {"envs": {}, "image_features": image_features}
        if cfg.env_eval_freq > 0 and start == 0:  # the curve starts where the warm start (or a random policy) stands
            validation_point(self.log, policy, *processors, scans, cfg, 0, 0.0, **self.val)

    def end_iteration(self, step: int, metrics: dict) -> None:
        cfg = self.cfg
        if step % cfg.log_freq == 0 or step == cfg.steps:
            self.log.write(metrics)
        if cfg.env_eval_freq > 0 and (step % cfg.env_eval_freq == 0 or step == cfg.steps):
            validation_point(self.log, self.policy, *self.processors, self.scans, cfg, step, metrics["seconds"], **self.val)
        if cfg.save_checkpoint and (step % cfg.save_freq == 0 or step == cfg.steps):
            self.last = save_checkpoint(cfg, step, self.policy, self.optimizers, *self.processors, extra_state=self.extra_state)
