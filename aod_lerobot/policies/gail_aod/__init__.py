"""`gail_aod`: GAIL-AOD, the seed paper's generator (LSTM over observations + the CMG stream, actor-critic
heads) and discriminator, as a lerobot policy."""

from aod_lerobot.policies.gail_aod.configuration_gail_aod import GAILAODConfig

__all__ = ["GAILAODConfig"]
