"""The CMG as a wrapper around any agent of the evaluation harness (`aod eval --cmg`): the memory
decides first (`cmg.algorithm`: Algorithm 1, and in the `lifelong` mode the map plan and the vetoes),
the wrapped policy where it does not. Each decision records its branch (`last_branch`); the harness
reports each branch's share."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from aod_lerobot.avdb.state import FEASIBLE
from aod_lerobot.cmg.algorithm import BRANCHES, MemoryDecisions
from aod_lerobot.cmg.features import GFEConfig
from aod_lerobot.cmg.graph import ContextualizedMemoryGraph
from aod_lerobot.cmg.memory import CMGConfig, CMGMode, LongTermMemory

__all__ = ["BRANCHES", "CMGAgent"]


class CMGAgent(MemoryDecisions):
    def __init__(
        self, inner: object, *, u_th: float = 0.5, config: CMGConfig | None = None, use_memory: bool = True, memory_dir: str | Path | None = None,
        mode: CMGMode | None = None, map_plans: bool = True, task_loops: bool = False,
    ) -> None:  # fmt: skip
        """`mode` (paper, lifelong) overrides `config`'s; `map_plans`, `task_loops`: as `MemoryDecisions`."""
        self.inner = inner
        # The graph feature follows the wrapped policy's own settings (those it was trained with).
        config = config or CMGConfig(gfe=getattr(inner, "gfe_config", GFEConfig()))
        if mode is not None:
            config = dataclasses.replace(config, mode=mode)
        super().__init__(LongTermMemory(config, memory_dir=memory_dir), u_th=u_th, use_memory=use_memory, map_plans=map_plans, task_loops=task_loops)
        self.last_branch = "policy"
        if hasattr(inner, "resolution"):
            self.resolution = inner.resolution

    @property
    def name(self) -> str:
        """The wrapped policy's name and the memory's decisions, as the results record it (e.g. bc+cmg-loops)."""
        return f"{getattr(self.inner, 'name', 'policy')}+cmg" + ("-lifelong" if self.lifelong else "") + ("-loops" if self.task_loops else "")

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
        self.start_plans()
        self.inner.reset_task(env)

    def end_task(self, env, info: dict, obs: dict[str, np.ndarray] | None = None) -> None:  # noqa: ANN001
        """After the task; `obs`: the observation it ended on."""
        self.memory.end_task(info, *((obs["pixels"], obs["agent_pos"]) if obs is not None else ()))
        if hasattr(self.inner, "end_task"):
            self.inner.end_task(env, info, obs)

    # -- the decision -------------------------------------------------------------------------
    def act(self, obs: dict[str, np.ndarray], env) -> int:  # noqa: ANN001
        self.memory.observe(obs["pixels"], obs["agent_pos"], getattr(env, "odometry", None))
        a, branch = self._decide(obs, env)
        self.memory.record(a)
        self.last_branch = branch
        return a

    def _decide(self, obs: dict[str, np.ndarray], env) -> tuple[int, str]:  # noqa: ANN001
        def policy() -> tuple[int, np.ndarray | None]:
            seen = {**obs, "cmg": self.memory.feature()} if getattr(self.inner, "uses_cmg_feature", False) else obs
            # Scores only where a veto may need the next-best action; Algorithm 1 alone asks for the action.
            if (self.lifelong or self.task_loops) and hasattr(self.inner, "act_scored"):
                return self.inner.act_scored(seen, env)
            return int(self.inner.act(seen, env)), None

        return self.decide(np.asarray(obs["agent_pos"])[FEASIBLE], policy, getattr(self.inner, "scores_without", None))
