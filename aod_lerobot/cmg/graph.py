"""The contextualized memory graph (CMG), Section III-D of the seed paper.

A node is a pose v = (x, y, beta) (eq. 5). A pose within `pos_tol` and half a rotation step of an
existing node *is* that node, which also re-anchors odometry there. Identity comes from the pose
alone; an appearance check (`view_tol`, the mean absolute difference of the stored 8x6 view) is an
optional extra. Nodes keep the image feature of their view and the time they were created (in
decisions and in tasks of the scan's sequence); edges keep their action. The graph also remembers
moves that collided (`blocked`): structure the robot has seen, whatever the task's outcome.

The local memory (LM, Fig. 5b) holds, per node and target, the box and the action taken there; it is
written only when a task succeeds, and the node where that task said `done` becomes an end state of
the target.

Beyond the paper, for the `lifelong` memory (`cmg.algorithm`): `failures` holds, per node and target,
the actions that ended or caused a failed task there (with the box seen when they did), and `seen` the
latest box of each target at each node on any task, success or not: what the robot knows of where a
target is in view (None: seen out of view, e.g. where a move lost it), the map `map_plan` searches
and what `vetoed` reads a move into a view without the target from. Algorithm 1 (`plan`) reads neither.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import networkx as nx
import numpy as np

from aod_lerobot.atomic import write_json
from aod_lerobot.avdb.poses import wrap_angle
from aod_lerobot.avdb.scene import ACTIONS
from aod_lerobot.errors import AODInputError

FORMAT = "aod_lerobot.cmg"
VERSION = 3
READS = (2, 3)  # version 2 files (before `failures` and `seen`) load with both empty
DONE = ACTIONS.index("done")


class CMGFileError(AODInputError):
    """A memory file that cannot be used; the message names the file and the field."""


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
class Failure:
    box: tuple[float, float, float, float] | None  # the target's box when the action was taken (None: out of view)
    kind: str  # the task's failure reason (done_too_far, target_lost, collision, max_steps, ...)


def boxes_agree(a: tuple[float, ...] | None, b: tuple[float, ...] | None, u_th: float) -> bool:
    """Eq. (7)'s test of a memory against the current view: IoU > u_th (two out-of-view boxes agree)."""
    return (a is None and b is None) or iou(a, b) > u_th


@dataclass
class ContextualizedMemoryGraph:
    d: float  # translation step, metres
    alpha: float  # rotation step, radians
    scene: str = ""
    pos_tol: float | None = None  # default d / 2: half the distance to the nearest other position
    view_tol: float | None = None  # None: identity from pose alone
    poses: list[tuple[float, float, float]] = field(default_factory=list)
    features: list[np.ndarray] = field(default_factory=list)
    created: list[int] = field(default_factory=list)  # decision count at creation
    created_task: list[int] = field(default_factory=list)  # task count at creation
    edges: dict[tuple[int, int], int] = field(default_factory=dict)  # (node, action) -> node
    blocked: set[tuple[int, int]] = field(default_factory=set)  # (node, action) that collided
    memory: dict[int, dict[int, Memory]] = field(default_factory=dict)  # node -> target -> LM entry
    end_states: dict[int, set[int]] = field(default_factory=dict)  # target -> nodes where done succeeded
    failures: dict[int, dict[int, dict[int, Failure]]] = field(default_factory=dict)  # node -> target -> action -> failure
    seen: dict[int, dict[int, tuple[float, float, float, float] | None]] = field(default_factory=dict)  # node -> target -> latest box (None: out of view)
    t: int = 0  # decisions so far over the scan's task sequence
    tasks: int = 0  # tasks so far over the scan's task sequence

    def __post_init__(self) -> None:
        if self.pos_tol is None:
            self.pos_tol = self.d / 2
        # Indexes over `edges` (the only source of truth), so planning and the sub-CMG never scan all edges.
        self.out: dict[int, dict[int, int]] = {}  # node -> action -> node
        self.adjacent: dict[int, set[int]] = {}  # undirected, self-loops left out
        self.max_step = 0.0  # the longest move seen, for an admissible A* heuristic on any geometry
        for (u, a), v in list(self.edges.items()):
            self.add_edge(u, a, v)
        # The poses as an array, grown with the list: node search reads it every decision, and
        # converting the list each time costs more than the search.
        self._pose_array: tuple[list, np.ndarray, int] | None = None
        # Bumped by every change that can change a map plan; `map_plan` caches its search per target on it.
        self.revision = 0
        self._to_end: dict[int, tuple[int, dict[int, tuple[int, int]]]] = {}

    def pose_array(self) -> np.ndarray:
        """(N, 3) the nodes' poses; rows appended to `poses` since the last call are copied in, and a
        replaced list is read afresh."""
        n = len(self.poses)
        cache = self._pose_array
        if cache is None or cache[0] is not self.poses or cache[2] > n:
            cache = (self.poses, np.zeros((max(16, 2 * n), 3)), 0)
        src, arr, filled = cache
        if filled < n:
            if len(arr) < n:
                arr = np.concatenate([arr, np.zeros((max(n, len(arr)), 3))])
            arr[filled:n] = np.asarray(self.poses[filled:n], dtype=np.float64)
        self._pose_array = (src, arr, n)
        return arr[:n]

    def __len__(self) -> int:
        return len(self.poses)

    # -- nodes and edges --------------------------------------------------------------------
    def find(self, pose: tuple[float, float, float], feature: np.ndarray | None = None) -> int | None:
        """The node this pose is (within pos_tol and half a rotation step, and within view_tol of
        its stored view when that check is on), or None."""
        if not self.poses:
            return None
        p = self.pose_array()
        dist = np.hypot(p[:, 0] - pose[0], p[:, 1] - pose[1])
        dang = np.abs(np.angle(np.exp(1j * (p[:, 2] - pose[2]))))
        cand = np.nonzero((dist <= self.pos_tol) & (dang < self.alpha / 2))[0]
        if self.view_tol is not None and feature is not None and cand.size:
            f = np.asarray(feature, dtype=np.float32)
            cand = np.array([c for c in cand if self.features[c].shape == f.shape and np.abs(self.features[c] - f).mean() <= self.view_tol], dtype=int)
        if cand.size == 0:
            return None
        return int(cand[np.argmin(dist[cand])])

    def locate(self, pose: tuple[float, float, float], feature: np.ndarray) -> int:
        """The node of `pose`, created (with its view's feature and the current time) if new."""
        node = self.find(pose, feature)
        if node is not None:
            return node
        self.poses.append((float(pose[0]), float(pose[1]), wrap_angle(float(pose[2]))))
        self.features.append(np.asarray(feature, dtype=np.float32))
        self.created.append(self.t)
        self.created_task.append(self.tasks)
        return len(self.poses) - 1

    def add_edge(self, u: int, action: int, v: int) -> None:
        old = self.edges.get((u, action))
        if old == v:
            return
        self.revision += 1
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
            (xu, yu, _), (xv, yv, _) = self.poses[u], self.poses[v]
            self.max_step = max(self.max_step, math.hypot(xu - xv, yu - yv))

    def block(self, node: int, action: int) -> None:
        """A move from `node` collided: never take it from memory again."""
        if (int(node), int(action)) not in self.blocked:
            self.blocked.add((int(node), int(action)))
            self.revision += 1

    # -- local memory -----------------------------------------------------------------------
    def commit(self, target: int, steps: list[tuple[int, tuple[float, float, float, float] | None, int]]) -> None:
        """Write a *successful* task's (node, box, action) steps into the LM; its last node is an end state.

        A node stays an end state only while its latest memory for the target is `done`: a later
        success that went on from there (objects moved, or a better place to stop) overwrites it, and a
        plan to it would then stop where the newer memory says to move on."""
        latest: dict[int, int] = {}
        for node, box, action in steps:
            if box is not None:
                self.memory.setdefault(node, {})[target] = Memory(tuple(float(v) for v in box), int(action))
                latest[node] = int(action)
            # An action a success took is no failure here (a loop's veto is a guess; this is evidence).
            if self.failures.get(node, {}).get(target, {}).pop(int(action), None) is not None:
                self.revision += 1
        ends = self.end_states.setdefault(target, set())
        before = set(ends)
        ends -= {n for n, a in latest.items() if a != DONE}
        if steps and steps[-1][2] == DONE:
            ends.add(steps[-1][0])
        if ends != before:
            self.revision += 1

    def fail(self, node: int, target: int, action: int, box: tuple[float, float, float, float] | None, kind: str) -> None:
        """`action` at `node` ended or caused a failed task for `target` (lifelong memory); a `done` that
        failed there also ends the node's life as an end state of the target (the object moved)."""
        per = self.failures.setdefault(int(node), {}).setdefault(int(target), {})
        if int(action) not in per:
            self.revision += 1
        if int(action) == DONE and int(node) in self.end_states.get(int(target), set()):
            self.end_states[int(target)].discard(int(node))
            self.revision += 1
        per[int(action)] = Failure(None if box is None else tuple(float(v) for v in box), str(kind))

    def vetoed(self, node: int, target: int, box: tuple[float, float, float, float] | None, u_th: float) -> set[int]:
        """The actions that failed here for `target` while its box looked as it does now (IoU > u_th:
        a failure remembered before the object moved vetoes nothing), and the moves from here into a
        node where the target was last seen out of view (the view at a node does not depend on the way
        there: one lost target closes every move the map knows into that view)."""
        failed = {a for a, f in self.failures.get(node, {}).get(target, {}).items() if boxes_agree(box, f.box, u_th)}
        hidden = {a for a, v in self.out.get(node, {}).items() if v != node and self.seen.get(v, {}).get(target, ()) is None}
        return failed | hidden

    def see(self, target: int, steps: list[tuple[int, tuple[float, float, float, float] | None, int]]) -> None:
        """Record, at the nodes of a task's steps, the box of `target` there or None where it was out of
        view, whatever the task's outcome."""
        for node, box, _ in steps:
            at = self.seen.setdefault(node, {})
            new = None if box is None else tuple(float(v) for v in box)
            if target not in at or (at[target] is None) != (new is None):
                self.revision += 1
            at[target] = new

    def map_plan(self, start: int, target: int) -> list[int] | None:
        """Actions of a shortest path on the robot's own map to a remembered end state of `target`,
        ending with done: from any node, over any move the robot has made (never one that collided or
        failed for this target), through nodes where the target was last seen in view. None when the
        map holds no such path.

        Every move costs one step, so a breadth-first search backwards from the end states is A* with
        a zero heuristic; one search serves every start until the map changes (`revision`)."""
        ends = self.end_states.get(target)
        if not ends:
            return None
        if start in ends:
            return [DONE]
        table = self._map_table(target)
        best = table.get(start)
        if best is None:  # the start need not be seen yet (this task's view is recorded after it): one step into the table
            steps = [(table[v][0], a) for a, v in sorted(self.out.get(start, {}).items()) if v in table and self._usable(start, a, v, target)]
            if not steps:
                return None
            best = min(steps)
            best = (best[0] + 1, best[1])
        actions, node = [], start
        while node not in ends:
            _, a = table[node] if node in table else best
            actions.append(a)
            node = self.out[node][a]
        return actions + [DONE]

    def _usable(self, u: int, a: int, v: int, target: int) -> bool:
        return u != v and (u, a) not in self.blocked and a not in self.failures.get(u, {}).get(target, {})

    def _map_table(self, target: int) -> dict[int, tuple[int, int]]:
        """node -> (steps to the nearest end state, the first action of that path) over the map of
        nodes where `target` was seen in view; ties go to the lower action index."""
        cached = self._to_end.get(target)
        if cached is not None and cached[0] == self.revision:
            return cached[1]
        ends = self.end_states.get(target, set())
        allowed = {n for n, at in self.seen.items() if at.get(target) is not None} | ends
        into: dict[int, list[tuple[int, int]]] = {}
        for u in allowed:
            for a, v in self.out.get(u, {}).items():
                if v in allowed and self._usable(u, a, v, target):
                    into.setdefault(v, []).append((u, a))
        table: dict[int, tuple[int, int]] = {}
        frontier = sorted(ends)
        dist = {n: 0 for n in frontier}
        while frontier:
            nxt = []
            for v in frontier:
                for u, a in into.get(v, []):
                    if u in dist and dist[u] <= dist[v]:
                        continue
                    d = dist[v] + 1
                    if u not in dist:
                        dist[u] = d
                        table[u] = (d, a)
                        nxt.append(u)
                    elif a < table[u][1]:
                        table[u] = (d, a)
            frontier = sorted(nxt)
        self._to_end[target] = (self.revision, table)
        return table

    def remembered(self, node: int, target: int) -> Memory | None:
        return self.memory.get(node, {}).get(target)

    def remembered_nodes(self, target: int) -> list[int]:
        return [n for n, m in self.memory.items() if target in m]

    def plan(self, start: int, target: int) -> list[int] | None:
        """Actions of a shortest path (A* on the CMG) from `start` to a remembered end state of the
        target, through nodes remembered for it (where it was in view on a successful task) and
        never along a move that collided, ending with done; None when there is none."""
        ends = self.end_states.get(target)
        # Memory search only starts from a state the memory holds for this target (Section III-E).
        if not ends or self.remembered(start, target) is None:
            return None
        if start in ends:
            return [DONE]
        g = nx.DiGraph()
        for u in self.remembered_nodes(target):
            for a, v in self.out.get(u, {}).items():
                if v != u and (u, a) not in self.blocked and self.remembered(v, target) is not None:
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
        return [g.edges[u, v]["action"] for u, v in zip(best[:-1], best[1:], strict=True)] + [DONE]

    def _heuristic(self, a: int, b: int) -> float:
        # Admissible whatever the scan's geometry: no move is longer than the longest one seen.
        pa, pb = self.poses[a], self.poses[b]
        return math.hypot(pa[0] - pb[0], pa[1] - pb[1]) / max(self.max_step, 1e-9)

    # -- persistence ------------------------------------------------------------------------
    def to_json(self) -> dict:
        return {
            "format": FORMAT, "version": VERSION, "scene": self.scene, "d": self.d, "alpha": self.alpha, "pos_tol": self.pos_tol,
            "view_tol": self.view_tol,
            "poses": self.poses, "features": [f.tolist() for f in self.features], "created": self.created,
            "created_task": self.created_task, "edges": [[u, a, v] for (u, a), v in self.edges.items()],
            "blocked": sorted([u, a] for u, a in self.blocked),
            "memory": [[n, t, list(m.box), m.action] for n, ms in self.memory.items() for t, m in ms.items()],
            "end_states": {str(t): sorted(ns) for t, ns in self.end_states.items()}, "t": self.t, "tasks": self.tasks,
            "failures": [[n, t, a, None if f.box is None else list(f.box), f.kind] for n, ts in self.failures.items() for t, fs in ts.items()
                         for a, f in fs.items()],
            "seen": [[n, t, None if box is None else list(box)] for n, ts in self.seen.items() for t, box in ts.items()],
        }  # fmt: skip

    def save(self, path: str | Path) -> Path:
        """Written to a temporary file and renamed into place: a crash never leaves half a memory."""
        return write_json(path, self.to_json())

    @classmethod
    def load(cls, path: str | Path, *, scene: str | None = None) -> ContextualizedMemoryGraph:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise CMGFileError(f"{path}: not a readable CMG file ({exc})") from exc
        return cls.from_json(data, path, scene=scene)

    @classmethod
    def from_json(cls, data: dict, path: str | Path, *, scene: str | None = None) -> ContextualizedMemoryGraph:
        """The graph `to_json` wrote (its features may be one (N, D) array), checked field by field;
        `path` names where it came from in the errors."""
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise CMGFileError(f"{path}: not a CMG file (field 'format' is not {FORMAT!r})")
        if data.get("version") not in READS:
            raise CMGFileError(f"{path}: CMG file version {data.get('version')!r}, this code reads versions {', '.join(map(str, READS))}")
        if scene is not None and data.get("scene") != scene:
            raise CMGFileError(f"{path}: memory of scan {data.get('scene')!r}, not of {scene!r}")
        try:
            view_tol = data["view_tol"]
            g = cls(float(data["d"]), float(data["alpha"]), data["scene"], float(data["pos_tol"]), None if view_tol is None else float(view_tol))
            g.poses = [(float(x), float(y), float(b)) for x, y, b in data["poses"]]
            g.features = [np.asarray(f, dtype=np.float32) for f in data["features"]]  # a list of views, or the rows of one array
            g.created = [int(t) for t in data["created"]]
            g.created_task = [int(t) for t in data["created_task"]]
            edges = [(int(u), int(a), int(v)) for u, a, v in data["edges"]]
            blocked = [(int(u), int(a)) for u, a in data["blocked"]]
            memory = [(int(n), int(t), tuple(float(v) for v in box), int(a)) for n, t, box, a in data["memory"]]
            end_states = {int(t): {int(n) for n in ns} for t, ns in data["end_states"].items()}
            g.t, g.tasks = int(data["t"]), int(data["tasks"])
            later = data["version"] >= 3
            failures = [(int(n), int(t), int(a), None if box is None else tuple(float(v) for v in box), str(kind))
                        for n, t, a, box, kind in (data["failures"] if later else [])]  # fmt: skip
            seen = [(int(n), int(t), None if box is None else tuple(float(v) for v in box)) for n, t, box in (data["seen"] if later else [])]
        except (KeyError, TypeError, ValueError) as exc:
            raise CMGFileError(f"{path}: malformed CMG file ({exc!r})") from exc
        n = len(g.poses)
        if not (n == len(g.features) == len(g.created) == len(g.created_task)):
            raise CMGFileError(f"{path}: fields 'poses', 'features', 'created' and 'created_task' differ in length")
        _check_ids(path, "edges", [i for u, _, v in edges for i in (u, v)], n)
        _check_ids(path, "blocked", [u for u, _ in blocked], n)
        _check_ids(path, "memory", [m[0] for m in memory], n)
        _check_ids(path, "end_states", [i for ns in end_states.values() for i in ns], n)
        _check_ids(path, "failures", [f[0] for f in failures], n)
        _check_ids(path, "seen", [s[0] for s in seen], n)
        boxes_of = {"memory": [m[2] for m in memory], "failures": [f[3] for f in failures], "seen": [s[2] for s in seen]}
        boxes_of = {k: [b for b in v if b is not None] for k, v in boxes_of.items()}
        for field_name, boxes in boxes_of.items():
            bad = [b for b in boxes if len(b) != 4]
            if bad:
                raise CMGFileError(f"{path}: field {field_name!r} has a box of {len(bad[0])} numbers, not 4 (x0, y0, x1, y1)")
        for field_name, actions in (("edges", [a for _, a, _ in edges]), ("blocked", [a for _, a in blocked]), ("memory", [m[3] for m in memory]),
                                    ("failures", [f[2] for f in failures])):  # fmt: skip
            bad = [a for a in actions if not 0 <= a < len(ACTIONS)]
            if bad:
                raise CMGFileError(f"{path}: field {field_name!r} has action index {bad[0]}, not one of 0..{len(ACTIONS) - 1}")
        for u, a, v in edges:
            g.add_edge(u, a, v)
        g.blocked = set(blocked)
        for node, target, box, a in memory:
            g.memory.setdefault(node, {})[target] = Memory(box, a)
        g.end_states = end_states
        for node, target, a, box, kind in failures:
            g.failures.setdefault(node, {}).setdefault(target, {})[a] = Failure(box, kind)
        for node, target, box in seen:
            g.seen.setdefault(node, {})[target] = box
        return g


def _check_ids(path: Path, field_name: str, ids: list[int], n: int) -> None:
    bad = [i for i in ids if not 0 <= i < n]
    if bad:
        raise CMGFileError(f"{path}: field {field_name!r} refers to node {bad[0]}, but the graph has nodes 0..{n - 1}")
