"""Where the robot is in the CMG during one task: localised at the start (the scan's pose of the start
image), then moved by eq. (6) after each action, the node found or created from pose and view."""

from __future__ import annotations

import numpy as np

from aod_lerobot.avdb.scene import ACTIONS, DONE
from aod_lerobot.cmg.features import view_feature
from aod_lerobot.cmg.graph import ContextualizedMemoryGraph, next_pose


class TaskTracker:
    def __init__(self, cmg: ContextualizedMemoryGraph, start_pose: tuple[float, float, float]) -> None:
        self.cmg = cmg
        self.start_pose = tuple(float(v) for v in start_pose)
        self.node: int | None = None
        self.pose: tuple[float, float, float] = self.start_pose
        self.prev_action: int | None = None

    def observe(self, pixels: np.ndarray) -> int:
        """The node of the current view (call once per decision, before deciding)."""
        if self.node is None:
            self.node = self.cmg.locate(self.start_pose, view_feature(pixels), self.cmg.t)
        elif self.prev_action != DONE:
            pose = next_pose(self.pose, ACTIONS[self.prev_action], self.cmg.d, self.cmg.alpha)
            node = self.cmg.locate(pose, view_feature(pixels), self.cmg.t)
            self.cmg.add_edge(self.node, self.prev_action, node)
            self.node = node
        # An existing node re-anchors odometry at its pose; a new one keeps the predicted pose.
        self.pose = self.cmg.poses[self.node]
        return self.node

    def acted(self, action: int) -> None:
        self.prev_action = int(action)
        self.cmg.t += 1
