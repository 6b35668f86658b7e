"""LeRobot policies of this project; importing registers their config types with lerobot."""

from aod_lerobot.policies.aod_bc.configuration_aod_bc import AODBCConfig

__all__ = ["AODBCConfig"]
