"""The contextualized memory graph: memory, sub-CMG features (GFE) and Algorithm 1 as a wrapper."""

from aod_lerobot.cmg.features import GFE_DIM, gfe, graph_feature, sub_cmg, view_feature
from aod_lerobot.cmg.graph import CMGFileError, ContextualizedMemoryGraph, iou, next_pose
from aod_lerobot.cmg.wrapper import CMGAgent

__all__ = [
    "GFE_DIM", "CMGAgent", "CMGFileError", "ContextualizedMemoryGraph", "gfe", "graph_feature", "iou", "next_pose",
    "sub_cmg", "view_feature",
]  # fmt: skip
