"""Expert strategies over a scan's STN, all returning a state path (image indices) ending at a goal.

- `astar`: NetworkX A* to the nearest goal (short, the target may leave the view).
- `paper`: the seed's strategy, A* then the view-departure repair of eq. (1).
- `heuristic`: a per-state greedy choice from a box-based reward in the spirit of Liu et al. [9]
  (the target stays in view, paths are not shortest).
- `optimal`: exact; fewest states without the target in view, then fewest steps, for all starts of
  a target at once (one reverse Dijkstra over the goal set with a lexicographic cost).
"""

from __future__ import annotations

import math
from functools import cached_property

import networkx as nx
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from aod_lerobot.avdb.tasks import SceneTasks


class StrategyFailed(RuntimeError):
    """The strategy found no path for this task (counted, not fatal)."""


class ExpertPlanner:
    """Plans for every target of one scan; per-target work is cached across that target's tasks."""

    def __init__(self, tasks: SceneTasks, max_len: int = 200) -> None:
        self.tasks = tasks
        self.scene = tasks.scene
        self.max_len = max_len
        self._optimal_next: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    # -- shared -----------------------------------------------------------------------------
    @cached_property
    def _max_step(self) -> float:
        P = self.scene.pointers
        src, k = np.nonzero(P >= 0)
        d = self.scene.poses[P[src, k], :2] - self.scene.poses[src, :2]
        return float(np.hypot(d[:, 0], d[:, 1]).max()) or 1.0

    def _heuristic(self, a: str, b: str) -> float:
        # Admissible: one move covers at most the longest translation of the scan.
        pa = self.scene.poses[self.scene.index[a]]
        pb = self.scene.poses[self.scene.index[b]]
        return math.hypot(pa[0] - pb[0], pa[1] - pb[1]) / self._max_step

    def _astar(self, a: int, b: int) -> list[int] | None:
        names = self.scene.image_names
        try:
            path = nx.astar_path(self.scene.stn, names[a], names[b], heuristic=self._heuristic)
        except nx.NetworkXNoPath:
            return None
        return [self.scene.index[n] for n in path]

    def end_state(self, start: int, target: int) -> int:
        """The goal nearest to `start` in moves; among equally near goals the largest box."""
        goals = self.tasks.goals(target)
        area = self.tasks.targets[target].box_area
        seen = {start}
        frontier = [start]
        P = self.scene.pointers
        while frontier:
            hit = [v for v in frontier if goals[v]]
            if hit:
                return max(hit, key=lambda v: (area[v], -v))
            nxt = []
            for u in frontier:
                for v in P[u]:
                    if v >= 0 and v not in seen:
                        seen.add(int(v))
                        nxt.append(int(v))
            frontier = nxt
        raise StrategyFailed("no reachable goal")

    # -- strategies -------------------------------------------------------------------------
    def astar(self, start: int, target: int) -> list[int]:
        path = self._astar(start, self.end_state(start, target))
        if path is None:
            raise StrategyFailed("A* found no path")
        return path

    def paper(self, start: int, target: int) -> list[int]:
        """A* to the end state, then eq. (1): where a state lacks the target, step back one state,
        try every neighbour, re-plan from each to the end state, keep the sub-trajectory with the
        smallest view-departure length l_j = L_j - Num(E'_j), and continue along it."""
        end = self.end_state(start, target)
        path = self._astar(start, end)
        if path is None:
            raise StrategyFailed("A* found no path")
        in_view = self.tasks.targets[target].in_view
        P = self.scene.pointers
        i = 1
        while i < len(path):
            if in_view[path[i]]:
                i += 1
                continue
            prev = path[i - 1]
            best: tuple[int, int, list[int]] | None = None
            for p in P[prev]:
                if p < 0:
                    continue
                sub = [int(p)] if p == end else self._astar(int(p), end)
                if sub is None:
                    continue
                l_j = len(sub) - int(in_view[sub].sum())
                if best is None or (l_j, len(sub)) < best[:2]:
                    best = (l_j, len(sub), sub)
            if best is not None:
                path = path[:i] + best[2]
            # Move on even when no neighbour brings the target back, so the repair terminates.
            if not in_view[path[i]]:
                i += 1
            if len(path) > self.max_len:
                raise StrategyFailed(f"repaired path longer than {self.max_len}")
        return path

    def heuristic(self, start: int, target: int) -> list[int]:
        """Greedy on a box reward: larger and more centred boxes are better; never lose the target."""
        t = self.tasks.targets[target]
        goals = self.tasks.goals(target)
        W, H = self.scene.image_size
        path = [start]
        visited = {start}
        u = start
        while not goals[u]:
            best, best_score = -1, -math.inf
            for v in self.scene.pointers[u]:
                v = int(v)
                if v < 0 or v in visited or not t.in_view[v]:
                    continue
                b = self.scene.box_of(v, target)
                centre = abs((b.x1 + b.x2) / 2 - W / 2) / W
                score = t.box_area[v] / (W * H) - 0.1 * centre
                if score > best_score:
                    best, best_score = v, score
            if best < 0:
                raise StrategyFailed("heuristic stuck: no unvisited neighbour keeps the target in view")
            path.append(best)
            visited.add(best)
            u = best
            if len(path) > self.max_len:
                raise StrategyFailed(f"heuristic path longer than {self.max_len}")
        return path

    def optimal_tables(self, target: int) -> tuple[np.ndarray, np.ndarray]:
        """(cost, next) for every state: cost = M * (states without the target) + steps, and the
        successor on an optimal path (-1 at goals and where no goal is reachable)."""
        if target in self._optimal_next:
            return self._optimal_next[target]
        n = len(self.scene)
        P = self.scene.pointers
        in_view = self.tasks.targets[target].in_view
        goals = self.tasks.goals(target)
        M = n + 1  # more steps than any simple path: lexicographic (out-of-view count, steps)
        src, k = np.nonzero(P >= 0)
        dst = P[src, k]
        w = np.where(in_view[dst], 1.0, M + 1.0)
        # Reverse graph: an edge u -> v of the STN becomes v -> u with the cost of entering v.
        graph = csr_matrix((w, (dst, src)), shape=(n, n))
        cost = dijkstra(graph, directed=True, indices=np.nonzero(goals)[0], min_only=True)
        edge_w = np.where(P >= 0, np.where(in_view[np.maximum(P, 0)], 1.0, M + 1.0), np.inf)
        total = edge_w + np.where(P >= 0, cost[np.maximum(P, 0)], np.inf)
        nxt = np.where(np.isfinite(total.min(axis=1)), P[np.arange(n), total.argmin(axis=1)], -1)
        nxt[goals] = -1
        self._optimal_next[target] = (cost, nxt)
        return cost, nxt

    def optimal(self, start: int, target: int) -> list[int]:
        cost, nxt = self.optimal_tables(target)
        if not np.isfinite(cost[start]):
            raise StrategyFailed("no reachable goal")
        path = [start]
        while nxt[path[-1]] >= 0:
            path.append(int(nxt[path[-1]]))
        return path


STRATEGIES = ("paper", "astar", "heuristic", "optimal")


def path_cost(tasks: SceneTasks, target: int, path: list[int]) -> tuple[int, int]:
    """(states without the target in view, steps): the order in which strategies are compared."""
    in_view = tasks.targets[target].in_view
    return int((~in_view[path]).sum()), len(path) - 1
