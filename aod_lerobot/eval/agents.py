"""What `aod eval --policy` can run: the baselines, the expert, and any saved lerobot policy.

An agent sees the observation and the env (for the task string, and for the expert's privileged
state). `reset_scan` is called when a new scan starts, `reset_task` before each task, and an
optional `end_task(env, info, obs)` after it, with the observation the task ended on (the CMG writes
its memory there).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from aod_lerobot.avdb.camera import view_losing_moves
from aod_lerobot.avdb.names import scan_seed
from aod_lerobot.avdb.scene import ACTION_INDEX, ACTIONS, DONE, MOVES, Scene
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

    def __init__(self, path: str | Path, device: str = "cpu", view_veto: float | None = None, view_occlusion: bool = False) -> None:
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
        if view_veto is not None:
            self.view_veto = float(view_veto)
            self.name += f"+view-veto{self.view_veto:g}"
        if view_occlusion:
            if view_veto is None:
                raise AODInputError(f"{path}: the view veto's occlusion is part of the view veto: give view_veto a share too")
            self.view_occlusion = True
            self.name += "+occlusion"
        # A saved policy's weights never change while it is evaluated: its encoder's output on an image is
        # kept and handed back as `observation.view_features` (as `encode_images` feeds the batched path),
        # so the harness runs the encoder once per image rather than once per decision. Not for
        # `from_policy`, whose policy may be training between two calls; nor for a policy whose preprocessor
        # rescales the features it was trained on (an `aod_bc` on a feature dataset: its STATE normaliser),
        # since on pixels it sees its encoder's output as it is.
        from lerobot.configs.types import FeatureType, NormalizationMode

        rescaled = self.reads_view_features and cfg.normalization_mapping.get(FeatureType.STATE.value) != NormalizationMode.IDENTITY
        self._features: dict[tuple[str, tuple[int, int], int], np.ndarray] | None = None if rescaled else {}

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
        self._features = None
        # At most this share of the target's box left in view after a move, by the camera model
        # (`avdb.camera.view_losing_moves`), vetoes the move; None: no veto. With `view_occlusion`, what the depth
        # image shows standing between the robot and the target after the move counts too (`occluded_share`).
        self.view_veto: float | None = None
        self.view_occlusion = False

    def reset_scan(self, env: AODEnv) -> None:
        self.policy.reset()

    def reset_task(self, env: AODEnv) -> None:
        self.policy.reset()

    def act(self, obs: dict[str, np.ndarray], env: AODEnv) -> int:
        batch = self.batch(obs, env)
        return int(self._decide(batch, self.view_vetoes(obs["agent_pos"][None], env.scene, [env.current_image])).reshape(-1)[0])

    def act_scored(self, obs: dict[str, np.ndarray], env: AODEnv) -> tuple[int, np.ndarray | None]:
        """One decision as `act` takes it, with the policy's score of every action (None for a policy
        without `action_scores`): what the lifelong memory ranks alternatives by when it vetoes one. A move
        the view veto vetoed scores `VETOED`."""
        import torch

        if not hasattr(self.policy, "action_scores"):
            return self.act(obs, env), None
        batch = self.batch(obs, env)
        with torch.inference_mode():
            scores = self._scores(batch, self.view_vetoes(obs["agent_pos"][None], env.scene, [env.current_image]))
            action = self.post(self.policy.choose(scores, batch))
        return int(action.reshape(-1)[0]), scores.reshape(-1).float().cpu().numpy()

    def view_vetoes(self, state: np.ndarray, scene: Scene, images: np.ndarray | list[int]) -> np.ndarray | None:
        """(B, actions) bool: the moves the view veto forbids at these states ((B, STATE_DIM) `observation.state`)
        at these `images` of `scene`, by the camera model and the robot's motion model there
        (`Scene.heading_motions`), and with `view_occlusion` their depth images (`Scene.depth_grid`); None without
        `view_veto`."""
        if self.view_veto is None:
            return None
        images = np.asarray(images, dtype=np.int64)
        depth = scene.depth_grid(images) if self.view_occlusion else None
        moves = view_losing_moves(state, scene.heading_motions[images], self.view_veto, depth)
        return np.concatenate([moves, np.zeros((len(moves), len(ACTIONS) - len(MOVES)), dtype=bool)], axis=1)

    def _scores(self, batch: dict, vetoed: np.ndarray | None) -> object:
        """The policy's `action_scores` given that no row takes its `vetoed` actions (a row with every action
        vetoed keeps them all): those score `VETOED`, and the moves left share the vetoed ones' probability while
        the stop keeps its own (`gated_scores_without`), for a policy with the done gate or one softmax over
        every action alike. Ranked as they were, a vetoed move's runner-up is often the stop, which ends the
        task short of the goal: a veto of a move says nothing about whether to stop."""
        import torch

        from aod_lerobot.policies.encoders import VETOED, gated_scores_without

        scores = self.policy.action_scores(batch)
        if vetoed is None or not vetoed.any():
            return scores
        mask = torch.as_tensor(vetoed, dtype=torch.bool)
        mask &= ~mask.all(-1, keepdim=True)
        return gated_scores_without(scores.log_softmax(-1), mask, DONE).masked_fill(mask, VETOED)

    def _decide(self, batch: dict, vetoed: np.ndarray | None) -> object:
        """(B, 1) the actions, through the postprocessor: `select_action`'s, or with `vetoed` actions its best others."""
        import torch

        with torch.inference_mode():
            if vetoed is None or not vetoed.any():
                return self.post(self.policy.select_action(batch))
            if not hasattr(self.policy, "action_scores"):
                raise AODInputError(f"{self.name}: a veto ranks the other actions by the policy's action_scores, which it lacks")
            return self.post(self.policy.choose(self._scores(batch, vetoed), batch))

    def scores_without(self, scores: np.ndarray, vetoed: set[int]) -> np.ndarray:
        """`act_scored`'s scores given that the actions `vetoed` are not taken, which the lifelong memory ranks
        the alternatives of a vetoed move by: for a policy with the done gate (`done_from_distance`) the moves
        left share the vetoed ones' probability and the stop keeps its own; for one softmax over every action,
        the scores as they are (its ranking of the rest does not change)."""
        import torch

        from aod_lerobot.policies.encoders import gated_scores_without

        if not getattr(self.policy.config, "done_from_distance", False) or not vetoed:
            return scores
        mask = torch.zeros(len(scores), dtype=torch.bool)
        mask[sorted(vetoed)] = True
        return gated_scores_without(torch.as_tensor(scores, dtype=torch.float64), mask, DONE).numpy()

    def batch(self, obs: dict[str, np.ndarray], env: AODEnv) -> dict:
        """The policy's input for one observation, through its own preprocessor (as `act` feeds it)."""
        if self.uses_cmg_feature and "cmg" not in obs:
            raise AODInputError(f"{self.name} takes the CMG feature: run it wrapped in the CMG (aod eval --cmg)")
        view = obs["view_features"][None] if self.reads_view_features and "view_features" in obs else None
        if view is None and self._features is not None:
            view = self._image_features(obs, env)
        cmg = obs["cmg"][None] if self.uses_cmg_feature else None
        return self.stacked(obs["pixels"][None], obs["agent_pos"][None], [env.task_description], view, cmg)

    def _image_features(self, obs: dict[str, np.ndarray], env: AODEnv) -> np.ndarray | None:
        """(1, D) the encoder's features of the env's current image, computed on its first visit (batch of
        one, as a decision computes them); None, and no cache from then on, for a policy without an encoder."""
        key = (str(env.scene.root), tuple(env.resolution), env.current_image)
        feats = self._features.get(key)
        if feats is None:
            feats = self.encode_images(obs["pixels"][None], env.task_description)
            if feats is None:
                self._features = None
                return None
            self._features[key] = feats
        return feats

    def stacked(
        self, pixels: np.ndarray, agent_pos: np.ndarray, tasks: list[str], view_features: np.ndarray | None = None, cmg: np.ndarray | None = None,
    ) -> dict:  # fmt: skip
        """The policy's input for a stack of B observations ((B, H, W, 3) pixels, (B, 16) states, B task
        strings; optionally the frozen encoder's per-image features and the CMG feature), through its
        own preprocessor."""
        import torch
        from lerobot.envs.utils import preprocess_observation

        batch = preprocess_observation({"pixels": pixels, "agent_pos": agent_pos})
        batch["task"] = list(tasks)
        if view_features is not None:  # the encoder's output on these pixels, computed once per image
            batch["observation.view_features"] = torch.from_numpy(np.asarray(view_features)).float()
        if cmg is not None:
            batch["observation.cmg"] = torch.from_numpy(np.asarray(cmg)).float()
        return self.pre(batch)

    def encode_images(self, pixels: np.ndarray, task: str, batch_size: int = 256) -> np.ndarray | None:
        """(N, D) the policy's own encoder on each of `pixels` (through its preprocessor, as a decision
        sees them), for a policy of this project: each reads `observation.view_features` in place of
        running its `encoder` on the image, so a stack of decisions on the same images runs the encoder
        once per image. None for a policy without an encoder (another project's, the image-free BC)."""
        import torch

        try:
            encoder = self.policy.encoder
        except (AttributeError, AODInputError):
            return None
        out = []
        with torch.inference_mode():
            for a in range(0, len(pixels), batch_size):
                chunk = pixels[a : a + batch_size]
                state = np.zeros((len(chunk), self.policy.config.input_features["observation.state"].shape[0]), np.float32)
                out.append(encoder(self.stacked(chunk, state, [task] * len(chunk))["observation.image"]).float().cpu().numpy())
        return np.concatenate(out)

    def act_batch(
        self, pixels: np.ndarray, agent_pos: np.ndarray, tasks: list[str], view_features: np.ndarray | None = None, vetoed: np.ndarray | None = None,
    ) -> np.ndarray:  # fmt: skip
        """(B,) the policy's actions for a stack of observations (`stacked`), one decision of each row. `vetoed`:
        (B, actions) bool, the actions a row may not take: it takes its best other (`_scores`)."""
        action = self._decide(self.stacked(pixels, agent_pos, tasks, view_features), vetoed)
        return np.asarray(action.reshape(-1).cpu(), dtype=np.int64)


def gfe_config_of(policy_config: object) -> GFEConfig:
    """The CMG feature settings a policy config records (the project default where it has none)."""
    default = GFEConfig()
    return GFEConfig(
        int(getattr(policy_config, "gfe_n_step", default.n_step)),
        getattr(policy_config, "gfe_time_unit", default.time_unit),
        float(getattr(policy_config, "gfe_tau", default.tau)),
    )


def make_agent(spec: str, seed: int = 0, view_veto: float | None = None, view_occlusion: bool = False) -> Agent:
    """The agent `spec` names: random, forward, expert, or a saved lerobot policy's folder (with `view_veto`,
    `view_occlusion`: `LeRobotAgent.view_veto`, for a policy alone)."""
    if view_veto is not None and spec in ("random", "forward", "expert"):
        raise AODInputError(f"{spec}: the view veto ranks a policy's other actions; it needs a saved lerobot policy, not the {spec} agent")
    if spec == "random":
        return RandomAgent(seed)
    if spec == "forward":
        return ForwardAgent()
    if spec == "expert":
        return ExpertAgent()
    return LeRobotAgent(spec, view_veto=view_veto, view_occlusion=view_occlusion)


def make_eval_agent(
    spec: str, seed: int = 0, *, memory: bool = False, u_th: float = 0.5, resolution: tuple[int, int] = (160, 90), mode: str = "paper",
    map_plans: bool = True, task_loops: bool = False, view_veto: float | None = None, view_occlusion: bool = False,
) -> tuple[Agent, tuple[int, int]]:  # fmt: skip
    """The agent `spec` names as the harness runs it, and the resolution it sees (a learned policy's
    own, else `resolution`): with `memory`, wrapped in the CMG (Algorithm 1 at `u_th`, or the
    `lifelong` memory with `mode`; `map_plans`, `task_loops`: as `MemoryDecisions`); a policy that reads
    the CMG feature is wrapped either way, its memory decisions off unless `memory`. `view_veto`: the policy's
    own decisions vetoed by the camera model (`LeRobotAgent.view_veto`, `view_occlusion`), inside the CMG where there is one."""
    from aod_lerobot.cmg.wrapper import CMGAgent

    agent = make_agent(spec, seed=seed, view_veto=view_veto, view_occlusion=view_occlusion)
    res = getattr(agent, "resolution", resolution)
    if memory or getattr(agent, "uses_cmg_feature", False):
        agent = CMGAgent(agent, u_th=u_th, use_memory=memory, mode=mode, map_plans=map_plans, task_loops=task_loops)
    return agent, res
