"""`aod_dqn`: the Q-learning baselines of Table III (DQN, DQN-C, D3QN, D3QN-C)."""

from aod_lerobot.policies.aod_dqn.configuration_aod_dqn import AODDQNConfig

__all__ = ["AODDQNConfig"]
