"""Targets, goals and tasks of a scan: the one task definition shared by expert data and environment.

- A target is **in view** in an image when that image has a box for it.
- Its **distance** there is the median of the valid (non-zero) depth pixels inside the box.
- Its **goal set** is every image where it is in view at a distance of at most `goal_distance`.
- A **task** is (scan, start image, target) with the target in view at the start, the start not
  already a goal, and some goal reachable from the start in the STN.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from aod_lerobot.avdb.scene import Scene
from aod_lerobot.errors import UnknownNameError

DEFAULT_GOAL_DISTANCE = 1.0


@dataclass(frozen=True)
class Task:
    scene: str
    start: str
    target: str
    target_id: int


@dataclass
class TargetInfo:
    instance_id: int
    name: str
    in_view: np.ndarray  # (N,) bool
    distance: np.ndarray  # (N,) metres, nan where not in view or no valid depth
    box_area: np.ndarray  # (N,) pixels, 0 where not in view

    def goals(self, goal_distance: float) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            return self.in_view & (self.distance <= goal_distance)


def box_distance(depth_mm: np.ndarray, box: tuple[float, float, float, float]) -> float:
    x1, y1, x2, y2 = (int(round(v)) for v in box)
    patch = depth_mm[max(0, y1) : max(y1 + 1, y2), max(0, x1) : max(x1 + 1, x2)]
    valid = patch[patch > 0]
    return float(np.median(valid)) / 1000.0 if valid.size else float("nan")


class SceneTasks:
    """Per-target visibility, distances, goal sets and reachability of one scan, computed once."""

    def __init__(self, scene: Scene, goal_distance: float = DEFAULT_GOAL_DISTANCE) -> None:
        self.scene = scene
        self.goal_distance = goal_distance
        self._hops: dict[tuple[int, bool], np.ndarray] = {}

    @cached_property
    def targets(self) -> dict[int, TargetInfo]:
        s = self.scene
        n = len(s)
        ids = sorted({b.instance_id for bs in s.boxes for b in bs})
        info = {iid: TargetInfo(iid, s.id_to_name.get(iid, str(iid)), np.zeros(n, bool), np.full(n, np.nan), np.zeros(n)) for iid in ids}
        for i, bs in enumerate(s.boxes):
            if not bs:
                continue
            depth = s.depth(s.image_names[i])
            for b in bs:
                t = info[b.instance_id]
                t.in_view[i] = True
                t.distance[i] = box_distance(depth, (b.x1, b.y1, b.x2, b.y2))
                t.box_area[i] = b.width * b.height
        return info

    def target(self, name_or_id: str | int) -> TargetInfo:
        if isinstance(name_or_id, str):
            for t in self.targets.values():
                if t.name == name_or_id:
                    return t
            valid = sorted(t.name for t in self.targets.values())
            raise UnknownNameError(f"{self.scene.name}: no target named {name_or_id!r}; valid targets: {', '.join(valid)}")
        return self.targets[name_or_id]

    @cached_property
    def _reverse(self) -> list[list[int]]:
        rev: list[list[int]] = [[] for _ in range(len(self.scene))]
        for i, row in enumerate(self.scene.pointers.tolist()):
            for j in row:
                if j >= 0:
                    rev[j].append(i)
        return rev

    def goals(self, target: str | int) -> np.ndarray:
        return self.target(target).goals(self.goal_distance)

    def hops_to_goal(self, target: str | int, *, keep_in_view: bool = False) -> np.ndarray:
        """(N,) fewest moves from each image to the goal set, -1 where no goal is reachable.

        With `keep_in_view`, only paths whose every state has the target in view count: the tasks
        an environment with the strict view rule can be solved on at all.
        """
        t = self.target(target)
        key = (t.instance_id, keep_in_view)
        if key in self._hops:  # candidates, tasks and the env all ask for the same table
            return self._hops[key]
        goals = t.goals(self.goal_distance)
        in_view = t.in_view
        hops = np.full(len(self.scene), -1, dtype=np.int64)
        queue = deque(np.nonzero(goals)[0].tolist())
        hops[goals] = 0
        rev = self._reverse
        while queue:
            v = queue.popleft()
            for u in rev[v]:
                if hops[u] < 0 and (in_view[u] or not keep_in_view):
                    hops[u] = hops[v] + 1
                    queue.append(u)
        self._hops[key] = hops
        return hops

    def candidates(self, target: str | int) -> dict[str, np.ndarray]:
        """Starts where the target is in view, split into tasks and the reasons others are not tasks."""
        t = self.target(target)
        goals = t.goals(self.goal_distance)
        hops = self.hops_to_goal(t.instance_id)
        return {
            "task": t.in_view & ~goals & (hops > 0),
            "start_is_goal": t.in_view & goals,
            "no_reachable_goal": t.in_view & ~goals & (hops < 0),
        }

    def tasks(self, target: str | int | None = None, *, keep_in_view: bool = False) -> list[Task]:
        """Every task (of one target, or of all); `keep_in_view` keeps those some path can finish
        without ever losing the target."""
        ids = [self.target(target).instance_id] if target is not None else list(self.targets)
        out = []
        for iid in ids:
            name = self.targets[iid].name
            ok = self.candidates(iid)["task"]
            if keep_in_view:
                ok = ok & (self.hops_to_goal(iid, keep_in_view=True) > 0)
            for i in np.nonzero(ok)[0]:
                out.append(Task(self.scene.name, self.scene.image_names[i], name, iid))
        return out
