"""The `aod_dqn` policy: Q-values over the 7 actions, a plain or dueling head."""

from __future__ import annotations

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from aod_lerobot.avdb.state import state_inputs
from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.aod_dqn.configuration_aod_dqn import AODDQNConfig
from aod_lerobot.policies.encoders import ImageEncoder, ObservationFusion, build_encoder, mlp

OBS_IMAGE = "observation.image"
OBS_VIEW_FEATURES = "observation.view_features"
OBS_STATE = "observation.state"


class QHead(nn.Module):
    """Q(s, .): an MLP, or the dueling form Q = V(s) + A(s, .) - mean_a A(s, a)."""

    def __init__(self, n_in: int, hidden: int, n_actions: int, dueling: bool) -> None:
        super().__init__()
        self.dueling = dueling
        self.advantage = mlp(n_in, hidden, n_actions)
        self.value = mlp(n_in, hidden, 1) if dueling else None

    def forward(self, features: Tensor) -> Tensor:
        a = self.advantage(features)
        if self.value is None:
            return a
        return self.value(features) + a - a.mean(dim=-1, keepdim=True)


class AODDQNPolicy(PreTrainedPolicy):
    config_class = AODDQNConfig
    name = "aod_dqn"

    def __init__(self, config: AODDQNConfig, dataset_meta: object | None = None, **kwargs: object) -> None:
        super().__init__(config)
        config.validate_features()
        self.config = config
        backbone, img_dim = build_encoder(config.encoder, config.image_feature_dim, config.pretrained_backbone_weights, config.freeze_backbone)
        self.encoder = ImageEncoder(backbone, img_dim)
        self.fusion = ObservationFusion(state_inputs(config.use_pose), config.state_embed_dim)
        self.q = QHead(img_dim + config.state_embed_dim, config.hidden_dim, config.n_actions, config.dueling)

    @classmethod
    def _load_as_safetensor(cls, model: AODDQNPolicy, model_file: str, map_location: str, strict: bool) -> AODDQNPolicy:
        return super()._load_as_safetensor(model, model_file, map_location, True)

    def get_optim_params(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        """No memory between steps: nothing to clear."""

    def q_values(self, batch: dict[str, Tensor]) -> Tensor:
        feats = batch[OBS_VIEW_FEATURES] if OBS_VIEW_FEATURES in batch else self.encoder(batch[OBS_IMAGE])
        return self.q(self.fusion(feats, batch[OBS_STATE]))

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        raise AODInputError("aod_dqn learns online from its own rollouts: train it with `aod train dqn`, not lerobot-train")

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: object) -> Tensor:
        return self.select_action(batch).unsqueeze(1)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: object) -> Tensor:
        """(B, 1) int64: the greedy action."""
        return self.q_values(batch).argmax(-1, keepdim=True)
