"""Graph feature extraction (GFE) over the sub-CMG, eqs. (2)-(3).

    N2 = ReLU( W . D~^(-1/2) A~ D~^(-1/2) H ),   A~ = A + I,   W = [exp(-(t - t_k) / tau)]_k

The sub-CMG is every node within `n_step` moves of the current node (edges taken both ways). H is
the nodes' stored view features; we append each node's pose relative to the current one, so that the
vector carries the local spatial structure the paper motivates the CMG with. The relative pose is
written with non-negative numbers (dx and dy in the robot frame split into their positive and
negative parts, and (1 + cos) / 2, (1 + sin) / 2 of the heading difference): eq. (2)'s ReLU acts on
a weighted sum over the nodes, and signed offsets would cancel or be clipped to zero there, leaving
nearby places with the same feature. The result has a fixed size, `VIEW_FEATURE_DIM + 6`, whatever
the sub-CMG's size.

The time scale is explicit. The paper writes `W = e^{-(t - t_k)}` with `t` a "time step"; read with
`t` counted in decisions over a whole task sequence (`time_unit="decision"`, `tau=1`, the literal
form) every node older than a few steps weighs ~0, so a revisited place (where memory should help)
gets a feature of ~0. `time_unit="task"` counts tasks of the scan's sequence instead; `tau` stretches
either. The default (tasks, tau = 50) was chosen by measurement: see BENCHMARKS.md ("GFE time scale").
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from aod_lerobot.cmg.graph import ContextualizedMemoryGraph
from aod_lerobot.errors import AODInputError
from aod_lerobot.ranges import DECAY, NON_NEGATIVE_INT, check_ranges, ranged

VIEW_GRID = (8, 6)  # (w, h) of the downsampled view kept per node
VIEW_FEATURE_DIM = VIEW_GRID[0] * VIEW_GRID[1] * 3
POSE_FEATURE_DIM = 6
GFE_DIM = VIEW_FEATURE_DIM + POSE_FEATURE_DIM
TIME_UNITS: tuple[str, ...] = ("decision", "task")


@dataclass(frozen=True)
class GFEConfig:
    """How the CMG feature is computed; a policy trained on it must be evaluated with the same."""

    n_step: int = ranged(3, NON_NEGATIVE_INT)  # sub-CMG radius in moves (Fig. 10)
    time_unit: Literal["decision", "task"] = "task"
    tau: float = ranged(50.0, DECAY)  # decay constant of eq. (3), in `time_unit`s; math.inf: no decay

    def __post_init__(self) -> None:
        if self.time_unit not in TIME_UNITS:
            raise AODInputError(f"GFE time_unit must be one of {', '.join(TIME_UNITS)}, got {self.time_unit!r}")
        check_ranges(self, "GFE ")

    @classmethod
    def paper(cls, n_step: int = 3) -> GFEConfig:
        """Eq. (3) read literally: t in decisions, no time constant."""
        return cls(n_step=n_step, time_unit="decision", tau=1.0)

    def to_json(self) -> dict:
        return {"n_step": self.n_step, "time_unit": self.time_unit, "tau": self.tau}


def view_feature(pixels: np.ndarray) -> np.ndarray:
    """A node's image feature: the view averaged down to an 8x6 colour grid, in [0, 1]."""
    return (cv2.resize(pixels, VIEW_GRID, interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0).reshape(-1)


def sub_cmg(cmg: ContextualizedMemoryGraph, node: int, n_step: int) -> list[int]:
    """Nodes within `n_step` moves of `node`, the node first."""
    adj = cmg.adjacent
    seen = {node: 0}
    q = deque([node])
    while q:
        u = q.popleft()
        if seen[u] == n_step:
            continue
        for v in sorted(adj.get(u, ())):
            if v not in seen:
                seen[v] = seen[u] + 1
                q.append(v)
    return list(seen)


def gfe(A: np.ndarray, H: np.ndarray, created: np.ndarray, t: float, tau: float = 1.0) -> np.ndarray:
    """Eqs. (2)-(3) on a given sub-graph: adjacency A (N x N), features H (N x D), creation times."""
    A_t = A + np.eye(len(A))
    d_inv_sqrt = 1.0 / np.sqrt(A_t.sum(axis=1))
    norm = d_inv_sqrt[:, None] * A_t * d_inv_sqrt[None, :]
    age = t - np.asarray(created, dtype=np.float64)
    W = (np.ones_like(age) if math.isinf(tau) else np.exp(-age / tau))[None, :]
    return np.maximum(W @ norm @ H, 0.0).reshape(-1)


def graph_feature(cmg: ContextualizedMemoryGraph, node: int, config: GFEConfig | None = None) -> np.ndarray:
    """The fixed-size CMG feature of `node` now (GFE_DIM floats)."""
    config = config or GFEConfig()
    nodes = sub_cmg(cmg, node, config.n_step)
    index = {n: i for i, n in enumerate(nodes)}
    A = np.zeros((len(nodes), len(nodes)))
    for u in nodes:
        for v in cmg.adjacent.get(u, ()):
            if v in index:
                A[index[u], index[v]] = 1.0
    x0, y0, b0 = cmg.poses[node]
    c, s = math.cos(b0), math.sin(b0)
    H = np.zeros((len(nodes), GFE_DIM))
    for i, n in enumerate(nodes):
        x, y, b = cmg.poses[n]
        fx, fy = c * (x - x0) + s * (y - y0), -s * (x - x0) + c * (y - y0)
        H[i, :VIEW_FEATURE_DIM] = cmg.features[n]
        H[i, VIEW_FEATURE_DIM:] = (max(fx, 0.0), max(-fx, 0.0), max(fy, 0.0), max(-fy, 0.0), (1 + math.cos(b - b0)) / 2, (1 + math.sin(b - b0)) / 2)
    if config.time_unit == "task":
        created, now = [cmg.created_task[n] for n in nodes], cmg.tasks
    else:
        created, now = [cmg.created[n] for n in nodes], cmg.t
    return gfe(A, H, np.array(created), now, config.tau).astype(np.float32)
