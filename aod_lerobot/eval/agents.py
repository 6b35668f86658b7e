"""What `aod eval --policy` can run: the baselines, the expert, and any saved lerobot policy.

An agent sees the observation and the env (for the task string, and for the expert's privileged
state). `reset_scan` is called when a new scan starts, `reset_task` before each task, and an
optional `end_task(env, info)` after it (the CMG writes its memory there).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from aod_lerobot.avdb.names import scan_seed
from aod_lerobot.avdb.scene import ACTION_INDEX, DONE, MOVES
from aod_lerobot.cmg.features import GFEConfig
from aod_lerobot.envs.aod_env import AODEnv
from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.checks import policy_resolution


class Agent(Protocol):
    name: str

    def reset_scan(self, env: AODEnv) -> None: ...

    def reset_task(self, env: AODEnv) -> None: ...

    def act(self, obs: dict[str, np.ndarray], env: AODEnv) -> int: ...


class RandomAgent:
    """Uniform over the 7 actions (Table III's Random)."""

    name = "random"

    def __init__(self, seed: int = 0) -> None:
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def reset_scan(self, env: AODEnv) -> None:
        self.rng = np.random.default_rng([self.seed, scan_seed(env.scene.name)])

    def reset_task(self, env: AODEnv) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray], env: AODEnv) -> int:
        return int(self.rng.integers(len(MOVES) + 1))


class ForwardAgent:
    """Always `forward` (Table III's Forward)."""

    name = "forward"

    def reset_scan(self, env: AODEnv) -> None:
        pass

    def reset_task(self, env: AODEnv) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray], env: AODEnv) -> int:
        return ACTION_INDEX["forward"]


class ExpertAgent:
    """Replays the `optimal` expert from the env's true state (an upper bound, not a learner)."""

    name = "expert"

    def __init__(self) -> None:
        self._planner = None

    def reset_scan(self, env: AODEnv) -> None:
        from aod_lerobot.expert.strategies import ExpertPlanner

        self._planner = ExpertPlanner(env.scene_tasks)

    def reset_task(self, env: AODEnv) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray], env: AODEnv) -> int:
        from aod_lerobot.expert.trajectory import action_between

        _, nxt = self._planner.optimal_tables(env.target_id)
        v = int(nxt[env.current_image])
        return DONE if v < 0 else ACTION_INDEX[action_between(env.scene, env.current_image, v)]


class LeRobotAgent:
    """A lerobot `PreTrainedPolicy` saved with `save_pretrained` (e.g. lerobot-train's `pretrained_model/`),
    run through its own saved pre/post processors."""

    def __init__(self, path: str | Path, device: str = "cpu") -> None:
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        import aod_lerobot.policies  # noqa: F401 - registers this project's policy types

        path = Path(path)
        if not (path / "config.json").is_file():
            raise FileNotFoundError(f"{path}: not a saved lerobot policy (no config.json); pass .../pretrained_model")
        cfg = PreTrainedConfig.from_pretrained(path)
        cfg.pretrained_path = path
        cfg.device = device
        policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
        pre, post = make_pre_post_processors(cfg, pretrained_path=str(path), preprocessor_overrides={"device_processor": {"device": device}})
        self._setup(policy, pre, post, f"{cfg.type}:{path}")

    @classmethod
    def from_policy(cls, policy: object, preprocessor: object, postprocessor: object, name: str | None = None) -> LeRobotAgent:
        """An agent over a policy in memory (e.g. validation during training)."""
        agent = cls.__new__(cls)
        agent._setup(policy, preprocessor, postprocessor, name or policy.config.type)
        return agent

    def _setup(self, policy: object, pre: object, post: object, name: str) -> None:
        cfg = policy.config
        self.policy, self.pre, self.post, self.name = policy, pre, post, name
        self.policy.eval()
        self.resolution = policy_resolution(cfg)
        # BC-G and its kin take the CMG's graph feature: the CMG wrapper puts it in obs["cmg"], computed
        # with the settings the policy was trained with.
        self.uses_cmg_feature = "observation.cmg" in cfg.input_features
        self.reads_view_features = "observation.view_features" in cfg.input_features
        self.gfe_config = gfe_config_of(cfg)

    def reset_scan(self, env: AODEnv) -> None:
        self.policy.reset()

    def reset_task(self, env: AODEnv) -> None:
        self.policy.reset()

    def act(self, obs: dict[str, np.ndarray], env: AODEnv) -> int:
        import torch

        batch = self.batch(obs, env)
        with torch.inference_mode():
            action = self.post(self.policy.select_action(batch))
        return int(action.reshape(-1)[0])

    def batch(self, obs: dict[str, np.ndarray], env: AODEnv) -> dict:
        """The policy's input for one observation, through its own preprocessor (as `act` feeds it)."""
        import torch
        from lerobot.envs.utils import preprocess_observation

        batch = preprocess_observation({"pixels": obs["pixels"][None], "agent_pos": obs["agent_pos"][None]})
        batch["task"] = [env.task_description]
        if self.reads_view_features and "view_features" in obs:  # the frozen encoder's output on these pixels, computed once per image
            batch["observation.view_features"] = torch.from_numpy(obs["view_features"])[None].float()
        if self.uses_cmg_feature:
            if "cmg" not in obs:
                raise AODInputError(f"{self.name} takes the CMG feature: run it wrapped in the CMG (aod eval --cmg)")
            batch["observation.cmg"] = torch.from_numpy(obs["cmg"])[None].float()
        return self.pre(batch)


def gfe_config_of(policy_config: object) -> GFEConfig:
    """The CMG feature settings a policy config records (the project default where it has none)."""
    default = GFEConfig()
    return GFEConfig(
        int(getattr(policy_config, "gfe_n_step", default.n_step)),
        getattr(policy_config, "gfe_time_unit", default.time_unit),
        float(getattr(policy_config, "gfe_tau", default.tau)),
    )


def make_agent(spec: str, seed: int = 0) -> Agent:
    if spec == "random":
        return RandomAgent(seed)
    if spec == "forward":
        return ForwardAgent()
    if spec == "expert":
        return ExpertAgent()
    return LeRobotAgent(spec)


def make_eval_agent(
    spec: str, seed: int = 0, *, memory: bool = False, u_th: float = 0.5, resolution: tuple[int, int] = (160, 90),
) -> tuple[Agent, tuple[int, int]]:  # fmt: skip
    """The agent `spec` names as the harness runs it, and the resolution it sees (a learned policy's
    own, else `resolution`): with `memory`, wrapped in the CMG (Algorithm 1 at `u_th`); a policy that
    reads the CMG feature is wrapped either way, its memory decisions off unless `memory`."""
    from aod_lerobot.cmg.wrapper import CMGAgent

    agent = make_agent(spec, seed=seed)
    res = getattr(agent, "resolution", resolution)
    if memory or getattr(agent, "uses_cmg_feature", False):
        agent = CMGAgent(agent, u_th=u_th, use_memory=memory)
    return agent, res
