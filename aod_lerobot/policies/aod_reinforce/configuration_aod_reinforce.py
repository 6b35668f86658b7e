"""Configuration of the `aod_reinforce` policy: REINFORCE with a learned baseline ([10])."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig

from aod_lerobot.avdb.scene import ACTIONS
from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.encoders import check_encoder_name


@PreTrainedConfig.register_subclass("aod_reinforce")
@dataclass
class AODReinforceConfig(PreTrainedConfig):
    """A policy (7 logits) and a baseline (a value) over the observation stream every policy shares;
    trained online by `aod train reinforce` (torchrl's `ReinforceLoss`) with the classification reward.
    `action_selection`: `argmax` (default) or `sample` in `select_action`."""

    n_obs_steps: int = 1
    n_actions: int = len(ACTIONS)
    action_selection: str = "argmax"
    use_pose: bool = False
    encoder: str = "cnn"
    pretrained_backbone_weights: str | None = None
    freeze_backbone: bool = False
    image_feature_dim: int = 128
    image_features_fingerprint: str | None = None
    image_resolution: list[int] | None = None
    state_embed_dim: int = 64
    hidden_dim: int = 256
    optimizer_lr: float = 3e-4
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.IDENTITY, "ACTION": NormalizationMode.IDENTITY}
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        check_encoder_name(self.encoder)
        if self.action_selection not in ("argmax", "sample"):
            raise AODInputError(f"aod_reinforce: action_selection must be argmax or sample, got {self.action_selection!r}")

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(lr=self.optimizer_lr)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if "observation.state" not in self.input_features:
            raise AODInputError("aod_reinforce needs observation.state")
        if not self.image_features and "observation.view_features" not in self.input_features:
            raise AODInputError("aod_reinforce needs observation.image (or observation.view_features)")

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None
