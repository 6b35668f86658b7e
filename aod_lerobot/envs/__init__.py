"""Gymnasium environments and wrappers; importing this module also registers the `avdb` env type
with lerobot (the gymnasium id `aod_lerobot/AOD-v0` is registered by `import aod_lerobot`)."""

from aod_lerobot import ENV_ID
from aod_lerobot.envs.aod_env import AODEnv
from aod_lerobot.envs.configuration_avdb import AVDBEnvConfig

__all__ = ["ENV_ID", "AODEnv", "AVDBEnvConfig"]
