"""The torchrl environment of every training loop:

    AODEnv [+ CMGObservation] [+ a reward wrapper] -> GymWrapper -> ParallelEnv (or SerialEnv)
      -> TransformedEnv(rename to lerobot's keys, ToTensorImage, StepCounter, InitTracker, RewardSum)

Env i runs the train scans i, i + num_envs, ... (one scan per env when there are as many envs as
scans), so a CMG, which lives per scan across episodes, stays in one process. Observations carry
lerobot's names (`observation.image`, `observation.state`, `observation.cmg`,
`observation.view_features`), the keys the policies' modules read.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from functools import partial
from pathlib import Path

import gymnasium as gym
import numpy as np

from aod_lerobot.cmg.memory import CMGConfig
from aod_lerobot.envs.aod_env import AODEnv
from aod_lerobot.envs.configuration_avdb import AVDBEnvConfig
from aod_lerobot.errors import AODInputError

RENAMES = {"agent_pos": "observation.state", "cmg": "observation.cmg", "view_features": "observation.view_features", "target_id": "observation.target_id"}


def env_scans(env_cfg: AVDBEnvConfig) -> list[Path]:
    from aod_lerobot.avdb.scene import find_scans

    return find_scans(env_cfg.resolved_scene_dirs())


def gym_env(
    scans: list[Path], env_cfg: AVDBEnvConfig, *, max_steps: int, cmg: CMGConfig | None = None, image_features: Mapping[str, np.ndarray] | None = None,
    wrap: Callable[[gym.Env], gym.Env] | None = None,
) -> gym.Env:  # fmt: skip
    """One gymnasium env over `scans`: AODEnv, the CMG feature when the policy takes it, a reward wrapper."""
    env: gym.Env = AODEnv(
        scans, resolution=(env_cfg.observation_width, env_cfg.observation_height), max_steps=max_steps, goal_distance=env_cfg.goal_distance,
        keep_in_view=env_cfg.keep_in_view, image_features=None if image_features is None else {p.name: image_features[p.name] for p in scans},
    )  # fmt: skip
    if cmg is not None:
        from aod_lerobot.envs.wrappers import CMGObservation

        env = CMGObservation(env, cmg)
    return wrap(env) if wrap is not None else env


def _success_reader():  # noqa: ANN202
    import torch
    from torchrl.data import Composite, Unbounded
    from torchrl.envs.gym_like import BaseInfoDictReader

    class SuccessInfoReader(BaseInfoDictReader):
        """`info["is_success"]` (a Python bool) as a (1,) bool entry of the step's tensordict."""

        def __call__(self, info_dict: dict, tensordict: object) -> object:
            tensordict.set("is_success", torch.tensor([bool(info_dict.get("is_success", False))]))
            return tensordict

        @property
        def info_spec(self) -> Composite:
            return Composite({"is_success": Unbounded(shape=(1,), dtype=torch.bool)}, shape=[])

    return SuccessInfoReader()


def _torchrl_env(scans: list[Path], env_cfg: AVDBEnvConfig, kwargs: dict):  # noqa: ANN202 - a picklable factory for ParallelEnv
    from torchrl.envs import GymWrapper

    env = GymWrapper(gym_env(scans, env_cfg, **kwargs), categorical_action_encoding=True)
    env.set_info_dict_reader(_success_reader())
    return env


def make_env(
    env_cfg: AVDBEnvConfig,
    *,
    num_envs: int,
    parallel: bool,
    max_steps: int,
    scans: list[Path] | None = None,
    pixels: bool | str = True,
    cmg: CMGConfig | None = None,
    image_features: Mapping[str, np.ndarray] | None = None,
    wrap: Callable[[gym.Env], gym.Env] | None = None,
):  # noqa: ANN201 - a torchrl TransformedEnv
    """The batched, transformed torchrl env of a training loop (see the module docstring). `pixels`:
    True -> float `observation.image`; "uint8" -> the raw `pixels` (replay buffers keep them so);
    False -> none (the policy reads per-image features)."""
    from torchrl.envs import (
        Compose,
        ExcludeTransform,
        InitTracker,
        ParallelEnv,
        RenameTransform,
        RewardSum,
        SerialEnv,
        StepCounter,
        ToTensorImage,
        TransformedEnv,
    )

    scans = scans if scans is not None else env_scans(env_cfg)
    if not scans:
        raise AODInputError("no training scans: set --env.split or --env.scene_dirs")
    groups = [scans[i::num_envs] or [scans[i % len(scans)]] for i in range(num_envs)]
    kwargs = {"max_steps": max_steps, "cmg": cmg, "image_features": image_features, "wrap": wrap}
    factories = [partial(_torchrl_env, g, env_cfg, kwargs) for g in groups]
    batched = ParallelEnv(num_envs, factories, mp_start_method="fork") if parallel and num_envs > 1 else SerialEnv(num_envs, factories)
    keys = [k for k in RENAMES if k != "cmg" or cmg is not None]
    keys = [k for k in keys if k != "view_features" or image_features is not None]
    transforms = [RenameTransform(keys, [RENAMES[k] for k in keys], create_copy=False)]
    if pixels is True:
        transforms.append(ToTensorImage(in_keys=["pixels"], out_keys=["observation.image"]))
    if pixels != "uint8":
        transforms.append(ExcludeTransform("pixels"))
    transforms += [StepCounter(), InitTracker(), RewardSum()]
    return TransformedEnv(batched, Compose(*transforms))
