"""The CMG's graph feature as an observation of the training envs.

`CMGObservation` (a gymnasium wrapper over `AODEnv`) and `BatchedCMG` (beside the tensors of
`BatchedAODEnv`, one robot's memory per env) add `cmg` / `observation.cmg`, the GFE (eqs. 2-3),
maintained by the robot's long-term memory over the episodes: one CMG per scan, living across the
episodes in that scan, the memory of actions written when an episode succeeds. It is the same
`LongTermMemory` that evaluation's `CMGAgent` uses, so a policy that takes the feature sees it built
the same way in training rollouts, in the exported dataset and at evaluation.

With a `mode` (lerobot-eval's `--env.cmg_mode=paper|lifelong`), `CMGObservation` also lets the memory
decide as `aod eval --cmg` does (`cmg.algorithm`): the action the policy sent is replaced by the
memory's where a plan, a remembered action or a veto applies (the veto without the policy's scores:
the first possible action that did not fail here); `info["cmg_branch"]` says which branch acted and
`info["cmg_action"]` what it did.
The policy still saw the observation (its recurrent state steps as usual) and lerobot-eval records the
action it sent.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from torchrl.data import Unbounded

from aod_lerobot.avdb.scene import Scene
from aod_lerobot.avdb.state import FEASIBLE
from aod_lerobot.cmg.algorithm import MemoryDecisions
from aod_lerobot.cmg.features import GFE_DIM
from aod_lerobot.cmg.memory import CMGConfig, LongTermMemory
from aod_lerobot.envs.batched import FAILURES
from aod_lerobot.errors import AODInputError


def start_episode(memory: LongTermMemory, scene: Scene, image: int, target: int, agent_pos: np.ndarray, sequence_length: int | None, *,
                  pixels: np.ndarray | None = None, view: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """A new episode of `memory`'s robot at `image` of `scene`: its scan's CMG goes on (afresh after
    `sequence_length` episodes there), the robot is localised at the start; returns the feature."""
    cmg = memory.graphs.get(scene.name)
    fresh = cmg is None or (sequence_length is not None and cmg.tasks >= sequence_length)
    memory.reset_scan(scene, keep=not fresh)
    memory.start_task(tuple(scene.poses[image]), target)
    memory.observe(pixels, agent_pos, view=view)
    return memory.feature()


class CMGObservation(gym.Wrapper):
    def __init__(
        self, env: gym.Env, config: CMGConfig | None = None, *, sequence_length: int | None = None, decide: bool = False, u_th: float = 0.5,
        task_loops: bool = False,
    ) -> None:  # fmt: skip
        """`sequence_length`: start each scan's memory afresh after that many episodes in it (the
        long-term evaluation's tasks per scan); None keeps it for the wrapper's whole life. `decide`:
        the memory takes its decisions (in `config.mode`, at IoU threshold `u_th`) over the policy's;
        `task_loops`: with them, the in-task loop vetoes (`cmg.algorithm`)."""
        super().__init__(env)
        if task_loops and not decide:
            raise AODInputError("CMGObservation: task_loops is a veto of the memory's decisions: pass decide=True too")
        self.memory = LongTermMemory(config)
        self.decisions = MemoryDecisions(self.memory, u_th, task_loops=task_loops) if decide else None
        self.sequence_length = sequence_length
        self.observation_space = spaces.Dict({**env.observation_space.spaces, "cmg": spaces.Box(0.0, np.inf, (GFE_DIM,), dtype=np.float32)})
        self._feature = np.zeros(GFE_DIM, dtype=np.float32)
        self._feasible = np.ones(FEASIBLE.stop - FEASIBLE.start, dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        base = self.env.unwrapped
        self._feature = start_episode(self.memory, base.scene, base.current_image, base.target_id, obs["agent_pos"], self.sequence_length,
                                      pixels=obs["pixels"])  # fmt: skip
        self._feasible = np.asarray(obs["agent_pos"])[FEASIBLE]
        if self.decisions is not None:
            self.decisions.start_plans()
        return {**obs, "cmg": self._feature.copy()}, info

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        a = int(np.asarray(action).reshape(-1)[0])
        branch = "policy"
        if self.decisions is not None:
            sent = a
            a, branch = self.decisions.decide(self._feasible, lambda: (sent, None))
            action = np.asarray(a, dtype=np.asarray(action).dtype).reshape(np.shape(action))
        self.memory.record(a)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._feasible = np.asarray(obs["agent_pos"])[FEASIBLE]
        if self.decisions is not None:
            info = {**info, "cmg_branch": branch, "cmg_action": a}
        if terminated or truncated:
            self.memory.end_task(info, obs["pixels"], obs["agent_pos"])
            return {**obs, "cmg": self._feature.copy()}, reward, terminated, truncated, info
        self.memory.observe(obs["pixels"], obs["agent_pos"], info["odometry"])
        self._feature = self.memory.feature()
        return {**obs, "cmg": self._feature.copy()}, reward, terminated, truncated, info


def make_cmg_env(
    *, gfe_n_step: int = 3, gfe_time_unit: str = "task", gfe_tau: float = 50.0, cmg_mode: str | None = None, u_th: float = 0.5,
    task_loops: bool = False, **kwargs: Any,
) -> gym.Env:  # fmt: skip
    """`AODEnv(**kwargs)` with the CMG feature as `environment_state` (the `aod_lerobot/AOD-CMG-v0` id,
    which lerobot-eval builds through the avdb env type): one CMG per scan across the episodes, the
    memory written on success, the feature computed with the policy's GFE settings; with `cmg_mode`
    (paper, lifelong) the memory also decides, as `aod eval --cmg --cmg-mode` does (`task_loops`: and
    `--cmg-task-loops`)."""
    from aod_lerobot.cmg.features import GFEConfig
    from aod_lerobot.envs.aod_env import AODEnv

    config = CMGConfig(gfe=GFEConfig(gfe_n_step, gfe_time_unit, gfe_tau), mode=cmg_mode or "paper")
    env = CMGObservation(AODEnv(**kwargs), config, decide=cmg_mode is not None, u_th=u_th, task_loops=task_loops)
    return EnvironmentState(env)


class EnvironmentState(gym.ObservationWrapper):
    """`cmg` renamed `environment_state`, the one extra key lerobot's `preprocess_observation` passes on."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        spaces_ = dict(env.observation_space.spaces)
        spaces_["environment_state"] = spaces_.pop("cmg")
        self.observation_space = spaces.Dict(spaces_)

    def observation(self, observation: dict) -> dict:
        out = dict(observation)
        out["environment_state"] = out.pop("cmg")
        return out


class BatchedCMG:
    """`observation.cmg` for `BatchedAODEnv(cmg=BatchedCMG(...))`: env i is one robot with its own
    `LongTermMemory` (one CMG per scan it works in), updated in-process from the env's tensors — the
    image's stored view (`ScanTables.cmg_views`), the state row and the move's odometry — exactly as
    `CMGObservation` updates it from a gym env's observation and info."""

    def __init__(self, config: CMGConfig | None = None, *, sequence_length: int | None = None) -> None:
        self.config = config or CMGConfig()
        self.sequence_length = sequence_length
        self.env = None

    def bind(self, env: object) -> None:
        missing = [t.name for t in env.tables if t.cmg_views is None]
        if missing:
            raise AODInputError(f"the CMG feature needs each scan's per-image views (cmg_views): none for {', '.join(missing)}")
        self.env = env
        self.views = np.concatenate([t.cmg_views for t in env.tables])
        self.memories = [LongTermMemory(self.config) for _ in range(env.num_envs)]
        self.features = np.zeros((env.num_envs, GFE_DIM), dtype=np.float32)

    def state_dict(self) -> dict:
        """Every robot's memory (its CMG per scan), so that a resumed training run goes on from the same graphs."""
        return {"memories": [m.state_dict() for m in self.memories]}

    def load_state_dict(self, state: dict) -> None:
        if len(state["memories"]) != len(self.memories):
            raise AODInputError(f"the saved CMGs are of {len(state['memories'])} envs, this env has {len(self.memories)}")
        for memory, saved in zip(self.memories, state["memories"], strict=True):
            memory.load_state_dict(saved)

    def spec(self, batch: tuple[int, ...]) -> Unbounded:
        return Unbounded(shape=(*batch, GFE_DIM), dtype=torch.float32)

    def _feature_tensor(self) -> torch.Tensor:
        return torch.from_numpy(self.features.copy())

    def reset(self, envs: torch.Tensor) -> torch.Tensor:
        env = self.env
        state, image, target = env.state[env.pair()].numpy(), env._image.tolist(), env.target_id.tolist()
        for e in envs.tolist():
            s = int(env.scan_of_image[image[e]])
            local = image[e] - int(env.image_offset[s])
            self.features[e] = start_episode(self.memories[e], env.tables[s].scene, local, target[e], state[e], self.sequence_length,
                                             view=self.views[image[e]])  # fmt: skip
        return self._feature_tensor()

    def record(self, action: torch.Tensor) -> None:
        for memory, a in zip(self.memories, action.tolist(), strict=True):
            memory.record(a)

    def step(self, done: torch.Tensor, success: torch.Tensor, failure: torch.Tensor, odometry: torch.Tensor) -> torch.Tensor:
        env = self.env
        state, image = env.state[env.pair()].numpy(), env._image.tolist()
        odo = odometry.numpy()
        for e, (d, ok, f) in enumerate(zip(done.tolist(), success.tolist(), failure.tolist(), strict=True)):
            memory = self.memories[e]
            if d:  # the feature of the last frame stays (as CMGObservation's)
                memory.end_task({"failure": FAILURES[f], "is_success": ok})
                continue
            memory.observe(None, state[e], odo[e], view=self.views[image[e]])
            self.features[e] = memory.feature()
        return self._feature_tensor()
