"""The contextualized memory graph: the graph, odometry, the long-term memory, the graph feature (GFE),
and the memory's decisions (Algorithm 1, and the lifelong memory beyond it) as a wrapper around any
policy."""

from aod_lerobot.cmg.algorithm import BRANCHES, MemoryDecisions
from aod_lerobot.cmg.features import GFE_DIM, GFEConfig, gfe, graph_feature, sub_cmg, view_feature
from aod_lerobot.cmg.graph import CMGFileError, ContextualizedMemoryGraph, iou
from aod_lerobot.cmg.memory import CMG_MODES, CMGConfig, CMGMode, LongTermMemory, box_of, failure_step
from aod_lerobot.cmg.odometry import ODOMETRY_MODELS, Odometry, next_pose
from aod_lerobot.cmg.wrapper import CMGAgent

__all__ = [
    "BRANCHES", "CMG_MODES", "GFE_DIM", "ODOMETRY_MODELS", "CMGAgent", "CMGConfig", "CMGFileError", "CMGMode", "ContextualizedMemoryGraph",
    "GFEConfig", "LongTermMemory", "MemoryDecisions", "Odometry", "box_of", "failure_step", "gfe", "graph_feature", "iou", "next_pose",
    "sub_cmg", "view_feature",
]  # fmt: skip
