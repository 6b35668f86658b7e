"""The `aod_bc` policy: behaviour cloning as action classification."""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from aod_lerobot.avdb.state import PAPER_STATE_DIM
from aod_lerobot.policies.aod_bc.configuration_aod_bc import AODBCConfig
from aod_lerobot.policies.checks import check_dataset
from aod_lerobot.policies.encoders import ImageEncoder, build_encoder

OBS_IMAGE = "observation.image"
OBS_STATE = "observation.state"
OBS_CMG = "observation.cmg"  # the CMG's graph feature (GFE), present for BC-G
OBS_IMAGE_FEATURES = "observation.view_features"
ACTION = "action"


def last_frame(x: Tensor, ndim: int) -> Tensor:
    """The newest frame when a sampler adds a time axis (B, T, ...)."""
    return x[:, -1] if x.ndim == ndim + 1 else x


class AODBCPolicy(PreTrainedPolicy):
    config_class = AODBCConfig
    name = "aod_bc"

    def __init__(self, config: AODBCConfig, dataset_meta: object | None = None, **kwargs: object) -> None:
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.on_features = OBS_IMAGE_FEATURES in config.input_features
        backbone, img_dim = build_encoder(config.encoder, config.image_feature_dim, config.pretrained_backbone_weights,
                                          config.freeze_backbone or self.on_features)  # fmt: skip
        # Trained on per-image features, the encoder they came from (ImageNet normalisation inside, as
        # the cache computes them) runs on pixels at evaluation; trained on images, lerobot's
        # normaliser feeds the backbone directly.
        self.backbone = ImageEncoder(backbone, img_dim) if self.on_features else backbone
        self.state_dim = config.robot_state_feature.shape[0] if config.use_pose else PAPER_STATE_DIM
        self.state_mlp = nn.Sequential(nn.Linear(self.state_dim, config.state_feature_dim), nn.ReLU())
        cmg = config.input_features.get(OBS_CMG)
        self.cmg_mlp = nn.Sequential(nn.Linear(cmg.shape[0], config.state_feature_dim), nn.ReLU()) if cmg is not None else None
        fused = img_dim + config.state_feature_dim * (2 if cmg is not None else 1)
        if dataset_meta is not None:
            check_dataset(self, dataset_meta)
        self.head = nn.Sequential(
            nn.Linear(fused, config.hidden_dim), nn.ReLU(), nn.Dropout(config.dropout),
            nn.Linear(config.hidden_dim, config.hidden_dim), nn.ReLU(),
            nn.Linear(config.hidden_dim, config.n_actions),
        )  # fmt: skip

    def get_optim_params(self) -> dict:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        """No memory between steps: nothing to clear."""

    @property
    def encoder(self) -> nn.Module:
        return self.backbone

    @classmethod
    def _load_as_safetensor(cls, model: AODBCPolicy, model_file: str, map_location: str, strict: bool) -> AODBCPolicy:
        # A checkpoint that does not fit the architecture is an error, never a half-random policy.
        return super()._load_as_safetensor(model, model_file, map_location, True)

    def logits(self, batch: dict[str, Tensor]) -> Tensor:
        state = last_frame(batch[OBS_STATE], 2)[..., : self.state_dim]
        if OBS_IMAGE_FEATURES in batch:
            image_features = last_frame(batch[OBS_IMAGE_FEATURES], 2)
        else:
            image_features = self.backbone(last_frame(batch[OBS_IMAGE], 4))
        parts = [image_features, self.state_mlp(state)]
        if self.cmg_mlp is not None:
            parts.append(self.cmg_mlp(last_frame(batch[OBS_CMG], 2)))
        return self.head(torch.cat(parts, dim=-1))

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        logits = self.logits(batch)
        target = batch[ACTION].long().reshape(-1)
        loss = F.cross_entropy(logits, target, reduction=reduction)
        acc = (logits.argmax(-1) == target).float().mean().item()
        return loss, {"accuracy": acc}

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: object) -> Tensor:
        return self.select_action(batch).unsqueeze(1)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: object) -> Tensor:
        """(B, 1) int64 action indices."""
        return self.logits(batch).argmax(-1, keepdim=True)
