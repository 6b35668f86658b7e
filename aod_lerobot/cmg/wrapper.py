"""Algorithm 1 as a wrapper around any agent of the evaluation harness.

At each step: (1) if A* on the CMG finds a path from the current node to a remembered end state of
this target, follow it (re-checking each step lands on the planned node) and end with `done`;
(2) else, if the current node remembers this target and IoU(current box, remembered box) > u_th,
take the remembered action; (3) else ask the wrapped policy. The robot is localised at the start of
each task (the scan's pose of the start image) and follows eq. (6) within it. Memory is written only
when a task succeeds; the CMG lives across the tasks of one scan and is reset for a new scan.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aod_lerobot.cmg.features import graph_feature
from aod_lerobot.cmg.graph import ContextualizedMemoryGraph, iou
from aod_lerobot.cmg.tracker import TaskTracker


def box_of(agent_pos: np.ndarray) -> tuple[float, float, float, float] | None:
    """The normalised target box of an observation's state, None when the target is not in view."""
    box = tuple(float(v) for v in agent_pos[:4])
    return None if box[2] <= box[0] or box[3] <= box[1] else box


class CMGAgent:
    def __init__(self, inner: object, *, u_th: float = 0.5, n_step: int = 3, use_memory: bool = True, memory_dir: str | Path | None = None) -> None:
        self.inner = inner
        self.u_th = u_th
        self.n_step = n_step
        self.use_memory = use_memory
        self.memory_dir = Path(memory_dir) if memory_dir else None
        self.name = f"{getattr(inner, 'name', 'policy')}+cmg"
        self.cmg: ContextualizedMemoryGraph | None = None
        self.last_branch = "policy"

    # -- harness hooks ------------------------------------------------------------------------
    def reset_scan(self, env) -> None:  # noqa: ANN001 - an AODEnv
        s = env.scene
        path = self._memory_path(s.name)
        if path is not None and path.is_file():
            self.cmg = ContextualizedMemoryGraph.load(path, scene=s.name)
        else:
            self.cmg = ContextualizedMemoryGraph(s.translation_step, s.rotation_step, s.name)
        self.inner.reset_scan(env)

    def reset_task(self, env) -> None:  # noqa: ANN001
        self.tracker = TaskTracker(self.cmg, tuple(env.scene.poses[env.current_image]))
        self.target = env.target_id
        self.steps: list[tuple[int, tuple | None, int]] = []
        self.plan: list[int] = []
        self.expected: int | None = None
        self.inner.reset_task(env)

    def end_task(self, env, info: dict) -> None:  # noqa: ANN001
        if info.get("is_success"):
            self.cmg.commit(self.target, self.steps)
            if self.memory_dir is not None:
                self.cmg.save(self._memory_path(self.cmg.scene))
        if hasattr(self.inner, "end_task"):
            self.inner.end_task(env, info)

    # -- the decision -------------------------------------------------------------------------
    @property
    def node(self) -> int | None:
        return self.tracker.node

    def act(self, obs: dict[str, np.ndarray], env) -> int:  # noqa: ANN001
        node = self.tracker.observe(obs["pixels"])
        box = box_of(obs["agent_pos"])
        a, branch = self._decide(obs, env, box)
        self.steps.append((node, box, a))
        self.tracker.acted(a)
        self.last_branch = branch
        return a

    def _decide(self, obs: dict[str, np.ndarray], env, box: tuple | None) -> tuple[int, str]:  # noqa: ANN001
        if self.use_memory:
            if self.plan and self.expected is not None and self.node != self.expected:
                self.plan = []  # the world did not go as remembered: stop following the plan
            if not self.plan:
                self.plan = self.cmg.plan(self.node, self.target) or []
            if self.plan:
                a = self.plan.pop(0)
                self.expected = self.cmg.edges.get((self.node, a))
                return a, "plan"
            mem = self.cmg.remembered(self.node, self.target)
            if mem is not None and iou(box, mem.box) > self.u_th:
                return mem.action, "memory"
        if getattr(self.inner, "uses_cmg_feature", False):
            obs = {**obs, "cmg": graph_feature(self.cmg, self.node, self.cmg.t, self.n_step)}
        return int(self.inner.act(obs, env)), "policy"

    def _memory_path(self, scene: str) -> Path | None:
        return None if self.memory_dir is None else self.memory_dir / f"{scene}.cmg.json"
