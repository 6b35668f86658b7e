"""`aod_bc`: behaviour cloning for AOD as a 7-way action classifier (the paper's BC baseline, [12])."""

from aod_lerobot.policies.aod_bc.configuration_aod_bc import AODBCConfig

__all__ = ["AODBCConfig"]
