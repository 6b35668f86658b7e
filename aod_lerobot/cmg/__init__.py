"""The contextualized memory graph: the graph, odometry, the long-term memory, the graph feature (GFE)
and Algorithm 1 as a wrapper around any policy."""

from aod_lerobot.cmg.features import GFE_DIM, GFEConfig, gfe, graph_feature, sub_cmg, view_feature
from aod_lerobot.cmg.graph import CMGFileError, ContextualizedMemoryGraph, iou
from aod_lerobot.cmg.memory import CMGConfig, LongTermMemory, box_of
from aod_lerobot.cmg.odometry import ODOMETRY_MODELS, Odometry, next_pose
from aod_lerobot.cmg.wrapper import BRANCHES, CMGAgent

__all__ = [
    "BRANCHES", "GFE_DIM", "ODOMETRY_MODELS", "CMGAgent", "CMGConfig", "CMGFileError", "ContextualizedMemoryGraph", "GFEConfig",
    "LongTermMemory", "Odometry", "box_of", "gfe", "graph_feature", "iou", "next_pose", "sub_cmg", "view_feature",
]  # fmt: skip
