"""Expert trajectories as LeRobot datasets, and their trip to and from the Hugging Face Hub."""

from aod_lerobot.datasets.export import AOD_META_FILE, export_dataset
from aod_lerobot.datasets.hub import pull_dataset, push_dataset

__all__ = ["AOD_META_FILE", "export_dataset", "pull_dataset", "push_dataset"]
