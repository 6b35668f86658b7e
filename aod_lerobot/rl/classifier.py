"""`aod train classifier`: the instance classifier of the "-C" rewards, on box crops of the train scans.

Crops of every annotated box (label: its instance id) and of random boxes that touch no annotated one
(label: background) are cut from the scans' RGB images. A share of the train scans' positions is held
out for the held-out accuracy; the accuracy on the test scans (KE, UE) is reported too. The classifier
is written with `save_pretrained` (written to a temporary folder and renamed) next to a card with its
accuracies.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from tqdm.auto import tqdm

from aod_lerobot.avdb.names import scan_seed
from aod_lerobot.avdb.scene import Scene, find_scans, load_scene
from aod_lerobot.envs.classifier import BACKGROUND, InstanceClassifier, box_crop
from aod_lerobot.envs.configuration_avdb import AVDBTrainEnvConfig
from aod_lerobot.errors import AODInputError


@dataclass
class ClassifierTrainConfig:
    env: AVDBTrainEnvConfig = field(default_factory=AVDBTrainEnvConfig)  # the scans it learns from
    test_splits: list[str] = field(default_factory=lambda: ["ke_test", "ue_test"])  # parts of env.split_file it is scored on
    output_dir: Path | None = None
    steps: int = 800
    batch_size: int = 128
    lr: float = 1e-3
    crop: int = 32
    holdout: float = 0.2  # share of each train scan's positions held out
    background_per_image: float = 0.3
    seed: int = 0

    def validate(self) -> None:
        if self.output_dir is None:
            raise AODInputError("aod train classifier needs --output_dir")
        if Path(self.output_dir).exists():
            raise FileExistsError(f"{self.output_dir} exists: choose another --output_dir")


def scan_crops(scene: Scene, crop: int, rng: np.random.Generator, background_per_image: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(crops uint8 (n, crop, crop, 3), labels, position of each crop's image)."""
    sizes = [(b.width, b.height) for bs in scene.boxes for b in bs]
    if not sizes:
        return np.zeros((0, crop, crop, 3), np.uint8), np.zeros(0, np.int64), np.zeros(0, np.int64)
    w, h = scene.image_size
    crops, labels, pos = [], [], []
    for i, boxes in enumerate(scene.boxes):
        want_bg = rng.random() < background_per_image
        if not boxes and not want_bg:
            continue
        rgb = scene.rgb(scene.image_names[i])
        for b in boxes:
            crops.append(box_crop(rgb, (b.x1, b.y1, b.x2, b.y2), crop))
            labels.append(b.instance_id)
            pos.append(scene.position_of[i])
        if want_bg:
            for _ in range(10):  # a box of a real box's size that touches no annotated box
                bw, bh = sizes[int(rng.integers(len(sizes)))]
                x1, y1 = rng.uniform(0, max(1.0, w - bw)), rng.uniform(0, max(1.0, h - bh))
                cand = (x1, y1, x1 + bw, y1 + bh)
                if all(cand[2] <= b.x1 or b.x2 <= cand[0] or cand[3] <= b.y1 or b.y2 <= cand[1] for b in boxes):
                    crops.append(box_crop(rgb, cand, crop, margin=0.0))
                    labels.append(BACKGROUND)
                    pos.append(scene.position_of[i])
                    break
    return np.stack(crops), np.array(labels), np.array(pos)


@torch.no_grad()
def accuracy(model: InstanceClassifier, crops: np.ndarray, labels: np.ndarray) -> float:
    model.eval()
    if len(crops) == 0:
        return float("nan")
    hits = 0
    for a in range(0, len(crops), 512):
        hits += int((model(model.to_tensor(crops[a : a + 512])).argmax(-1).numpy() == labels[a : a + 512]).sum())
    return hits / len(crops)


def train_classifier(cfg: ClassifierTrainConfig) -> Path:
    cfg.validate()
    from aod_lerobot.avdb.instances import AVDB_INSTANCES
    from aod_lerobot.avdb.synth.generate import split_scans

    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    train_x, train_y, hold_x, hold_y = [], [], [], []
    for path in find_scans(cfg.env.resolved_scene_dirs()):
        x, y, pos = scan_crops(load_scene(path), cfg.crop, rng, cfg.background_per_image)
        held = np.random.default_rng([cfg.seed, scan_seed(path.name)]).random(int(pos.max()) + 1 if len(pos) else 0) < cfg.holdout
        mask = held[pos] if len(pos) else np.zeros(0, bool)
        train_x.append(x[~mask]), train_y.append(y[~mask]), hold_x.append(x[mask]), hold_y.append(y[mask])
    X, Y = np.concatenate(train_x), np.concatenate(train_y)
    HX, HY = np.concatenate(hold_x), np.concatenate(hold_y)
    if len(X) == 0:
        raise AODInputError("no box crops in the training scans")
    model = InstanceClassifier(n_classes=max(AVDB_INSTANCES.values()) + 1, crop=cfg.crop)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    for _ in tqdm(range(cfg.steps), desc="classifier", unit="step"):
        model.train()
        idx = rng.integers(len(X), size=cfg.batch_size)
        loss = F.cross_entropy(model(model.to_tensor(X[idx])), torch.from_numpy(Y[idx]))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    scores = {"train": accuracy(model, X, Y), "held_out": accuracy(model, HX, HY), "chance": float(np.bincount(HY).max() / max(1, len(HY)))}
    for part in cfg.test_splits:
        xs, ys = [], []
        for path in split_scans(cfg.env.split_file, part, cfg.env.scenes_root):
            x, y, _ = scan_crops(load_scene(path), cfg.crop, rng, cfg.background_per_image)
            xs.append(x), ys.append(y)
        scores[part] = accuracy(model, np.concatenate(xs), np.concatenate(ys))
    out = Path(cfg.output_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        model.save_pretrained(tmp)
        counts = {"train_crops": int(len(X)), "held_out_crops": int(len(HX))}
        (tmp / "metrics.json").write_text(json.dumps({"accuracy": scores, **counts}, indent=2))
        (tmp / "README.md").write_text(
            '# AOD instance classifier\n\nThe instance classifier behind the classification ("-C") rewards of aod_lerobot: box crops '
            f"({cfg.crop}x{cfg.crop}) of AVDB's 33 instances and background, trained on {counts['train_crops']} crops of the train scans.\n\n"
            + "| crops | accuracy |\n|---|---|\n"
            + "".join(f"| {k} | {v:.3f} |\n" for k, v in scores.items())
        )
        tmp.rename(out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print("classifier accuracy: " + ", ".join(f"{k} {v:.3f}" for k, v in scores.items()))
    return out
