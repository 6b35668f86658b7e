"""The rewards of the deep-RL baselines of Table III: gymnasium wrappers over `AODEnv`, and the same
rewards on the tensors of the batched env (`TensorReward`, equal transition by transition).

Both add the same terminal terms to a dense term, the change of a potential Phi of the observation:

    r_t = dense_t + success_bonus        if the step is a correct `done`
                  - wrong_done_penalty   if it is a `done` that fails (too far, target not in view)
                  - collision_penalty    if the move collides
                  - lost_penalty         if the target leaves the view

    dense_t = discount * Phi(o_{t+1}) - Phi(o_t)

- **Box reward** (Liu et al. [9]; DQN, D3QN): with `s = sqrt(box area / image area)` (the box's size,
  which grows as the robot approaches) and `c = |box centre - image centre| / (image width / 2)`,
  `Phi = size_weight * s - centre_weight * c`.
- **Classification reward** ([6], [10]; the "-C" variants and REINFORCE): with `p` an instance
  classifier's confidence that the target is in view (its probability of the target's class on the crop
  of the target's box; 0 when there is no box), `Phi = confidence_weight * p`.

`discount` 1 is the plain difference as [9], [6] write it. Under a learner that discounts by gamma < 1
that form is not policy-invariant: `Phi(o') - Phi(o) = [gamma Phi(o') - Phi(o)] + (1 - gamma) Phi(o')`,
a bonus of `(1 - gamma) Phi` for every step spent where Phi is high, worth `Phi` over an endless
episode: for the classification reward ~1 wherever the target is in view, for the box reward 1.5-2.5 by
the target, as much as the success bonus or more. The learner's best move is then to keep the target in
view and never say `done` (the deep-RL rows' `max_steps` failures: BENCHMARKS.md, "The deep-RL rows'
dense reward"). `discount = gamma`, the learner's own, is potential-based shaping (Ng, Harada & Russell,
1999): every trajectory's shaped return is its sparse return plus `gamma^T Phi(o_T) - Phi(o_0)`, so
hovering earns nothing. The step that ends an episode keeps its observation's Phi, so the shaping still
pays `gamma^T Phi(o_T)` for ending where Phi is high (the target large, or confidently seen). Setting Phi
to 0 there would leave the sparse reward's best policy exactly, but it makes every ending cost Phi, a
success included, and the learners then avoid ending (measured in BENCHMARKS.md: far worse).
The Q-learners default to their gamma; REINFORCE to 1 (`rl.configs.ReinforceRewardConfig` says why).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from aod_lerobot.avdb.scene import DONE
from aod_lerobot.avdb.state import BOX
from aod_lerobot.errors import AODInputError
from aod_lerobot.ranges import NON_NEGATIVE, UNIT, optional, ranged


@dataclass
class RewardConfig:
    kind: str = "box"  # box | classification
    # The dense term's discount (see the module's docstring): None, the learner's gamma (set by the run,
    # `rl/rewards.run_reward`); 1.0, the plain difference of [9], [6].
    discount: float | None = ranged(None, optional(UNIT))
    size_weight: float = ranged(5.0, NON_NEGATIVE)
    centre_weight: float = ranged(1.0, NON_NEGATIVE)
    confidence_weight: float = ranged(1.0, NON_NEGATIVE)
    success_bonus: float = ranged(1.0, NON_NEGATIVE)
    wrong_done_penalty: float = ranged(1.0, NON_NEGATIVE)
    collision_penalty: float = ranged(1.0, NON_NEGATIVE)
    lost_penalty: float = ranged(1.0, NON_NEGATIVE)
    classifier_path: str | None = None  # the "-C" rewards' instance classifier (aod train classifier)


def box_size_and_offset(agent_pos: np.ndarray) -> tuple[float, float]:
    """(sqrt of the box's share of the image, centre offset / half width); (0, 1) without a box."""
    x1, y1, x2, y2 = (float(v) for v in agent_pos[BOX])
    if x2 <= x1 or y2 <= y1:
        return 0.0, 1.0
    return math.sqrt((x2 - x1) * (y2 - y1)), abs((x1 + x2) / 2 - 0.5) / 0.5


def discount_of(cfg: RewardConfig) -> float:
    if cfg.discount is None:
        raise AODInputError("reward: discount is unset; a run sets it to its learner's gamma (rl.rewards.run_reward), or give --reward.discount")
    return cfg.discount


class _TerminalTerms(gym.Wrapper):
    """The terminal terms shared by every reward; subclasses give the dense term."""

    def __init__(self, env: gym.Env, cfg: RewardConfig) -> None:
        super().__init__(env)
        self.cfg, self.discount = cfg, discount_of(cfg)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._before = self.measure(obs)
        return obs, info

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        obs, _, terminated, truncated, info = self.env.step(action)
        a = int(np.asarray(action).reshape(-1)[0])
        after = self.measure(obs)
        reward = self.dense(self._before, after)
        self._before = after
        c = self.cfg
        if a == DONE:
            reward += c.success_bonus if info["is_success"] else -c.wrong_done_penalty
        elif info["failure"] == "collision":
            reward -= c.collision_penalty
        elif info["failure"] == "target_lost":
            reward -= c.lost_penalty
        return obs, float(reward), terminated, truncated, info

    def measure(self, obs: dict) -> object:
        raise NotImplementedError

    def potential(self, m: object) -> float:
        raise NotImplementedError

    def dense(self, before: object, after: object) -> float:
        return self.discount * self.potential(after) - self.potential(before)


class BoxReward(_TerminalTerms):
    """Liu et al.'s box reward: the box grows and its centre approaches the image centre."""

    def measure(self, obs: dict) -> tuple[float, float]:
        return box_size_and_offset(obs["agent_pos"])

    def potential(self, m: tuple[float, float]) -> float:
        return self.cfg.size_weight * m[0] - self.cfg.centre_weight * m[1]


class ClassificationReward(_TerminalTerms):
    """The change of an instance classifier's confidence that the target is in view."""

    def __init__(self, env: gym.Env, cfg: RewardConfig, classifier: object) -> None:
        super().__init__(env, cfg)
        self.classifier = classifier
        self._tables: dict[str, np.ndarray] = {}

    def measure(self, obs: dict) -> float:
        base = self.env.unwrapped
        scene = base.scene
        if scene.name not in self._tables:  # every (image, instance) confidence of the scan, once
            self._tables[scene.name] = self.classifier.confidence_table(scene)
        return float(self._tables[scene.name][base.current_image, base.target_id])

    def potential(self, m: float) -> float:
        return self.cfg.confidence_weight * m


class TensorReward:
    """The wrappers' rewards for `BatchedAODEnv(reward=TensorReward(cfg))`: the measure of every
    (target, image) pair (box size and centre offset, or the classifier's confidence) is computed once
    from the env's tables, then each step is the same float64 arithmetic as the wrappers'."""

    def __init__(self, cfg: RewardConfig) -> None:
        if cfg.kind not in ("box", "classification"):
            raise AODInputError(f"unknown reward kind {cfg.kind!r}; choose box or classification")
        self.cfg, self.discount = cfg, discount_of(cfg)

    def bind(self, env: object) -> None:
        self.env = env
        if self.cfg.kind == "box":
            box = env.state[:, BOX].to(torch.float64)
            x1, y1, x2, y2 = box.unbind(-1)
            valid = (x2 > x1) & (y2 > y1)
            size = torch.where(valid, ((x2 - x1) * (y2 - y1)).clamp(min=0).sqrt(), 0.0)
            offset = torch.where(valid, ((x1 + x2) / 2 - 0.5).abs() / 0.5, 1.0)
            self.measure = torch.stack([size, offset], dim=-1)
        else:
            missing = [t.name for t in env.tables if t.confidence is None]
            if missing:
                raise AODInputError(f"the classification reward needs the classifier's confidence table of scan(s) {', '.join(missing)}")
            self.measure = torch.cat([torch.as_tensor(t.confidence.reshape(-1), dtype=torch.float32) for t in env.tables]).to(torch.float64)[:, None]
        self._before = torch.zeros(env.num_envs, self.measure.shape[1], dtype=torch.float64)

    def reset(self, envs: torch.Tensor) -> None:
        self._before[envs] = self.measure[self.env.pair(env=envs)]

    def potential(self, m: torch.Tensor) -> torch.Tensor:
        c = self.cfg
        return c.size_weight * m[:, 0] - c.centre_weight * m[:, 1] if c.kind == "box" else c.confidence_weight * m[:, 0]

    def step(self, action: torch.Tensor, success: torch.Tensor, collision: torch.Tensor, lost: torch.Tensor, pair_after: torch.Tensor) -> torch.Tensor:
        c = self.cfg
        after = self.measure[pair_after]
        before, self._before = self._before, after
        reward = self.discount * self.potential(after) - self.potential(before)
        is_done = action == DONE
        terminal = torch.where(is_done, torch.where(success, c.success_bonus, -c.wrong_done_penalty), 0.0)
        terminal = torch.where(~is_done & collision, -c.collision_penalty, terminal)
        terminal = torch.where(~is_done & lost, -c.lost_penalty, terminal)
        return (reward + terminal.to(torch.float64)).to(torch.float32)


def reward_wrapper(cfg: RewardConfig, classifier: object | None = None):  # noqa: ANN201 - a picklable env -> env function
    """The wrapper `cfg.kind` names, as a function of the env (for the env factory)."""
    from functools import partial

    if cfg.kind == "box":
        return partial(BoxReward, cfg=cfg)
    if cfg.kind == "classification":
        if classifier is None:
            raise AODInputError("the classification reward needs an instance classifier (--reward.classifier_path, or aod train classifier)")
        return partial(ClassificationReward, cfg=cfg, classifier=classifier)
    raise AODInputError(f"unknown reward kind {cfg.kind!r}; choose box or classification")
