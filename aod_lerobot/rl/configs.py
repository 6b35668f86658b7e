"""The training configs of `aod train <algo>`: draccus dataclasses shaped like lerobot's
`TrainPipelineConfig` (they extend it), so the flags are lerobot's own: `--policy.type` /
`--policy.path`, `--dataset.repo_id` / `--dataset.root`, `--steps`, `--save_freq`, `--log_freq`,
`--output_dir`, `--seed`, `--resume` with `--config_path`; `--env.*` is the `avdb` env config
(`--env.split=train` or `--env.scene_dirs='["DIR", ...]'`). A step is one iteration: one collected
batch and the updates made from it.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs.default import DatasetConfig
from lerobot.configs.train import TrainPipelineConfig

from aod_lerobot.envs.configuration_avdb import AVDBEnvConfig
from aod_lerobot.envs.rewards import RewardConfig
from aod_lerobot.errors import AODInputError

GAIL_REWARDS = ("gail", "airl", "log_d", "env")


@dataclass
class CollectorConfig:
    """How rollouts are gathered (torchrl collectors over the train scans)."""

    num_envs: int = 4  # environments per collector; env i runs the train scans i, i + num_envs, ...
    parallel: bool = True  # torchrl ParallelEnv (one process per env) or SerialEnv (one process)
    frames_per_batch: int = 128  # frames per iteration, over all envs of all collector workers
    num_workers: int = 1  # > 1: torchrl MultiSyncCollector with this many collector processes
    distributed: str | None = None  # "ray": torchrl's RayCollector (past one machine; needs `pip install ray`)
    max_steps: int = 40  # an episode is truncated after this many moves during training

    def validate(self) -> None:
        if self.num_envs < 1 or self.num_workers < 1:
            raise AODInputError("collector: num_envs and num_workers must be >= 1")
        per = self.num_envs * self.num_workers
        if self.frames_per_batch < per or self.frames_per_batch % per:
            raise AODInputError(f"collector: frames_per_batch ({self.frames_per_batch}) must be a positive multiple of num_envs x num_workers ({per})")
        if self.distributed not in (None, "ray"):
            raise AODInputError(f"collector: distributed must be null or 'ray', got {self.distributed!r}")


@dataclass
class A2CConfig:
    """The actor-critic update (torchrl `A2CLoss`, GAE advantages)."""

    gamma: float = 0.95
    gae_lambda: float = 0.95
    entropy_coeff: float = 0.01
    critic_coeff: float = 0.5
    loss_critic_type: str = "smooth_l1"
    max_grad_norm: float = 1.0
    # The first iterations train the critic only: a random critic's advantages would undo a warm start.
    critic_warmup: int = 10
    # True: the critic learns on top of the actor's features (the shared LSTM trains on the policy loss only).
    separate_losses: bool = True


@dataclass
class GAILConfig:
    """The adversarial part (torchrl `GAILLoss`) and the reward it gives the generator."""

    # gail: r = -log(1 - D(s, a)) (the paper's, always positive); airl: log D - log(1 - D); log_d: log D;
    # env: no discriminator, the env's sparse success reward alone (DRL-style training, for comparison).
    reward: str = "gail"
    success_reward_weight: float = 0.0  # mix in the env's success reward; 0 = pure imitation
    # Behaviour cloning kept alongside the adversarial objective (cross-entropy on expert windows of the
    # dataset, weighted so), which keeps the generator near the expert while the critic and D settle.
    bc_weight: float = 1.0
    bc_batch_size: int = 16
    # The generator's Adam learning rate. None: 3e-5 when fine-tuning a warm start (--policy.path; the
    # paper's 3e-4 undoes a behaviour-cloning warm start within 30 iterations, see BENCHMARKS.md), the
    # policy's own optimizer_lr (3e-4, the paper's) from scratch.
    generator_lr: float | None = None
    discriminator_lr: float = 3e-4
    discriminator_batch_size: int = 128  # expert frames (and as many collected ones) per update
    discriminator_updates: int = 1
    use_grad_penalty: bool = False
    gp_lambda: float = 10.0
    # False: the image encoder stays as the warm start left it, and rollouts read its per-image features
    # (computed once per scan image); True: it runs on every frame and trains with the actor-critic.
    train_encoder: bool = False

    def validate(self) -> None:
        if self.reward not in GAIL_REWARDS:
            raise AODInputError(f"gail.reward must be one of {', '.join(GAIL_REWARDS)}, got {self.reward!r}")


@dataclass
class RLTrainConfig(TrainPipelineConfig):
    """What every `aod train <algo>` run shares; the algorithms add their own sections."""

    dataset: DatasetConfig | None = None
    env: AVDBEnvConfig = field(default_factory=lambda: AVDBEnvConfig(split="train"))
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    steps: int = 200
    log_freq: int = 1
    save_freq: int = 50
    # Every env_eval_freq iterations: SR on validation tasks of the train scans (never the test scans).
    env_eval_freq: int = 25
    eval_tasks_per_scene: int = 10
    # Per-image features of frozen encoders (None: ~/.cache/aod_lerobot/image_features, or $AOD_FEATURE_CACHE).
    feature_cache_dir: Path | None = None
    seed: int | None = 0
    batch_size: int = 0  # not used by the RL loops (kept from lerobot's config)
    num_workers: int = 0

    def validate(self) -> None:
        self._resolve_pretrained_from_cli()
        if self.policy is None:
            raise AODInputError("no policy: pass --policy.type=<name> (from scratch) or --policy.path=DIR (a saved policy to start from)")
        self.collector.validate()
        if self.steps < 1:
            raise AODInputError(f"--steps must be >= 1, got {self.steps}")
        if not self.job_name:
            self.job_name = f"aod_{self.policy.type}"
        if not self.resume and isinstance(self.output_dir, Path) and self.output_dir.is_dir():
            raise FileExistsError(f"output directory {self.output_dir} exists and resume is false: choose another --output_dir or pass --resume=true")
        if not self.output_dir:
            self.output_dir = Path("outputs/train") / f"{dt.datetime.now():%Y-%m-%d/%H-%M-%S}_{self.job_name}"
        if self.use_policy_training_preset and not self.resume:
            self.optimizer = self.policy.get_optimizer_preset()
            self.scheduler = self.policy.get_scheduler_preset()
        if self.seed is None:
            self.seed = 0

    @property
    def needs_dataset(self) -> bool:
        return False


@dataclass
class GAILTrainConfig(RLTrainConfig):
    """`aod train gail`: GAIL-AOD's adversarial phase (expert data from a LeRobot dataset)."""

    a2c: A2CConfig = field(default_factory=A2CConfig)
    gail: GAILConfig = field(default_factory=GAILConfig)

    def validate(self) -> None:
        super().validate()
        if self.dataset is None:
            raise AODInputError("aod train gail needs the expert data: --dataset.repo_id=... --dataset.root=DIR (a dataset of `aod dataset export`)")
        self.gail.validate()

    @property
    def needs_dataset(self) -> bool:
        return True


@dataclass
class DQNConfig:
    """Q-learning (torchrl `DQNLoss` over a prioritized replay buffer, a delayed target network)."""

    buffer_size: int = 20_000
    batch_size: int = 64
    updates_per_iteration: int = 4
    init_random_frames: int = 512  # random actions before the first update
    eps_start: float = 1.0
    eps_end: float = 0.05
    annealing_frames: int = 10_000
    gamma: float = 0.95
    target_update_interval: int = 200  # updates between hard copies to the target network
    prioritized_alpha: float = 0.6
    prioritized_beta: float = 0.4
    max_grad_norm: float = 10.0


@dataclass
class DQNTrainConfig(RLTrainConfig):
    """`aod train dqn --policy.variant={dqn,dqn_c,d3qn,d3qn_c}`: the Q-learning baselines of Table III."""

    dqn: DQNConfig = field(default_factory=DQNConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)  # kind follows the variant (box, or classification for "-C")


@dataclass
class ReinforceConfig:
    gamma: float = 0.95
    critic_coeff: float = 1.0
    max_grad_norm: float = 1.0


@dataclass
class ReinforceTrainConfig(RLTrainConfig):
    """`aod train reinforce`: REINFORCE with a learned baseline (torchrl `ReinforceLoss`), classification reward."""

    reinforce: ReinforceConfig = field(default_factory=ReinforceConfig)
    reward: RewardConfig = field(default_factory=lambda: RewardConfig(kind="classification"))
