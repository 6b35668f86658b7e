"""Where the robot is in the CMG during one task: localised at the start (the scan's pose of the start
image, as a robot that knows where it stands in its home), then moved by odometry after each action;
the node is found or created from the pose (and, when that check is on, the view)."""

from __future__ import annotations

import numpy as np

from aod_lerobot.avdb.poses import compose
from aod_lerobot.avdb.scene import ACTIONS, DONE
from aod_lerobot.cmg.features import view_feature
from aod_lerobot.cmg.graph import ContextualizedMemoryGraph
from aod_lerobot.cmg.odometry import Odometry


class TaskTracker:
    def __init__(self, cmg: ContextualizedMemoryGraph, start_pose: tuple[float, float, float], odometry: Odometry | None = None) -> None:
        self.cmg = cmg
        self.odometry = odometry or Odometry()
        self.start_pose = tuple(float(v) for v in start_pose)
        self.node: int | None = None
        self.pose: tuple[float, float, float] = self.start_pose
        self.prev_action: int | None = None

    def observe(self, pixels: np.ndarray | None, measured: np.ndarray | None = None, *, view: np.ndarray | None = None) -> int:
        """The node of the current view (call once per decision, before deciding); `measured` is the
        odometry of the previous action (the env's `info["odometry"]`). `view`: the view's
        `view_feature` when the caller has it already (the batched env keeps one per image), in
        place of `pixels`."""
        view = view_feature(pixels) if view is None else view
        if self.node is None:
            self.node = self.cmg.locate(self.start_pose, view)
        elif self.prev_action != DONE:
            motion = self.odometry.motion(ACTIONS[self.prev_action], measured, self.cmg.d, self.cmg.alpha)
            node = self.cmg.locate(compose(self.pose, motion), view)
            self.cmg.add_edge(self.node, self.prev_action, node)
            self.node = node
        # An existing node re-anchors odometry at its pose; a new one keeps the predicted pose.
        self.pose = self.cmg.poses[self.node]
        return self.node

    def acted(self, action: int) -> None:
        self.prev_action = int(action)
        self.cmg.t += 1
