"""AVDB's RGB camera, and where a target's box goes when the robot moves.

The intrinsics are the dataset's (`avdb-format.md`), in pixels of its 1920x1080 images; a box in
`observation.state` is in fractions of the image, so one normalised model serves every resized copy.

`box_after` predicts the target's box after a motion from what the robot observes now: the box and the
target's distance (the median depth inside the box, the camera's z). The target is taken as a patch facing
the camera at that depth; its corners move with the camera and are projected again. That is geometry, true in
any home, so a judgement of "this move loses the target" made from it carries to homes no policy trained on
(BENCHMARKS.md, "The camera's view veto"). It cannot see occlusion: a move that puts a wall between the robot
and the target is not predicted.
"""

from __future__ import annotations

import numpy as np

from aod_lerobot.avdb.state import BOX, DISTANCE, FEASIBLE

AVDB_WIDTH, AVDB_HEIGHT = 1920, 1080
AVDB_FX, AVDB_FY, AVDB_CX, AVDB_CY = 1047.76, 1051.17, 959.26, 529.12
# A point at depth z and image fraction u stands z * (u - CX_N) * X_PER_Z to the right of the optical axis.
CX_N, CY_N = AVDB_CX / AVDB_WIDTH, AVDB_CY / AVDB_HEIGHT
X_PER_Z = AVDB_WIDTH / AVDB_FX
NEAR_M = 0.05  # a corner this close to the camera's plane, or behind it, is out of view


def box_after(state: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """(B,) the share of the target's box still inside the image after `motion` ((B, 3) or (3,): forward and
    left in metres, turn in radians, counter-clockwise; `avdb.poses.relative_motion`'s convention), from each
    row of `state` ((B, STATE_DIM) `observation.state`). NaN where the state has no distance to project from."""
    state = np.atleast_2d(np.asarray(state, dtype=np.float64))
    motion = np.broadcast_to(np.asarray(motion, dtype=np.float64), (len(state), 3))
    x1, y1, x2, y2 = (state[:, BOX.start + k] for k in range(4))
    z = np.where(state[:, DISTANCE.start + 1] > 0, state[:, DISTANCE.start], np.nan)
    forward, left, turn = motion[:, 0], motion[:, 1], motion[:, 2]
    c, s = np.cos(turn), np.sin(turn)

    def moved(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A point of the patch at image fraction `u` (camera frame: x right, z ahead) after the motion."""
        x, zz = z * (u - CX_N) * X_PER_Z + left, z - forward  # the camera moving left moves the point right
        return x * c + zz * s, zz * c - x * s  # turning counter-clockwise moves the scene right

    xa, za = moved(x1)
    xb, zb = moved(x2)
    _, zm = moved((x1 + x2) / 2)
    behind = (np.minimum(za, zb) <= NEAR_M) | (zm <= NEAR_M)
    with np.errstate(divide="ignore", invalid="ignore"):
        ua, ub = CX_N + xa / (za * X_PER_Z), CX_N + xb / (zb * X_PER_Z)
        # Heights do not change with the motion; their image rows do, with the patch's new depth.
        v1, v2 = CY_N + (y1 - CY_N) * z / zm, CY_N + (y2 - CY_N) * z / zm
        u1, u2 = np.minimum(ua, ub), np.maximum(ua, ub)
        area = np.maximum(u2 - u1, 1e-9) * np.maximum(v2 - v1, 1e-9)
        inside = np.clip(np.minimum(u2, 1) - np.maximum(u1, 0), 0, None) * np.clip(np.minimum(v2, 1) - np.maximum(v1, 0), 0, None)
        share = np.clip(inside / area, 0.0, 1.0)
    return np.where(np.isnan(z), np.nan, np.where(behind, 0.0, share))


def view_losing_moves(state: np.ndarray, motions: np.ndarray, threshold: float) -> np.ndarray:
    """(B, moves) bool: the moves that lose the target by what the robot observes: those the feasible-move mask
    rules out (a collision ends the task as surely), and those after which the camera model leaves at most
    `threshold` of the target's box in view (`box_after`; 0: the box wholly out). `motions`: (moves, 3), each
    move's motion (`Scene.move_motions`), or (B, moves, 3), each row's own (`Scene.heading_motions` at its
    image). Where the distance is unknown nothing is predicted from the camera."""
    state = np.atleast_2d(state)
    motions = np.broadcast_to(np.asarray(motions, dtype=np.float64), (len(state), *np.shape(motions)[-2:]))
    out = state[:, FEASIBLE] <= 0
    for k in range(motions.shape[1]):
        out[:, k] |= np.nan_to_num(box_after(state, motions[:, k]), nan=1.0) <= threshold
    return out
