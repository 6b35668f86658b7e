"""Configuration of the `aod_dqn` policy: the Q-learning baselines of the seed paper's Table III."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig

from aod_lerobot.avdb.scene import ACTIONS
from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.encoders import check_encoder_name

VARIANTS = ("dqn", "dqn_c", "d3qn", "d3qn_c")


@PreTrainedConfig.register_subclass("aod_dqn")
@dataclass
class AODDQNConfig(PreTrainedConfig):
    """A Q-network over the observation stream every policy shares (image encoder + target box +
    feasible-action mask); `select_action` is greedy.

    `variant`: `dqn` (DQN [9]: prioritized experience replay, a delayed target network, the box reward),
    `d3qn` (+ double Q-learning and a dueling head), and `dqn_c` / `d3qn_c` (the same with the
    classification reward of [6], [10]). Trained online by `aod train dqn`, not by lerobot-train.
    """

    n_obs_steps: int = 1
    n_actions: int = len(ACTIONS)
    variant: str = "dqn"
    use_pose: bool = False
    encoder: str = "cnn"
    pretrained_backbone_weights: str | None = None
    freeze_backbone: bool = False
    image_feature_dim: int = 128
    image_features_fingerprint: str | None = None
    image_resolution: list[int] | None = None
    state_embed_dim: int = 64
    hidden_dim: int = 256
    optimizer_lr: float = 1e-4
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.IDENTITY, "ACTION": NormalizationMode.IDENTITY}
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        check_encoder_name(self.encoder)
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

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(lr=self.optimizer_lr)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if "observation.state" not in self.input_features:
            raise AODInputError("aod_dqn needs observation.state")
        if not self.image_features and "observation.view_features" not in self.input_features:
            raise AODInputError("aod_dqn needs observation.image (or observation.view_features)")

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None
