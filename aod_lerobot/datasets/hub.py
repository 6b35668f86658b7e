"""Push and pull through lerobot / huggingface_hub; the token is found the usual way (HF_TOKEN or
`hf auth login`), the endpoint from HF_ENDPOINT."""

from __future__ import annotations

import json
from pathlib import Path

from aod_lerobot.datasets.export import AOD_META_FILE, card_text


def push_dataset(root: str | Path, repo_id: str, *, private: bool = False) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    ds = LeRobotDataset(repo_id, root=root)
    meta_path = root / AOD_META_FILE
    extra = {"dataset_description": card_text(json.loads(meta_path.read_text()))} if meta_path.is_file() else {}
    ds.push_to_hub(private=private, tags=["aod", "avdb", "active-object-detection"], **extra)


def pull_dataset(repo_id: str, root: str | Path | None = None):  # noqa: ANN201 - LeRobotDataset, imported lazily
    """Download (or reuse) the dataset; returns the loaded LeRobotDataset."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo_id, root=root)
