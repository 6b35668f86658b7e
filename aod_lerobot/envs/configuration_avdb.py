"""The lerobot `EnvConfig` of type `avdb`, so that `lerobot-eval --env.type=avdb
--env.discover_packages_path=aod_lerobot --policy.path=...` evaluates a policy on AVDB scans."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

from aod_lerobot import CMG_ENV_ID, ENV_ID
from aod_lerobot.avdb.state import STATE_DIM
from aod_lerobot.cmg.memory import CMG_MODES
from aod_lerobot.errors import ConfigFieldError
from aod_lerobot.ranges import COUNT, DECAY, NON_NEGATIVE_INT, POSITIVE, UNIT, check_config, ranged


@EnvConfig.register_subclass("avdb")
@dataclass
class AVDBEnvConfig(EnvConfig):
    """`scene_dirs` (scan folders or roots) wins; otherwise the scans of `split` (train, ke_test,
    ue_test) of the split file `split_file` under `scenes_root`, generated first when synthetic."""

    task: str | None = "AOD-v0"
    fps: int = ranged(10, COUNT)
    scene_dirs: list[str] = field(default_factory=list)
    split_file: str = "synthetic"
    split: str = "ue_test"
    scenes_root: str = "runs/demo/scenes"
    observation_width: int = ranged(160, COUNT)
    observation_height: int = ranged(90, COUNT)
    episode_length: int = ranged(100, COUNT)
    goal_distance: float = ranged(1.0, POSITIVE)
    keep_in_view: bool = True
    # Training rollouts (`aod train`): "batched" (the tensor env, `envs/batched.py`) or "gym" (AODEnv in
    # torchrl's ParallelEnv); None: batched wherever the policy reads a frozen encoder's per-image
    # features, gym where an encoder trains on pixels. lerobot-eval and `aod eval` always run AODEnv.
    backend: str | None = None
    # lerobot-eval: give every observation the CMG's graph feature (observation.cmg, one CMG per scan across
    # the episodes, memory written on success), so a policy that reads it (gail_aod, BC-G) runs on stock
    # lerobot-eval; the gfe_* settings must be the policy's (its config.json records them). Policies that
    # do not read it ignore it.
    cmg_feature: bool = True
    # lerobot-eval: the memory also decides, as `aod eval --cmg --cmg-mode` (paper: Algorithm 1; lifelong:
    # with failure vetoes and map plans); None: the feature only. Needs cmg_feature.
    cmg_mode: str | None = None
    cmg_u_th: float = ranged(0.5, UNIT)
    # lerobot-eval: the memory also vetoes a move the episode already made from the same node and view (`aod eval
    # --cmg-task-loops`), in either cmg_mode. Needs cmg_mode.
    cmg_task_loops: bool = False
    gfe_n_step: int = ranged(3, NON_NEGATIVE_INT)
    gfe_time_unit: str = "task"
    gfe_tau: float = ranged(50.0, DECAY)
    render_mode: str = "rgb_array"  # lerobot-eval records videos from env.render()
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=lambda: {"action": "action", "agent_pos": "observation.state", "pixels": "observation.image"})

    def __post_init__(self) -> None:
        check_config(self, "--env.")
        if self.cmg_mode is not None and self.cmg_mode not in CMG_MODES:
            raise ConfigFieldError(f"--env.cmg_mode must be one of {', '.join(CMG_MODES)} (or unset: the memory makes no decisions), got {self.cmg_mode!r}")
        if self.cmg_mode is not None and not self.cmg_feature:
            raise ConfigFieldError("--env.cmg_mode needs the CMG: leave --env.cmg_feature=true")
        if self.cmg_task_loops and self.cmg_mode is None:
            raise ConfigFieldError("--env.cmg_task_loops is a veto of the memory's decisions: set --env.cmg_mode too (paper or lifelong)")
        self.features = {
            "action": PolicyFeature(type=FeatureType.ACTION, shape=(1,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,)),
            "pixels": PolicyFeature(type=FeatureType.VISUAL, shape=(self.observation_height, self.observation_width, 3)),
        }

    @property
    def package_name(self) -> str:
        return "aod_lerobot.envs"

    @property
    def gym_id(self) -> str:
        return CMG_ENV_ID if self.cmg_feature else ENV_ID

    def get_env_processors(self):  # noqa: ANN201 - lerobot's (preprocessor, postprocessor) pipelines
        """lerobot-eval's env processors: observation.environment_state (the CMG feature) -> observation.cmg."""
        from lerobot.processor import PolicyProcessorPipeline, RenameObservationsProcessorStep

        steps = [RenameObservationsProcessorStep(rename_map={"observation.environment_state": "observation.cmg"})] if self.cmg_feature else []
        return PolicyProcessorPipeline(steps=steps), PolicyProcessorPipeline(steps=[])

    def resolved_scene_dirs(self) -> list[str]:
        if self.scene_dirs:
            return list(self.scene_dirs)
        from aod_lerobot.avdb.synth.generate import split_scans

        return [str(p) for p in split_scans(self.split_file, self.split, self.scenes_root)]

    @property
    def gym_kwargs(self) -> dict:
        return {
            "scene_dirs": self.resolved_scene_dirs(),
            "resolution": (self.observation_width, self.observation_height),
            "max_steps": self.episode_length,
            "goal_distance": self.goal_distance,
            "keep_in_view": self.keep_in_view,
            "render_mode": self.render_mode,
            **(self.cmg_kwargs() if self.cmg_feature else {}),
        }

    def cmg_kwargs(self) -> dict:
        return {"gfe_n_step": self.gfe_n_step, "gfe_time_unit": self.gfe_time_unit, "gfe_tau": self.gfe_tau, "cmg_mode": self.cmg_mode, "u_th": self.cmg_u_th,
                "task_loops": self.cmg_task_loops}  # fmt: skip


@dataclass
class AVDBTrainEnvConfig(AVDBEnvConfig):
    """The env section of `aod train` and `aod train classifier`: the split's train scans unless told otherwise.
    A subclass with its own default, not `AVDBEnvConfig(split="train")` as the field's default_factory: draccus
    builds a section that any flag names from the class's defaults, so with that factory `--env.backend=gym`
    alone trained on `ue_test`."""

    split: str = "train"

    @property
    def type(self) -> str:  # unregistered (lerobot-eval lists one avdb type); it is the avdb env all the same
        return "avdb"
