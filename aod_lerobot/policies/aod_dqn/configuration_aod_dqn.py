"""Configuration of the `aod_dqn` policy: the Q-learning baselines of the seed paper's Table III."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig

from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.online import OnlineRLConfig
from aod_lerobot.ranges import POSITIVE, UNIT, ranged

VARIANTS = ("dqn", "dqn_c", "d3qn", "d3qn_c")


@PreTrainedConfig.register_subclass("aod_dqn")
@dataclass
class AODDQNConfig(OnlineRLConfig):
    """A Q-network over the observation stream every policy shares (image encoder + target box +
    feasible-action mask); `select_action` is greedy.

    `variant`: `dqn` (DQN [9]: prioritized experience replay, a delayed target network, the box reward),
    `d3qn` (+ double Q-learning and a dueling head), and `dqn_c` / `d3qn_c` (the same with the
    classification reward of [6], [10]). Trained online by `aod train dqn`, not by lerobot-train.
    The encoder and input fields are `OnlineRLConfig`'s (`policies/online.py`).
    """

    variant: str = "dqn"
    optimizer_lr: float = ranged(1e-4, POSITIVE)
    # `select_action` takes a random move with this probability, as DQN is evaluated (Mnih et al. 2015:
    # epsilon = 0.05): a greedy Q-policy without memory can loop between two states until the step
    # limit. The move is drawn among those the observation's feasible-action mask allows. 0: greedy.
    eval_epsilon: float = ranged(0.05, UNIT)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.variant not in VARIANTS:
            raise AODInputError(f"aod_dqn: variant must be one of {', '.join(VARIANTS)}, got {self.variant!r}")

    @property
    def dueling(self) -> bool:
        return self.variant.startswith("d3qn")

    @property
    def double_dqn(self) -> bool:
        return self.variant.startswith("d3qn")

    @property
    def reward(self) -> str:
        return "classification" if self.variant.endswith("_c") else "box"
