"""What the deep-RL baselines (`aod_dqn`, `aod_reinforce`) share: a config base with the observation
stream's settings, and a policy mixin that builds that stream (image encoder + the state entries it
reads) and answers lerobot's interface for policies that learn online from their own rollouts."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig
from torch import Tensor, nn

from aod_lerobot.avdb.scene import ACTIONS
from aod_lerobot.avdb.state import state_inputs
from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.encoders import ObservationFusion, build_policy_encoder, check_encoder_name
from aod_lerobot.policies.saved import LoadsFromOwnFolder
from aod_lerobot.ranges import COUNT, POSITIVE, check_config, ranged

OBS_IMAGE = "observation.image"
OBS_VIEW_FEATURES = "observation.view_features"
OBS_STATE = "observation.state"


@dataclass
class OnlineRLConfig(PreTrainedConfig):
    """The observation stream's settings (the paper's inputs; the pose with `use_pose`, the target's distance
    with `use_distance`), the encoder choices every policy shares, and Adam at `optimizer_lr`. Not registered:
    the baselines subclass it."""

    n_obs_steps: int = 1
    n_actions: int = len(ACTIONS)
    use_pose: bool = False
    # Off: Table III's baselines read the paper's inputs. On, the distance answers whether the target is within
    # 1 m, which the box alone leaves ambiguous (BENCHMARKS.md, "The image-free inputs' information bound").
    use_distance: bool = False
    # The fair default: the frozen trunk of the project's instance classifier (trained on instance labels,
    # never on the expert's actions; `aod train` trains one first when no weights are given). `cnn` with
    # freeze_backbone=false: the baseline's own encoder, trained end to end on pixels.
    encoder: str = "classifier"
    pretrained_backbone_weights: str | None = None
    freeze_backbone: bool = True
    image_feature_dim: int = ranged(128, COUNT)
    image_features_fingerprint: str | None = None
    image_resolution: list[int] | None = None
    state_embed_dim: int = ranged(64, COUNT)
    hidden_dim: int = ranged(256, COUNT)
    optimizer_lr: float = ranged(3e-4, POSITIVE)
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.IDENTITY, "ACTION": NormalizationMode.IDENTITY}
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        check_config(self, "--policy.")
        check_encoder_name(self.encoder)

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(lr=self.optimizer_lr)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if OBS_STATE not in self.input_features:
            raise AODInputError(f"{self.type} needs {OBS_STATE}")
        if not self.image_features and OBS_VIEW_FEATURES not in self.input_features:
            raise AODInputError(f"{self.type} needs {OBS_IMAGE} (or {OBS_VIEW_FEATURES})")

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None


class OnlineRLPolicy(LoadsFromOwnFolder):
    """Mixin for a `PreTrainedPolicy` of an `OnlineRLConfig`: `build_stream` gives the encoder and the
    fusion, `stream(batch)` their features (from `observation.view_features` when the batch has them)."""

    config: OnlineRLConfig
    name: str

    def build_stream(self, config: OnlineRLConfig, from_saved: bool = False) -> int:
        """Build `self.encoder` and `self.fusion`; returns the width of the fused features."""
        config.validate_features()
        self.encoder = build_policy_encoder(config, config.freeze_backbone, from_saved)
        self.fusion = ObservationFusion(state_inputs(config.use_pose, config.use_distance), config.state_embed_dim)
        return self.encoder.dim + config.state_embed_dim

    def stream(self, batch: dict[str, Tensor]) -> Tensor:
        feats = batch[OBS_VIEW_FEATURES] if OBS_VIEW_FEATURES in batch else self.encoder(batch[OBS_IMAGE])
        return self.fusion(feats, batch[OBS_STATE])

    def get_optim_params(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        """No memory between steps: nothing to clear."""

    def keep_rows(self, index: Tensor) -> None:
        """Batched evaluation (`eval.batched`) drops finished episodes' rows: no state per row to keep."""

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        raise AODInputError(f"{self.name} learns online from its own rollouts: train it with `aod train {self.name.removeprefix('aod_')}`, not lerobot-train")

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: object) -> Tensor:
        return self.select_action(batch).unsqueeze(1)
