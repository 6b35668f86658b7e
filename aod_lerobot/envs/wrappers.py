"""Gymnasium wrappers over `AODEnv`.

`CMGObservation` adds the CMG's graph feature (`obs["cmg"]`, eqs. 2-3) maintained by the robot's
long-term memory over the episodes: one CMG per scan, living across the episodes in that scan, the
memory of actions written when an episode succeeds. It is the same `LongTermMemory` that evaluation's
`CMGAgent` uses, so a policy that takes the feature sees it built the same way in training rollouts,
in the exported dataset and at evaluation.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from aod_lerobot.cmg.features import GFE_DIM
from aod_lerobot.cmg.memory import CMGConfig, LongTermMemory


class CMGObservation(gym.Wrapper):
    def __init__(self, env: gym.Env, config: CMGConfig | None = None, *, sequence_length: int | None = None) -> None:
        """`sequence_length`: start each scan's memory afresh after that many episodes in it (the
        long-term evaluation's tasks per scan); None keeps it for the wrapper's whole life."""
        super().__init__(env)
        self.memory = LongTermMemory(config)
        self.sequence_length = sequence_length
        self.observation_space = spaces.Dict({**env.observation_space.spaces, "cmg": spaces.Box(0.0, np.inf, (GFE_DIM,), dtype=np.float32)})
        self._feature = np.zeros(GFE_DIM, dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        base = self.env.unwrapped
        cmg = self.memory.graphs.get(base.scene.name)
        fresh = cmg is None or (self.sequence_length is not None and cmg.tasks >= self.sequence_length)
        self.memory.reset_scan(base.scene, keep=not fresh)
        self.memory.start_task(tuple(base.scene.poses[base.current_image]), base.target_id)
        self.memory.observe(obs["pixels"], obs["agent_pos"])
        return self._with_feature(obs), info

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        self.memory.record(int(np.asarray(action).reshape(-1)[0]))
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            self.memory.end_task(info)
            return {**obs, "cmg": self._feature.copy()}, reward, terminated, truncated, info
        self.memory.observe(obs["pixels"], obs["agent_pos"], info["odometry"])
        return self._with_feature(obs), reward, terminated, truncated, info

    def _with_feature(self, obs: dict) -> dict:
        self._feature = self.memory.feature()
        return {**obs, "cmg": self._feature.copy()}
