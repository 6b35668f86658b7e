"""LeRobot policies of this project; importing registers their config types with lerobot."""

from aod_lerobot.policies.aod_bc.configuration_aod_bc import AODBCConfig
from aod_lerobot.policies.aod_dqn.configuration_aod_dqn import AODDQNConfig
from aod_lerobot.policies.aod_reinforce.configuration_aod_reinforce import AODReinforceConfig
from aod_lerobot.policies.gail_aod.configuration_gail_aod import GAILAODConfig

__all__ = ["AODBCConfig", "AODDQNConfig", "AODReinforceConfig", "GAILAODConfig"]
