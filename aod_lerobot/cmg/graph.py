"""The contextualized memory graph (CMG), Section III-D of the seed paper.

A node is a pose v = (x, y, beta) (eq. 5); the pose after an action follows eq. (6) with the scan's
translation step d and rotation step alpha. A pose within a tolerance of an existing node *is* that
node (which also re-anchors odometry there). Nodes keep the image feature of their view and the
time step they were created at; edges keep their action. The local memory (LM, Fig. 5b) holds, per
node and target, the box and the action taken there; it is written only when a task succeeds.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import networkx as nx
import numpy as np

from aod_lerobot.avdb.scene import ACTIONS

FORMAT = "aod_lerobot.cmg"
VERSION = 1

# Translation directions relative to the heading; rotations turn by +/- alpha (eq. 6).
_OFFSET = {"forward": 0.0, "backward": math.pi, "left": math.pi / 2, "right": -math.pi / 2}


class CMGFileError(ValueError):
    pass


def next_pose(pose: tuple[float, float, float], action: str, d: float, alpha: float) -> tuple[float, float, float]:
    """Eq. (6): rotations turn in place by +alpha (rotate_ccw) or -alpha (rotate_cw); translations move
    d along the heading (forward), against it (backward) or at +/-90 degrees (left/right), keeping it."""
    x, y, b = pose
    if action == "rotate_ccw":
        return (x, y, _wrap(b + alpha))
    if action == "rotate_cw":
        return (x, y, _wrap(b - alpha))
    if action in _OFFSET:
        a = b + _OFFSET[action]
        return (x + d * math.cos(a), y + d * math.sin(a), b)
    return pose  # done


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def iou(a: tuple[float, ...] | None, b: tuple[float, ...] | None) -> float:
    if a is None or b is None:
        return 0.0
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


@dataclass
class Memory:
    box: tuple[float, float, float, float]
    action: int


@dataclass
class ContextualizedMemoryGraph:
    d: float  # translation step, metres
    alpha: float  # rotation step, radians
    scene: str = ""
    pos_tol: float | None = None  # default d / 2
    # Odometry drifts (eq. 6 assumes every translation is exactly d along the heading), so a pose
    # match is only trusted when the stored view also looks alike (mean absolute difference in [0, 1]).
    view_tol: float = 0.01
    poses: list[tuple[float, float, float]] = field(default_factory=list)
    features: list[np.ndarray] = field(default_factory=list)
    created: list[int] = field(default_factory=list)
    edges: dict[tuple[int, int], int] = field(default_factory=dict)  # (node, action) -> node
    memory: dict[int, dict[int, Memory]] = field(default_factory=dict)  # node -> target -> LM entry
    end_states: dict[int, set[int]] = field(default_factory=dict)  # target -> nodes where done succeeded
    t: int = 0  # the time step of eq. (3): one per decision over the scan's whole task sequence

    def __post_init__(self) -> None:
        if self.pos_tol is None:
            self.pos_tol = self.d / 2
        # Indexes over `edges` (the only source of truth), so planning and the sub-CMG never scan all edges.
        self.out: dict[int, dict[int, int]] = {}  # node -> action -> node
        self.adjacent: dict[int, set[int]] = {}  # undirected, self-loops left out
        for (u, a), v in list(self.edges.items()):
            self.add_edge(u, a, v)

    def __len__(self) -> int:
        return len(self.poses)

    # -- nodes and edges --------------------------------------------------------------------
    def find(self, pose: tuple[float, float, float], feature: np.ndarray | None = None) -> int | None:
        """The node this pose is (within pos_tol, half a rotation step and, given a view feature,
        view_tol), or None."""
        if not self.poses:
            return None
        p = np.asarray(self.poses)
        dist = np.hypot(p[:, 0] - pose[0], p[:, 1] - pose[1])
        dang = np.abs(np.angle(np.exp(1j * (p[:, 2] - pose[2]))))
        ok = (dist <= self.pos_tol) & (dang < self.alpha / 2)
        cand = np.nonzero(ok)[0]
        if feature is not None and cand.size:
            f = np.asarray(feature, dtype=np.float32)
            cand = np.array([c for c in cand if self.features[c].shape == f.shape and np.abs(self.features[c] - f).mean() <= self.view_tol], dtype=int)
        if cand.size == 0:
            return None
        return int(cand[np.argmin(dist[cand])])

    def locate(self, pose: tuple[float, float, float], feature: np.ndarray, t: int) -> int:
        """The node of `pose`, created (with its view's feature and time step) if new."""
        node = self.find(pose, feature)
        if node is not None:
            return node
        self.poses.append(tuple(float(v) for v in pose))
        self.features.append(np.asarray(feature, dtype=np.float32))
        self.created.append(int(t))
        return len(self.poses) - 1

    def add_edge(self, u: int, action: int, v: int) -> None:
        old = self.edges.get((u, action))
        if old is not None and old != v:
            self.out[u].pop(action, None)
            if old not in self.out[u].values():
                self.adjacent[u].discard(old)
                self.adjacent[old].discard(u)
        self.edges[(u, action)] = v
        self.out.setdefault(u, {})[action] = v
        if u != v:
            self.adjacent.setdefault(u, set()).add(v)
            self.adjacent.setdefault(v, set()).add(u)

    # -- local memory -----------------------------------------------------------------------
    def commit(self, target: int, steps: list[tuple[int, tuple[float, float, float, float] | None, int]]) -> None:
        """Write a *successful* task's (node, box, action) steps into the LM; its last node is an end state."""
        for node, box, action in steps:
            if box is not None:
                self.memory.setdefault(node, {})[target] = Memory(tuple(float(v) for v in box), int(action))
        if steps and steps[-1][2] == ACTIONS.index("done"):
            self.end_states.setdefault(target, set()).add(steps[-1][0])

    def remembered(self, node: int, target: int) -> Memory | None:
        return self.memory.get(node, {}).get(target)

    def remembered_nodes(self, target: int) -> list[int]:
        return [n for n, m in self.memory.items() if target in m]

    def plan(self, start: int, target: int) -> list[int] | None:
        """Actions of a shortest path (A* on the CMG) from `start` to a remembered end state of the
        target, through nodes remembered for it (where it was in view on a successful task), ending
        with done; None when there is none."""
        ends = self.end_states.get(target)
        # Memory search only starts from a state the memory holds for this target (Section III-E).
        if not ends or self.remembered(start, target) is None:
            return None
        if start in ends:
            return [ACTIONS.index("done")]
        g = nx.DiGraph()
        for u in self.remembered_nodes(target):
            for a, v in self.out.get(u, {}).items():
                if v != u and self.remembered(v, target) is not None:
                    g.add_edge(u, v, action=a)
        if start not in g:
            return None
        best = None
        for end in ends:
            if end not in g:
                continue
            try:
                path = nx.astar_path(g, start, end, heuristic=self._heuristic)
            except nx.NetworkXNoPath:
                continue
            if best is None or len(path) < len(best):
                best = path
        if best is None:
            return None
        return [g.edges[u, v]["action"] for u, v in zip(best[:-1], best[1:], strict=True)] + [ACTIONS.index("done")]

    def _heuristic(self, a: int, b: int) -> float:
        pa, pb = self.poses[a], self.poses[b]
        return math.hypot(pa[0] - pb[0], pa[1] - pb[1]) / (self.d * 1.5)

    # -- persistence ------------------------------------------------------------------------
    def to_json(self) -> dict:
        return {
            "format": FORMAT, "version": VERSION, "scene": self.scene, "d": self.d, "alpha": self.alpha, "pos_tol": self.pos_tol,
            "view_tol": self.view_tol,
            "poses": self.poses, "features": [f.tolist() for f in self.features], "created": self.created,
            "edges": [[u, a, v] for (u, a), v in self.edges.items()],
            "memory": [[n, t, list(m.box), m.action] for n, ms in self.memory.items() for t, m in ms.items()],
            "end_states": {str(t): sorted(ns) for t, ns in self.end_states.items()}, "t": self.t,
        }  # fmt: skip

    def save(self, path: str | Path) -> Path:
        """Written to a temporary file and renamed into place: a crash never leaves half a memory."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "w") as fh:
                json.dump(self.to_json(), fh)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path

    @classmethod
    def load(cls, path: str | Path, *, scene: str | None = None) -> ContextualizedMemoryGraph:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise CMGFileError(f"{path}: not a readable CMG file ({exc})") from exc
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise CMGFileError(f"{path}: not a CMG file (field 'format' is not {FORMAT!r})")
        if data.get("version") != VERSION:
            raise CMGFileError(f"{path}: CMG file version {data.get('version')!r}, this code reads version {VERSION}")
        if scene is not None and data.get("scene") != scene:
            raise CMGFileError(f"{path}: memory of scan {data.get('scene')!r}, not of {scene!r}")
        try:
            g = cls(float(data["d"]), float(data["alpha"]), data["scene"], float(data["pos_tol"]), float(data["view_tol"]))
            g.poses = [tuple(p) for p in data["poses"]]
            g.features = [np.asarray(f, dtype=np.float32) for f in data["features"]]
            g.created = [int(t) for t in data["created"]]
            for u, a, v in data["edges"]:
                g.add_edge(int(u), int(a), int(v))
            for n, t, box, a in data["memory"]:
                g.memory.setdefault(int(n), {})[int(t)] = Memory(tuple(box), int(a))
            g.end_states = {int(t): set(ns) for t, ns in data["end_states"].items()}
            g.t = int(data["t"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CMGFileError(f"{path}: malformed CMG file ({exc!r})") from exc
        if not (len(g.poses) == len(g.features) == len(g.created)):
            raise CMGFileError(f"{path}: fields 'poses', 'features' and 'created' differ in length")
        return g
