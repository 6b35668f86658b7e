"""The torchrl environment of every training loop, on one of two backends with the same keys and specs:

- `batched` (`envs/batched.py`): one `BatchedAODEnv` of `num_envs` envs on the scans' lookup tables,
  [+ `BatchedCMG`] [+ a `TensorReward`], in the training process;
- `gym`: `AODEnv` [+ `CMGObservation`] [+ a reward wrapper] -> `GymWrapper` -> `ParallelEnv` (or
  `SerialEnv`), the reference;

then `TransformedEnv(..., ToTensorImage, StepCounter, InitTracker, RewardSum)`. Env i runs the train
scans i, i + num_envs, ... (scan i mod the number of scans when there are more envs than scans), so a
CMG, which lives per scan across episodes, stays with one robot. Observations carry lerobot's names
(`observation.image`, `observation.state`, `observation.cmg`, `observation.view_features`), the keys
the policies' modules read.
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
from aod_lerobot.envs.rewards import RewardConfig, reward_wrapper
from aod_lerobot.errors import AODInputError

RENAMES = {"agent_pos": "observation.state", "cmg": "observation.cmg", "view_features": "observation.view_features", "target_id": "observation.target_id"}
BACKENDS = ("batched", "gym")


def env_scans(env_cfg: AVDBEnvConfig) -> list[Path]:
    from aod_lerobot.avdb.scene import find_scans

    return find_scans(env_cfg.resolved_scene_dirs())


def resolve_backend(env_cfg: AVDBEnvConfig, from_features: bool) -> str:
    """`--env.backend`, or its default: batched when the policy reads per-image features, gym on pixels."""
    if env_cfg.backend is None:
        return "batched" if from_features else "gym"
    if env_cfg.backend not in BACKENDS:
        raise AODInputError(f"--env.backend must be one of {', '.join(BACKENDS)}, got {env_cfg.backend!r}")
    return env_cfg.backend


def gym_env(
    scans: list[Path], env_cfg: AVDBEnvConfig, *, max_steps: int, cmg: CMGConfig | None = None, image_features: Mapping[str, np.ndarray] | None = None,
    wrap: Callable[[gym.Env], gym.Env] | None = None, cmg_sequence_length: int | None = None,
) -> gym.Env:  # fmt: skip
    """One gymnasium env over `scans`: AODEnv, the CMG feature when the policy takes it, a reward wrapper."""
    env: gym.Env = AODEnv(
        scans, resolution=(env_cfg.observation_width, env_cfg.observation_height), max_steps=max_steps, goal_distance=env_cfg.goal_distance,
        keep_in_view=env_cfg.keep_in_view, image_features=None if image_features is None else {p.name: image_features[p.name] for p in scans},
    )  # fmt: skip
    if cmg is not None:
        from aod_lerobot.envs.wrappers import CMGObservation

        env = CMGObservation(env, cmg, sequence_length=cmg_sequence_length)
    return wrap(env) if wrap is not None else env


def _success_reader():  # noqa: ANN202
    import torch
    from torchrl.data import Bounded, Composite, Unbounded
    from torchrl.envs.gym_like import BaseInfoDictReader

    from aod_lerobot.envs.batched import FAILURE_CODE, FAILURES

    class SuccessInfoReader(BaseInfoDictReader):
        """`info["is_success"]` (a Python bool) and `info["failure"]` (as its index in `FAILURES`) as (1,)
        entries of the step's tensordict, the batched env's `is_success` and `failure`."""

        def __call__(self, info_dict: dict, tensordict: object) -> object:
            tensordict.set("is_success", torch.tensor([bool(info_dict.get("is_success", False))]))
            tensordict.set("failure", torch.tensor([FAILURE_CODE[info_dict.get("failure", "")]]))
            return tensordict

        @property
        def info_spec(self) -> Composite:
            return Composite({"is_success": Unbounded(shape=(1,), dtype=torch.bool),
                              "failure": Bounded(0, len(FAILURES) - 1, shape=(1,), dtype=torch.int64)}, shape=[])  # fmt: skip

    return SuccessInfoReader()


def _torchrl_env(scans: list[Path], env_cfg: AVDBEnvConfig, kwargs: dict):  # noqa: ANN202 - a picklable factory for ParallelEnv
    from torchrl.envs import GymWrapper

    env = GymWrapper(gym_env(scans, env_cfg, **kwargs), categorical_action_encoding=True)
    env.set_info_dict_reader(_success_reader())
    return env


class EnvReward:
    """A deep-RL reward (`RewardConfig`, and the instance classifier of the "-C" rewards) that either
    backend applies: a gymnasium wrapper, or tensors in the batched env."""

    def __init__(self, cfg: RewardConfig, classifier: object | None = None) -> None:
        self.cfg, self.classifier = cfg, classifier
        reward_wrapper(cfg, classifier)  # the same checks on both backends

    def wrapper(self) -> Callable[[gym.Env], gym.Env]:
        return reward_wrapper(self.cfg, self.classifier)

    def tensor(self) -> object:
        from aod_lerobot.envs.rewards import TensorReward

        return TensorReward(self.cfg)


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
    reward: EnvReward | None = None,
    backend: str = "gym",
    seed: int = 0,
    oracle: bool = False,
    cmg_sequence_length: int | None = None,
):  # noqa: ANN201 - a torchrl TransformedEnv
    """The batched, transformed torchrl env of a training loop (see the module docstring). `pixels`:
    True -> float `observation.image`; "uint8" -> the raw `pixels` (replay buffers keep them so);
    False -> none (the policy reads per-image features). `oracle` (batched): the exact expert's action
    of each state as `expert_action`, for the gauges and DAgger's labels."""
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
    transforms = []
    if backend == "batched":
        from aod_lerobot.envs.batched import BatchedAODEnv, load_tables

        cmg_obs = None
        if cmg is not None:
            from aod_lerobot.envs.wrappers import BatchedCMG

            cmg_obs = BatchedCMG(cmg, sequence_length=cmg_sequence_length)
        tables = load_tables(
            scans, resolution=(env_cfg.observation_width, env_cfg.observation_height), goal_distance=env_cfg.goal_distance,
            keep_in_view=env_cfg.keep_in_view, view_features=image_features, pixels=bool(pixels), cmg_views=cmg is not None,
            classifier=reward.classifier if reward is not None and reward.cfg.kind == "classification" else None, oracle=oracle,
        )  # fmt: skip
        base = BatchedAODEnv(tables, num_envs, max_steps=max_steps, keep_in_view=env_cfg.keep_in_view, reward=None if reward is None else reward.tensor(),
                             cmg=cmg_obs, seed=seed)  # fmt: skip
    elif backend == "gym":
        groups = [scans[i::num_envs] or [scans[i % len(scans)]] for i in range(num_envs)]
        kwargs = {"max_steps": max_steps, "cmg": cmg, "image_features": image_features, "wrap": None if reward is None else reward.wrapper(),
                  "cmg_sequence_length": cmg_sequence_length}  # fmt: skip
        factories = [partial(_torchrl_env, g, env_cfg, kwargs) for g in groups]
        base = ParallelEnv(num_envs, factories, mp_start_method="fork") if parallel and num_envs > 1 else SerialEnv(num_envs, factories)
        keys = [k for k in RENAMES if k != "cmg" or cmg is not None]
        keys = [k for k in keys if k != "view_features" or image_features is not None]
        transforms.append(RenameTransform(keys, [RENAMES[k] for k in keys], create_copy=False))
    else:
        raise AODInputError(f"--env.backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if pixels is True:
        transforms.append(ToTensorImage(in_keys=["pixels"], out_keys=["observation.image"]))
    if pixels != "uint8" and (backend == "gym" or pixels):  # the batched env has pixels only when asked
        transforms.append(ExcludeTransform("pixels"))
    transforms += [StepCounter(), InitTracker(), RewardSum()]
    return TransformedEnv(base, Compose(*transforms))
