"""Gymnasium environments; importing this module registers `aod_lerobot/AOD-v0`."""

import gymnasium as gym

from aod_lerobot.envs.aod_env import ENV_ID, AODEnv

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="aod_lerobot.envs.aod_env:AODEnv", disable_env_checker=False)

__all__ = ["ENV_ID", "AODEnv"]
