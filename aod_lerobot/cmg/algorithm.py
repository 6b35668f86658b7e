"""The memory's decisions: Algorithm 1 of the seed paper, and the `lifelong` memory beyond it, shared by
`aod eval`'s `CMGAgent` (the memory decides before the policy is asked) and lerobot-eval's `avdb` env
(`envs.wrappers.CMGDecisions`: the memory overrides the action the policy sent).

Algorithm 1 (`paper`). Memory search starts only from a state the CMG remembers for this target
(Section III-E), and only when the memory still agrees with what the robot sees: IoU(current box,
remembered box) > u_th (eq. 7). Our reading of "if Ts cannot be obtained due to incompleteness of
the CMG":

1. **plan** — A* on the CMG from the current node to a remembered end state of the target, through
   nodes remembered for it and never along a move that collided; followed step by step, and dropped
   as soon as a step lands on another node than planned, the box there disagrees with the memory
   (IoU <= u_th) or the planned move is not possible from here (the feasible-action mask of the
   observation). Once the world has contradicted a plan, the rest of the task plans no more: a stale
   memory (objects moved, odometry drifted) must not be followed to its end.
2. **memory** — else the action remembered at this node, when the box agrees (IoU > u_th), the move
   is possible from here and it never collided here: a single step on local evidence.
3. **policy** — else the wrapped policy decides (fed the GFE when it takes the CMG feature).

Behind a deterministic policy that reads only the current frame this cannot change an outcome: the
memory is written after successes only, and replays the policy's own choices. The `lifelong` mode
adds what the robot learns from every task (`LongTermMemory` writes it):

0. **map** — before Algorithm 1's branches, a shortest path on the robot's own map
   (`ContextualizedMemoryGraph.map_plan`): from any node where the target is in view, over every move
   the robot has made, through nodes where it last saw the target, to a remembered end state;
   followed and dropped under the same rules as a plan (the box at each node checked against the box
   last seen there).
4. **veto** — the policy's action failed here before for this target with the box looking as it does
   now (done too far, the move that lost the target, a collision, the move that closed a loop), or
   it is a move the map knows into a view where the target was last seen out of view: the
   policy's next-best possible action that did not fail, by its scores (`act_scored`) given that the
   vetoed ones are not taken (`scores_without`: a policy that decides the stop before the moves keeps the
   stop's probability, and the moves left share the vetoed ones'); a policy without scores gets the first
   possible action that did not fail. With every action vetoed, the
   policy's own.

In either mode, `task_loops` (off by default) also vetoes the moves this task already made from this node
with the box as it is now: a policy that reads only the current frame, back at a view it left, makes the
same move again and goes round the same loop until the step limit, which the failure memory vetoes only
after that task has failed. This breaks the loop in the task where it first closes, from the task's own
odometry. Behind Algorithm 1 as published it is the only veto, and it carries nothing from one task to
the next.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from aod_lerobot.avdb.scene import ACTIONS, DONE
from aod_lerobot.cmg.graph import boxes_agree, iou
from aod_lerobot.cmg.memory import LongTermMemory

BRANCHES: tuple[str, ...] = ("map", "plan", "memory", "veto", "policy")

# What the policy is asked when the memory does not decide: (its action, its scores per action or None).
PolicyDecision = Callable[[], tuple[int, np.ndarray | None]]
# The policy's scores given that some actions are not taken (`LeRobotAgent.scores_without`): how a veto ranks
# what is left. None: the scores as they are.
Rescore = Callable[[np.ndarray, set[int]], np.ndarray]


class MemoryDecisions:
    """Per task, the plan being followed and whether plans are still trusted; `decide` is one decision."""

    def __init__(
        self, memory: LongTermMemory, u_th: float = 0.5, use_memory: bool = True, *, map_plans: bool = True, task_loops: bool = False,
    ) -> None:  # fmt: skip
        """`map_plans` False: the lifelong memory's vetoes without its map plans (an ablation); `task_loops`:
        also veto a move this task already made from this node and view."""
        self.memory = memory
        self.u_th = u_th
        self.use_memory = use_memory
        self.map_plans = map_plans
        self.task_loops = task_loops
        self.start_plans()

    @property
    def lifelong(self) -> bool:
        return self.memory.config.mode == "lifelong"

    def start_plans(self) -> None:
        self.plan: list[int] = []
        self.plan_kind = "plan"
        self.expected: int | None = None
        self.plans_trusted = True

    def _agrees(self) -> bool:
        mem = self.memory.cmg.remembered(self.memory.node, self.memory.target)
        return mem is not None and iou(self.memory.box, mem.box) > self.u_th

    def _seen_agrees(self) -> bool:
        """The box agrees with the one last seen at this node (a node not seen before cannot disagree)."""
        seen = self.memory.cmg.seen.get(self.memory.node, {})
        return self.memory.target not in seen or boxes_agree(self.memory.box, seen[self.memory.target], self.u_th)

    def decide(self, feasible_mask: np.ndarray, policy: PolicyDecision, rescore: Rescore | None = None) -> tuple[int, str]:
        """The action at the current node (the memory has observed this decision's view) and its branch;
        `rescore` conditions the policy's scores on the vetoed actions before a veto ranks the rest."""
        if not self.use_memory:
            return int(policy()[0]), "policy"
        cmg, node, target, box = self.memory.cmg, self.memory.node, self.memory.target, self.memory.box
        feasible = np.asarray(feasible_mask) > 0.5

        def possible(a: int) -> bool:
            return a == DONE or bool(feasible[a])

        agrees = self._agrees()
        if self.plan:
            follows = self._seen_agrees() if self.plan_kind == "map" else agrees
            if node != self.expected or not follows or not possible(self.plan[0]):
                self.plan = []  # the world did not go as remembered
                self.plans_trusted = False
        if not self.plan and self.plans_trusted:
            if self.lifelong and self.map_plans and box is not None and self._seen_agrees():
                self.plan, self.plan_kind = cmg.map_plan(node, target) or [], "map"
            if not self.plan and agrees:
                self.plan, self.plan_kind = cmg.plan(node, target) or [], "plan"
            if self.plan and not possible(self.plan[0]):
                self.plan = []
                self.plans_trusted = False
        if self.plan:
            a = self.plan.pop(0)
            self.expected = cmg.edges.get((node, a), node)
            return a, self.plan_kind
        vetoed = (cmg.vetoed(node, target, box, self.u_th) | {a for a in range(len(ACTIONS)) if (node, a) in cmg.blocked}) if self.lifelong else set()
        if self.task_loops:
            vetoed |= {a for n, b, a in self.memory.steps if n == node and a != DONE and boxes_agree(b, box, self.u_th)}
        mem = cmg.remembered(node, target)
        if agrees and possible(mem.action) and (node, mem.action) not in cmg.blocked and mem.action not in vetoed:
            return mem.action, "memory"
        action, scores = policy()
        action = int(action)
        if action not in vetoed:
            return action, "policy"
        if scores is not None:
            scores = np.asarray(scores, dtype=np.float64)
            if rescore is not None:
                scores = rescore(scores, vetoed)
        order = np.argsort(-scores, kind="stable") if scores is not None else range(len(ACTIONS))
        for a in order:
            if int(a) not in vetoed and possible(int(a)):
                return int(a), "veto"
        return action, "policy"
