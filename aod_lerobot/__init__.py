"""aod_lerobot: long-term active object detection (GAIL-AOD + CMG) on LeRobot, torchrl and gymnasium.

Importing the package registers the gymnasium environment `aod_lerobot/AOD-v0` (as lerobot's env
packages do), so `gymnasium.make("aod_lerobot:aod_lerobot/AOD-v0", scene_dirs=[...])` works; it
imports neither torch nor lerobot.
"""

import logging as _logging

import gymnasium as _gym


class _TorchcodecNotice(_logging.Filter):
    """lerobot logs a page-long traceback when torchcodec finds no FFmpeg; this project's datasets hold no
    videos, so one short line says it instead (wherever the project imports lerobot: CLI, scripts, notebooks)."""

    shown = False

    def filter(self, record: _logging.LogRecord) -> bool:
        if "torchcodec" not in str(record.msg):
            return True
        if self.shown:
            return False
        self.shown = True
        record.msg, record.args = "torchcodec cannot be loaded (no FFmpeg): lerobot decodes videos with pyav (aod_lerobot's datasets hold none)", ()
        return True


_logging.getLogger("lerobot.utils.import_utils").addFilter(_TorchcodecNotice())

__version__ = "0.1.0"
ENV_ID = "aod_lerobot/AOD-v0"
# The same env with the CMG's graph feature as `environment_state` (what lerobot-eval hands a policy as
# observation.environment_state; the avdb env type renames it to observation.cmg).
CMG_ENV_ID = "aod_lerobot/AOD-CMG-v0"

if ENV_ID not in _gym.registry:
    _gym.register(id=ENV_ID, entry_point="aod_lerobot.envs.aod_env:AODEnv", disable_env_checker=False)
if CMG_ENV_ID not in _gym.registry:
    _gym.register(id=CMG_ENV_ID, entry_point="aod_lerobot.envs.wrappers:make_cmg_env", disable_env_checker=False)
