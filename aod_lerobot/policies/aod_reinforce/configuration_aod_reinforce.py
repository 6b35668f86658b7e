"""Configuration of the `aod_reinforce` policy: REINFORCE with a learned baseline ([10])."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig

from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.online import OnlineRLConfig


@PreTrainedConfig.register_subclass("aod_reinforce")
@dataclass
class AODReinforceConfig(OnlineRLConfig):
    """A policy (7 logits) and a baseline (a value) over the observation stream every policy shares;
    trained online by `aod train reinforce` (torchrl's `ReinforceLoss`) with the classification reward.
    `action_selection`: `argmax` (default) or `sample` in `select_action`. The encoder and input fields
    are `OnlineRLConfig`'s (`policies/online.py`)."""

    action_selection: str = "argmax"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.action_selection not in ("argmax", "sample"):
            raise AODInputError(f"aod_reinforce: action_selection must be argmax or sample, got {self.action_selection!r}")
