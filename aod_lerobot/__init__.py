"""aod_lerobot: long-term active object detection (GAIL-AOD + CMG) on LeRobot, torchrl and gymnasium.

Importing the package registers the gymnasium environment `aod_lerobot/AOD-v0` (as lerobot's env
packages do), so `gymnasium.make("aod_lerobot:aod_lerobot/AOD-v0", scene_dirs=[...])` works; it
imports neither torch nor lerobot.
"""

import gymnasium as _gym

__version__ = "0.1.0"
ENV_ID = "aod_lerobot/AOD-v0"
# The same env with the CMG's graph feature as `environment_state` (what lerobot-eval hands a policy as
# observation.environment_state; the avdb env type renames it to observation.cmg).
CMG_ENV_ID = "aod_lerobot/AOD-CMG-v0"

if ENV_ID not in _gym.registry:
    _gym.register(id=ENV_ID, entry_point="aod_lerobot.envs.aod_env:AODEnv", disable_env_checker=False)
if CMG_ENV_ID not in _gym.registry:
    _gym.register(id=CMG_ENV_ID, entry_point="aod_lerobot.envs.wrappers:make_cmg_env", disable_env_checker=False)
