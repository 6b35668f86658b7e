"""The low-dimensional state shared by the LeRobot dataset (`observation.state`) and the environment
(`agent_pos`): one layout, defined once.

    [0:4]   target box x1, y1, x2, y2 divided by image width/height (in [0, 1]); zeros when not in view
    [4:10]  feasibility of forward, backward, left, right, rotate_ccw, rotate_cw (1 = possible)
    [10:14] pose x, y (metres, scan frame), cos(beta), sin(beta)
    [14:16] the target's distance (metres) as the task defines it — the median valid depth inside its
            box — and a flag: 1 when that distance is known, 0 (and distance 0) when the target is not
            in view or its box has no valid depth. The robot's camera is RGB-D (AVDB is an RGB-D
            dataset; the paper's robot carries a RealSense D435), so this is an observation, not an oracle.

Policies read the paper's inputs (box and mask) and, when asked, the pose and the distance
(`state_inputs`).
"""

from __future__ import annotations

import math

import numpy as np

from aod_lerobot.avdb.scene import MOVES
from aod_lerobot.avdb.tasks import SceneTasks

STATE_NAMES: list[str] = (
    ["box_x1", "box_y1", "box_x2", "box_y2"] + [f"can_{m}" for m in MOVES] + ["pose_x", "pose_y", "pose_cos", "pose_sin"]
    + ["target_distance", "target_distance_valid"]
)  # fmt: skip
STATE_DIM = len(STATE_NAMES)
BOX = slice(0, 4)
FEASIBLE = slice(4, 10)
POSE = slice(10, 14)
DISTANCE = slice(14, 16)
# The paper's inputs are the box and the feasible-action mask. The pose is in each scan's own frame,
# so it means nothing in an unseen home: policies leave it out unless asked to take it.
PAPER_STATE_DIM = FEASIBLE.stop
# The exact expert's optimal actions at a frame (one flag per action), a dataset column when exported with
# `--optimal-actions`: a training label, not an input. It sits under `observation.` because lerobot's
# processors pass only observation keys (and `action`) on to a policy; no policy reads it as an input.
OBS_OPTIMAL = "observation.optimal_actions"
# Per move (`MOVES` order), whether taking it from the frame's state keeps the target in view (1: the move is
# feasible and the target has a box in the image it leads to), a column exported with `--move-outcomes`: what
# the scan's graph says about every move, the expert's and the others. A training label, like OBS_OPTIMAL.
OBS_MOVE_OUTCOMES = "observation.move_outcomes"


def state_inputs(use_pose: bool = False, use_distance: bool = False) -> list[int]:
    """Indices of `observation.state` a policy reads."""
    idx = list(range(PAPER_STATE_DIM))
    if use_pose:
        idx += list(range(POSE.start, POSE.stop))
    if use_distance:
        idx += list(range(DISTANCE.start, DISTANCE.stop))
    return idx


def state_vector(tasks: SceneTasks, image: int, target_id: int) -> np.ndarray:
    scene = tasks.scene
    w, h = scene.image_size
    out = np.zeros(STATE_DIM, dtype=np.float32)
    box = scene.box_of(image, target_id)
    if box is not None:
        out[BOX] = (box.x1 / w, box.y1 / h, box.x2 / w, box.y2 / h)
    out[FEASIBLE] = scene.pointers[image] >= 0
    x, y, beta = scene.poses[image]
    out[POSE] = (x, y, math.cos(beta), math.sin(beta))
    target = tasks.targets.get(target_id)
    d = float(target.distance[image]) if target is not None else math.nan
    if box is not None and math.isfinite(d):
        out[DISTANCE] = (d, 1.0)
    return out
