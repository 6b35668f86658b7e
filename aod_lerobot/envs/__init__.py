"""Gymnasium environments; importing this module registers `aod_lerobot/AOD-v0` with gymnasium and
the `avdb` env type with lerobot."""

import gymnasium as gym

from aod_lerobot.envs.aod_env import ENV_ID, AODEnv

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="aod_lerobot.envs.aod_env:AODEnv", disable_env_checker=False)

from aod_lerobot.envs.configuration_avdb import AVDBEnvConfig  # noqa: E402 - registers after gym

__all__ = ["ENV_ID", "AODEnv", "AVDBEnvConfig"]
