"""How the CMG learns the robot's motion between two decisions (the pose update of eq. 6).

- `measured` (default; ours): each move's pose change is what the robot's odometry reports. In an
  AVDB scan that is the displacement and rotation between the measured camera poses of the two
  images (AODEnv reports it as `info["odometry"]`), so a move that is not exactly `d` along the
  heading (a diagonal on a square grid, an irregular real scan) is still followed exactly.
- `eq6` (the paper's idealised model): every translation moves exactly `d` along the heading
  (forward), against it (backward) or at +/-90 degrees (left/right), every rotation turns exactly
  `alpha`. It drifts wherever a scan's moves differ from that model.

Either can add zero-mean Gaussian noise to show how node identity degrades: with `noise = s`, a
move's reported translation gets a standard deviation of `s` times its length on each axis, and its
heading one of `s` times (its turn + its length / d * alpha), so one straight step and one rotation
step are equally uncertain.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from aod_lerobot.avdb.poses import compose
from aod_lerobot.errors import AODInputError

OdometryModel = Literal["measured", "eq6"]
ODOMETRY_MODELS: tuple[str, ...] = ("measured", "eq6")

# Translation directions relative to the heading; rotations turn by +/- alpha (eq. 6).
_OFFSET = {"forward": 0.0, "backward": math.pi, "left": math.pi / 2, "right": -math.pi / 2}


def eq6_motion(action: str, d: float, alpha: float) -> np.ndarray:
    """Eq. (6) as a motion (forward, left, turn)."""
    if action == "rotate_ccw":
        return np.array([0.0, 0.0, alpha])
    if action == "rotate_cw":
        return np.array([0.0, 0.0, -alpha])
    if action in _OFFSET:
        a = _OFFSET[action]
        return np.array([d * math.cos(a), d * math.sin(a), 0.0])
    return np.zeros(3)  # done


def next_pose(pose: tuple[float, float, float], action: str, d: float, alpha: float) -> tuple[float, float, float]:
    """Eq. (6): the pose after `action` under the idealised motion model."""
    return compose(pose, eq6_motion(action, d, alpha))


class Odometry:
    """Turns (action, the env's measured motion) into the motion the CMG integrates."""

    def __init__(self, model: OdometryModel = "measured", noise: float = 0.0, seed: int | list[int] = 0) -> None:
        if model not in ODOMETRY_MODELS:
            raise AODInputError(f"unknown odometry model {model!r}; choose one of {', '.join(ODOMETRY_MODELS)}")
        if noise < 0:
            raise AODInputError(f"odometry noise must be >= 0, got {noise}")
        self.model = model
        self.noise = float(noise)
        self.rng = np.random.default_rng(seed)

    def motion(self, action: str, measured: np.ndarray | None, d: float, alpha: float) -> np.ndarray:
        if self.model == "eq6" or measured is None:
            m = eq6_motion(action, d, alpha)
        else:
            m = np.asarray(measured, dtype=np.float64).copy()
        if self.noise > 0 and action != "done":
            length = math.hypot(m[0], m[1])
            sigma_t = self.noise * length
            sigma_r = self.noise * (abs(m[2]) + length / d * alpha)
            m = m + self.rng.normal(0.0, 1.0, 3) * np.array([sigma_t, sigma_t, sigma_r])
        return m
