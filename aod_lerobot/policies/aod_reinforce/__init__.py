"""`aod_reinforce`: the REINFORCE baseline of Table III ([10], the classification reward)."""

from aod_lerobot.policies.aod_reinforce.configuration_aod_reinforce import AODReinforceConfig

__all__ = ["AODReinforceConfig"]
