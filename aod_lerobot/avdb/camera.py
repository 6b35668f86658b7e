"""AVDB's RGB camera, and where a target's box goes when the robot moves.

The intrinsics are the dataset's (`avdb-format.md`), in pixels of its 1920x1080 images; a box in
`observation.state` is in fractions of the image, so one normalised model serves every resized copy.

`box_after` predicts the target's box after a motion from what the robot observes now: the box and the
target's distance (the median depth inside the box, the camera's z). The target is taken as a patch facing
the camera at that depth; its corners move with the camera and are projected again. That is geometry, true in
any home, so a judgement of "this move loses the target" made from it carries to homes no policy trained on
(BENCHMARKS.md, "The camera's view veto"). Given the depth image too, `occluded_share` moves what it shows
with the camera and finds what will stand between the robot and the target; what is out of view now (beside or
behind the camera) it cannot see.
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
SIDE = X_PER_Z * max(CX_N, 1 - CX_N)  # the widest x / z in view


def predicted_box(state: np.ndarray, motion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The target's box after `motion` ((B, 3) or (3,): forward and left in metres, turn in radians,
    counter-clockwise; `avdb.poses.relative_motion`'s convention), from each row of `state` ((B, STATE_DIM)
    `observation.state`): (B, 4) x1, y1, x2, y2 in fractions of the image, unclipped, and (B,) the patch's depth
    after it (the camera's z; at most `NEAR_M` where the patch is behind the camera). NaN where the state has no
    distance to project from."""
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
    box = np.stack([np.minimum(ua, ub), v1, np.maximum(ua, ub), v2], axis=1)
    return box, np.where(behind, np.minimum(zm, NEAR_M), zm)


def box_after(state: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """(B,) the share of the target's box still inside the image after `motion` (`predicted_box`'s arguments):
    0 where it goes behind the camera, NaN where the state has no distance to project from."""
    box, zm = predicted_box(state, motion)
    u1, v1, u2, v2 = box.T
    with np.errstate(invalid="ignore"):
        area = np.maximum(u2 - u1, 1e-9) * np.maximum(v2 - v1, 1e-9)
        inside = np.clip(np.minimum(u2, 1) - np.maximum(u1, 0), 0, None) * np.clip(np.minimum(v2, 1) - np.maximum(v1, 0), 0, None)
        share = np.clip(inside / area, 0.0, 1.0)
        return np.where(np.isnan(zm), np.nan, np.where(zm <= NEAR_M, 0.0, share))


def occluded_share(depth: np.ndarray, state: np.ndarray, motion: np.ndarray, margin: float = 0.85, cells: int = 16) -> np.ndarray:
    """(B,) the share of the target's box after `motion` (`predicted_box`) that what the depth camera sees now
    hides: each pixel of `depth` ((B, h, w) metres, 0 where there is no reading; any h, w) is a point, moved
    with the camera and projected again with its footprint (a point nearer after the motion covers more of the
    image), and the box's part inside the image is covered where points nearer than `margin` of the target's
    new depth land, on a `cells` x `cells` grid. Something out of view now (behind or beside the camera) is not
    seen; 0 where the state has no distance."""
    state = np.atleast_2d(np.asarray(state, dtype=np.float64))
    depth = np.asarray(depth, dtype=np.float32).reshape(len(state), *np.shape(depth)[-2:])
    motion = np.broadcast_to(np.asarray(motion, dtype=np.float64), (len(state), 3))
    box, zm = predicted_box(state, motion)
    _, h, w = depth.shape
    u1, v1, u2, v2 = (np.clip(np.nan_to_num(box[:, k], nan=0.0), 0, 1) for k in range(4))
    reach = margin * np.nan_to_num(zm, nan=0.0)
    # Only a point nearer than the target after the motion can hide it: a point at depth d in view stands at most
    # SIDE * d off the optical axis, so after the motion its depth is at least d (cos t - SIDE |sin t|) - |forward|
    # cos t - |left| |sin t|. The points deeper than that bound are never moved.
    c, s = np.cos(motion[:, 2]), np.abs(np.sin(motion[:, 2]))
    lean = c - SIDE * s
    with np.errstate(divide="ignore"):
        bound = np.where(lean > 0, (reach + np.abs(motion[:, 0]) * c + np.abs(motion[:, 1]) * s) / lean, np.inf)
    row, py, px = np.nonzero((depth > 0) & (depth < bound[:, None, None]) & ((u2 > u1) & (v2 > v1))[:, None, None])
    out = np.zeros(len(state))
    if not row.size:
        return out
    d = depth[row, py, px]  # float32 from here: millions of points, metres to a millimetre
    u, v = ((px + 0.5) / w).astype(np.float32), ((py + 0.5) / h).astype(np.float32)
    forward, left, turn = (motion[row, k].astype(np.float32) for k in range(3))
    x, zz = d * (u - np.float32(CX_N)) * np.float32(X_PER_Z) + left, d - forward
    c, s = np.cos(turn), np.sin(turn)
    x2, z2 = x * c + zz * s, zz * c - x * s
    near = (z2 > NEAR_M) & (z2 < reach[row])
    row, d, x2, z2, v = row[near], d[near], x2[near], z2[near], v[near]
    pu, pv = CX_N + x2 / (z2 * X_PER_Z), CY_N + (v - CY_N) * d / z2
    half_u, half_v = 0.5 * d / z2 / w, 0.5 * d / z2 / h  # a pixel's footprint after the motion

    def cell_range(lo: np.ndarray, hi: np.ndarray, a: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The cells whose centres lie in [lo, hi) of the box's span [a, z)."""
        t0, t1 = (lo - a) / (z - a) * cells - 0.5, (hi - a) / (z - a) * cells - 0.5
        return np.clip(np.ceil(t0), 0, cells).astype(np.int64), np.clip(np.ceil(t1), 0, cells).astype(np.int64)

    j0, j1 = cell_range(pu - half_u, pu + half_u, u1[row], u2[row])
    i0, i1 = cell_range(pv - half_v, pv + half_v, v1[row], v2[row])
    ok = (j1 > j0) & (i1 > i0)
    if not ok.any():
        return out
    row, i0, i1, j0, j1 = row[ok], i0[ok], i1[ok], j0[ok], j1[ok]
    side = cells + 1
    diff = np.zeros(len(state) * side * side, dtype=np.int64)  # each footprint's rectangle, summed
    for di, dj, sign in ((i0, j0, 1), (i0, j1, -1), (i1, j0, -1), (i1, j1, 1)):
        diff += sign * np.bincount((row * side + di) * side + dj, minlength=diff.size)
    covered = diff.reshape(len(state), side, side).cumsum(1).cumsum(2)[:, :cells, :cells] > 0
    return covered.mean(axis=(1, 2))


def view_losing_moves(state: np.ndarray, motions: np.ndarray, threshold: float, depth: np.ndarray | None = None) -> np.ndarray:
    """(B, moves) bool: the moves that lose the target by what the robot observes: those the feasible-move mask
    rules out (a collision ends the task as surely), and those after which the camera model leaves at most
    `threshold` of the target's box in view (`box_after`; 0: the box wholly out) and, given the depth image
    now (`depth`, (B, h, w) metres), not hidden by what it shows (`occluded_share`). `motions`: (moves, 3),
    each move's motion (`Scene.move_motions`), or (B, moves, 3), each row's own (`Scene.heading_motions` at its
    image). Where the distance is unknown nothing is predicted from the camera."""
    state = np.atleast_2d(state)
    motions = np.broadcast_to(np.asarray(motions, dtype=np.float64), (len(state), *np.shape(motions)[-2:]))
    out = state[:, FEASIBLE] <= 0
    for k in range(motions.shape[1]):
        seen = np.nan_to_num(box_after(state, motions[:, k]), nan=1.0)
        if depth is not None:
            # A turn in place moves no point across another (no parallax): what hides the target then hides it now.
            ask = (seen > threshold) & ~out[:, k] & (np.hypot(motions[:, k, 0], motions[:, k, 1]) > 1e-6)
            if ask.any():
                seen[ask] *= 1.0 - occluded_share(np.asarray(depth)[ask], state[ask], motions[ask, k])
        out[:, k] |= seen <= threshold
    return out
