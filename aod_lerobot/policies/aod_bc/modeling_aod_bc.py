"""The `aod_bc` policy: behaviour cloning as action classification."""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from aod_lerobot.policies.aod_bc.configuration_aod_bc import AODBCConfig

OBS_IMAGE = "observation.image"
OBS_STATE = "observation.state"
OBS_CMG = "observation.cmg"  # the CMG's graph feature (GFE), present for BC-G
ACTION = "action"


class SmallCNN(nn.Module):
    """A compact encoder that trains from scratch on a CPU in minutes."""

    def __init__(self, out_dim: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, 32, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(64, 128, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d((2, 4)), nn.Flatten(),
        )  # fmt: skip
        self.proj = nn.Linear(128 * 8, out_dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.proj(self.net(x))


def build_backbone(config: AODBCConfig) -> tuple[nn.Module, int]:
    """(module mapping (B, 3, H, W) to (B, D), D)."""
    kind, _, name = config.encoder.partition(":")
    if kind == "cnn":
        return SmallCNN(config.image_feature_dim), config.image_feature_dim
    weights = config.pretrained_backbone_weights
    is_file = weights is not None and weights.endswith((".pt", ".pth", ".safetensors", ".bin"))
    if kind == "torchvision":
        import torchvision

        model = torchvision.models.get_model(name, weights=None if (weights is None or is_file) else weights)
        dim = model.fc.in_features if hasattr(model, "fc") else model.classifier[-1].in_features
        if hasattr(model, "fc"):
            model.fc = nn.Identity()
        else:
            model.classifier = nn.Identity()
    else:
        try:
            import timm
        except ImportError as exc:
            raise ImportError(f"aod_bc: encoder {config.encoder!r} needs timm (pip install timm)") from exc
        model = timm.create_model(name, pretrained=False, num_classes=0)
        dim = model.num_features
    if is_file:
        if weights.endswith(".safetensors"):
            from safetensors.torch import load_file

            state = load_file(weights)
        else:
            state = torch.load(weights, map_location="cpu", weights_only=True)
        model.load_state_dict(state, strict=False)
    if config.freeze_backbone:
        for p in model.parameters():
            p.requires_grad_(False)
    return model, dim


class AODBCPolicy(PreTrainedPolicy):
    config_class = AODBCConfig
    name = "aod_bc"

    def __init__(self, config: AODBCConfig, **kwargs: object) -> None:
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.backbone, img_dim = build_backbone(config)
        state_dim = config.robot_state_feature.shape[0]
        self.state_mlp = nn.Sequential(nn.Linear(state_dim, config.state_feature_dim), nn.ReLU())
        cmg = config.input_features.get(OBS_CMG)
        self.cmg_mlp = nn.Sequential(nn.Linear(cmg.shape[0], config.state_feature_dim), nn.ReLU()) if cmg is not None else None
        fused = img_dim + config.state_feature_dim * (2 if cmg is not None else 1)
        self.head = nn.Sequential(
            nn.Linear(fused, config.hidden_dim), nn.ReLU(), nn.Dropout(config.dropout),
            nn.Linear(config.hidden_dim, config.hidden_dim), nn.ReLU(),
            nn.Linear(config.hidden_dim, config.n_actions),
        )  # fmt: skip

    def get_optim_params(self) -> dict:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        """No memory between steps: nothing to clear."""

    def logits(self, batch: dict[str, Tensor]) -> Tensor:
        image = batch[OBS_IMAGE]
        if image.ndim == 5:  # (B, T=1, C, H, W) when a sampler adds a time axis
            image = image[:, -1]
        state = batch[OBS_STATE]
        if state.ndim == 3:
            state = state[:, -1]
        parts = [self.backbone(image), self.state_mlp(state)]
        if self.cmg_mlp is not None:
            cmg = batch[OBS_CMG]
            parts.append(self.cmg_mlp(cmg[:, -1] if cmg.ndim == 3 else cmg))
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
