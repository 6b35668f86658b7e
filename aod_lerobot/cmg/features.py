"""Graph feature extraction (GFE) over the sub-CMG, eqs. (2)-(3).

    N2 = ReLU( W . D~^(-1/2) A~ D~^(-1/2) H ),   A~ = A + I,   W = [exp(-(t - t_k))]_k

The sub-CMG is every node within `n_step` moves of the current node (edges taken both ways). H is
the nodes' stored view features; we append each node's pose relative to the current one
(dx, dy in the robot frame, cos and sin of the heading difference) so that the vector carries the
local spatial structure the paper motivates the CMG with. The result has a fixed size:
`VIEW_FEATURE_DIM + 4`, whatever the sub-CMG's size.
"""

from __future__ import annotations

import math
from collections import deque

import cv2
import numpy as np

from aod_lerobot.cmg.graph import ContextualizedMemoryGraph

VIEW_GRID = (8, 6)  # (w, h) of the downsampled view kept per node
VIEW_FEATURE_DIM = VIEW_GRID[0] * VIEW_GRID[1] * 3
GFE_DIM = VIEW_FEATURE_DIM + 4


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


def gfe(A: np.ndarray, H: np.ndarray, created: np.ndarray, t: float) -> np.ndarray:
    """Eqs. (2)-(3) on a given sub-graph: adjacency A (N x N), features H (N x D), creation steps."""
    A_t = A + np.eye(len(A))
    d_inv_sqrt = 1.0 / np.sqrt(A_t.sum(axis=1))
    norm = d_inv_sqrt[:, None] * A_t * d_inv_sqrt[None, :]
    W = np.exp(-(t - np.asarray(created, dtype=np.float64)))[None, :]
    return np.maximum(W @ norm @ H, 0.0).reshape(-1)


def graph_feature(cmg: ContextualizedMemoryGraph, node: int, t: int, n_step: int = 3) -> np.ndarray:
    """The fixed-size CMG feature of `node` at time step `t` (GFE_DIM floats)."""
    nodes = sub_cmg(cmg, node, n_step)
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
        dx, dy = x - x0, y - y0
        H[i, :VIEW_FEATURE_DIM] = cmg.features[n]
        H[i, VIEW_FEATURE_DIM:] = (c * dx + s * dy, -s * dx + c * dy, math.cos(b - b0), math.sin(b - b0))
    return gfe(A, H, np.array([cmg.created[n] for n in nodes]), t).astype(np.float32)
