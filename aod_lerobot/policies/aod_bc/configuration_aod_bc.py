"""Configuration of the `aod_bc` policy, registered with lerobot under that name."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig

from aod_lerobot.avdb.scene import ACTIONS


@PreTrainedConfig.register_subclass("aod_bc")
@dataclass
class AODBCConfig(PreTrainedConfig):
    """Image encoder + `observation.state` -> MLP -> logits over the 7 AOD actions, cross-entropy.

    `encoder` is `cnn` (a small CNN trained from scratch; works offline), `torchvision:<name>` (e.g.
    `torchvision:resnet18`) or `timm:<name>` (e.g. `timm:seresnet50`, the paper's backbone, when timm
    is installed). `pretrained_backbone_weights` is a local weights file, or for torchvision a weights
    enum name (`DEFAULT`, `IMAGENET1K_V1`) that torchvision can load from its cache; nothing is
    downloaded unless the user's torch hub cache lacks it and a network is there.
    """

    n_obs_steps: int = 1
    n_actions: int = len(ACTIONS)
    encoder: str = "cnn"
    pretrained_backbone_weights: str | None = None
    freeze_backbone: bool = False
    image_feature_dim: int = 128
    state_feature_dim: int = 64
    hidden_dim: int = 256
    dropout: float = 0.1
    optimizer_lr: float = 1e-3
    optimizer_weight_decay: float = 1e-4
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.MEAN_STD,
            "STATE": NormalizationMode.MEAN_STD,
            # Actions are class indices: never rescale them.
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        kind = self.encoder.split(":", 1)[0]
        if kind not in ("cnn", "torchvision", "timm"):
            raise ValueError(f"aod_bc: encoder must be 'cnn', 'torchvision:<name>' or 'timm:<name>', got {self.encoder!r}")

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if not self.image_features:
            raise ValueError("aod_bc needs an image input (observation.image)")
        if self.robot_state_feature is None:
            raise ValueError("aod_bc needs observation.state (target box, feasible moves, pose)")

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None
