"""Algorithm 1 as a wrapper around any agent of the evaluation harness.

Memory search starts only from a state the CMG remembers for this target (Section III-E), and only
when the memory still agrees with what the robot sees: IoU(current box, remembered box) > u_th
(eq. 7). Our reading of "if Ts cannot be obtained due to incompleteness of the CMG":

1. **plan** — A* on the CMG from the current node to a remembered end state of the target, through
   nodes remembered for it and never along a move that collided; followed step by step, and dropped
   as soon as a step lands on another node than planned, the box there disagrees with the memory
   (IoU <= u_th) or the planned move is not possible from here (the feasible-action mask of the
   observation). Once the world has contradicted a plan, the rest of the task plans no more: a stale
   memory (objects moved, odometry drifted) must not be followed to its end.
2. **memory** — else the action remembered at this node, when the box agrees (IoU > u_th), the move
   is possible from here and it never collided here: a single step on local evidence.
3. **policy** — else the wrapped policy decides (fed the GFE when it takes the CMG feature).

Each decision records its branch (`last_branch`); the harness reports each branch's share.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aod_lerobot.avdb.scene import DONE
from aod_lerobot.avdb.state import FEASIBLE
from aod_lerobot.cmg.features import GFEConfig
from aod_lerobot.cmg.graph import ContextualizedMemoryGraph, iou
from aod_lerobot.cmg.memory import CMGConfig, LongTermMemory

BRANCHES: tuple[str, ...] = ("plan", "memory", "policy")


class CMGAgent:
    def __init__(
        self, inner: object, *, u_th: float = 0.5, config: CMGConfig | None = None, use_memory: bool = True, memory_dir: str | Path | None = None,
    ) -> None:  # fmt: skip
        self.inner = inner
        self.u_th = u_th
        self.use_memory = use_memory
        # The graph feature follows the wrapped policy's own settings (those it was trained with).
        self.memory = LongTermMemory(config or CMGConfig(gfe=getattr(inner, "gfe_config", GFEConfig())), memory_dir=memory_dir)
        self.name = f"{getattr(inner, 'name', 'policy')}+cmg"
        self.last_branch = "policy"
        if hasattr(inner, "resolution"):
            self.resolution = inner.resolution

    @property
    def cmg(self) -> ContextualizedMemoryGraph | None:
        return self.memory.cmg

    @property
    def node(self) -> int:
        return self.memory.node

    # -- harness hooks ------------------------------------------------------------------------
    def reset_scan(self, env) -> None:  # noqa: ANN001 - an AODEnv
        self.memory.reset_scan(env.scene)
        self.inner.reset_scan(env)

    def reset_task(self, env) -> None:  # noqa: ANN001
        self.memory.start_task(tuple(env.scene.poses[env.current_image]), env.target_id)
        self.plan: list[int] = []
        self.expected: int | None = None
        self.plans_trusted = True
        self.inner.reset_task(env)

    def end_task(self, env, info: dict) -> None:  # noqa: ANN001
        self.memory.end_task(info)
        if hasattr(self.inner, "end_task"):
            self.inner.end_task(env, info)

    # -- the decision -------------------------------------------------------------------------
    def act(self, obs: dict[str, np.ndarray], env) -> int:  # noqa: ANN001
        self.memory.observe(obs["pixels"], obs["agent_pos"], getattr(env, "odometry", None))
        a, branch = self._decide(obs, env)
        self.memory.record(a)
        self.last_branch = branch
        return a

    def _agrees(self) -> bool:
        mem = self.cmg.remembered(self.node, self.memory.target)
        return mem is not None and iou(self.memory.box, mem.box) > self.u_th

    def _decide(self, obs: dict[str, np.ndarray], env) -> tuple[int, str]:  # noqa: ANN001
        if self.use_memory:
            cmg, node, target = self.cmg, self.node, self.memory.target
            feasible = np.asarray(obs["agent_pos"])[FEASIBLE] > 0.5

            def possible(a: int) -> bool:
                return a == DONE or bool(feasible[a])

            agrees = self._agrees()
            if self.plan and (node != self.expected or not agrees or not possible(self.plan[0])):
                self.plan = []  # the world did not go as remembered
                self.plans_trusted = False
            if not self.plan and self.plans_trusted and agrees:
                self.plan = cmg.plan(node, target) or []
                if self.plan and not possible(self.plan[0]):
                    self.plan = []
                    self.plans_trusted = False
            if self.plan:
                a = self.plan.pop(0)
                self.expected = cmg.edges.get((node, a), node)
                return a, "plan"
            mem = cmg.remembered(node, target)
            if agrees and possible(mem.action) and (node, mem.action) not in cmg.blocked:
                return mem.action, "memory"
        if getattr(self.inner, "uses_cmg_feature", False):
            obs = {**obs, "cmg": self.memory.feature()}
        return int(self.inner.act(obs, env)), "policy"
