"""The `aod_reinforce` policy: a categorical policy and its REINFORCE baseline."""

from __future__ import annotations

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from aod_lerobot.avdb.state import state_inputs
from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.aod_reinforce.configuration_aod_reinforce import AODReinforceConfig
from aod_lerobot.policies.encoders import ImageEncoder, ObservationFusion, build_encoder, mlp

OBS_IMAGE = "observation.image"
OBS_VIEW_FEATURES = "observation.view_features"
OBS_STATE = "observation.state"


class AODReinforcePolicy(PreTrainedPolicy):
    config_class = AODReinforceConfig
    name = "aod_reinforce"

    def __init__(self, config: AODReinforceConfig, dataset_meta: object | None = None, **kwargs: object) -> None:
        super().__init__(config)
        config.validate_features()
        self.config = config
        backbone, img_dim = build_encoder(config.encoder, config.image_feature_dim, config.pretrained_backbone_weights, config.freeze_backbone)
        self.encoder = ImageEncoder(backbone, img_dim)
        self.fusion = ObservationFusion(state_inputs(config.use_pose), config.state_embed_dim)
        n = img_dim + config.state_embed_dim
        self.actor = mlp(n, config.hidden_dim, config.n_actions)
        self.critic = mlp(n, config.hidden_dim, 1)

    @classmethod
    def _load_as_safetensor(cls, model: AODReinforcePolicy, model_file: str, map_location: str, strict: bool) -> AODReinforcePolicy:
        return super()._load_as_safetensor(model, model_file, map_location, True)

    def get_optim_params(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        """No memory between steps: nothing to clear."""

    def logits(self, batch: dict[str, Tensor]) -> Tensor:
        feats = batch[OBS_VIEW_FEATURES] if OBS_VIEW_FEATURES in batch else self.encoder(batch[OBS_IMAGE])
        return self.actor(self.fusion(feats, batch[OBS_STATE]))

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        raise AODInputError("aod_reinforce learns online from its own rollouts: train it with `aod train reinforce`, not lerobot-train")

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: object) -> Tensor:
        return self.select_action(batch).unsqueeze(1)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: object) -> Tensor:
        logits = self.logits(batch)
        if self.config.action_selection == "sample":
            return torch.distributions.Categorical(logits=logits).sample().unsqueeze(-1)
        return logits.argmax(-1, keepdim=True)
