"""The instance classifier behind the "-C" rewards: which of AVDB's 33 instances (or background) a box
crop shows. No detector weights can be downloaded here, so the project trains its own small one on box
crops of the train scans (`aod train classifier`, `rl/classifier.py`); it saves and loads with
`save_pretrained` / `from_pretrained` (`config.json` + `model.safetensors`, huggingface_hub's mixin).
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from huggingface_hub import PyTorchModelHubMixin
from torch import nn

from aod_lerobot.avdb.scene import Scene

BACKGROUND = 0


def box_crop(rgb: np.ndarray, box: tuple[float, float, float, float], size: int, margin: float = 0.1) -> np.ndarray:
    """The box (in the image's pixels) with a margin, resized to size x size; uint8 HxWx3."""
    h, w = rgb.shape[:2]
    x1, y1, x2, y2 = box
    mx, my = margin * (x2 - x1), margin * (y2 - y1)
    a, b = int(max(0, np.floor(x1 - mx))), int(min(w, np.ceil(x2 + mx)))
    c, d = int(max(0, np.floor(y1 - my))), int(min(h, np.ceil(y2 + my)))
    patch = rgb[c : max(c + 1, d), a : max(a + 1, b)]
    return cv2.resize(patch, (size, size), interpolation=cv2.INTER_AREA)


class InstanceClassifier(nn.Module, PyTorchModelHubMixin, library_name="aod_lerobot", tags=["aod", "avdb"]):
    """A small CNN over box crops -> logits over `n_classes` (instance ids; 0 = background)."""

    def __init__(self, n_classes: int = 34, crop: int = 32, width: int = 32) -> None:
        super().__init__()
        self.n_classes, self.crop = n_classes, crop
        self.net = nn.Sequential(
            nn.Conv2d(3, width, 3, padding=1), nn.BatchNorm2d(width), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(width, 2 * width, 3, padding=1), nn.BatchNorm2d(2 * width), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(2 * width, 4 * width, 3, padding=1), nn.BatchNorm2d(4 * width), nn.ReLU(), nn.AdaptiveAvgPool2d(1), nn.Flatten(),
            nn.Linear(4 * width, n_classes),
        )  # fmt: skip

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        """(B, 3, crop, crop) in [0, 1] -> (B, n_classes) logits."""
        return self.net((crops - 0.5) / 0.25)

    @staticmethod
    def to_tensor(crops: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(crops)).permute(0, 3, 1, 2).float() / 255.0

    @torch.no_grad()
    def confidence_table(self, scene: Scene, batch: int = 512) -> np.ndarray:
        """(images, n_classes): the probability of each instance on the crop of its box in each image
        (0 where the image has no box for it) — the confidence the "-C" rewards read."""
        self.eval()
        table = np.zeros((len(scene), self.n_classes), dtype=np.float32)
        crops, where = [], []
        for i, boxes in enumerate(scene.boxes):
            if not boxes:
                continue
            rgb = scene.rgb(scene.image_names[i])
            for b in boxes:
                if b.instance_id < self.n_classes:
                    crops.append(box_crop(rgb, (b.x1, b.y1, b.x2, b.y2), self.crop))
                    where.append((i, b.instance_id))
        for a in range(0, len(crops), batch):
            probs = torch.softmax(self(self.to_tensor(np.stack(crops[a : a + batch]))), dim=-1).numpy()
            for (i, iid), p in zip(where[a : a + batch], probs, strict=True):
                table[i, iid] = p[iid]
        return table
