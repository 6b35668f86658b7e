"""Floor poses (x, y, beta) and motions between them, in the frame every scan is normalised to
(metres; beta counter-clockwise, so rotate_ccw turns by +alpha as in the paper's eq. 6).

A *motion* is what odometry reports for one move: (forward, left, turn) in the robot's frame
before the move. `compose(pose, relative_motion(pose, other)) == other` up to rounding.
"""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def relative_motion(a: tuple[float, float, float] | np.ndarray, b: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """The motion that takes pose `a` to pose `b`, as float64 (forward, left, turn)."""
    dx, dy = float(b[0]) - float(a[0]), float(b[1]) - float(a[1])
    c, s = math.cos(float(a[2])), math.sin(float(a[2]))
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap_angle(float(b[2]) - float(a[2]))])


def compose(pose: tuple[float, float, float], motion: np.ndarray | tuple[float, float, float]) -> tuple[float, float, float]:
    """The pose reached from `pose` by `motion`."""
    x, y, b = (float(v) for v in pose)
    f, left, turn = (float(v) for v in motion)
    c, s = math.cos(b), math.sin(b)
    return (x + c * f - s * left, y + s * f + c * left, wrap_angle(b + turn))
