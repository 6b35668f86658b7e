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

from aod_lerobot.envs.configuration_avdb import AVDBTrainEnvConfig
from aod_lerobot.envs.rewards import RewardConfig
from aod_lerobot.errors import AODInputError
from aod_lerobot.ranges import COUNT, NON_NEGATIVE, NON_NEGATIVE_INT, POSITIVE, SEED, UNIT, check_ranges, optional, ranged

GAIL_REWARDS = ("gail", "airl", "log_d", "env")


ENV_BACKENDS = ("batched", "gym")
BATCHED_NUM_ENVS = 256
BATCHED_STEPS_PER_ENV = 16
GYM_NUM_ENVS = 4
GYM_FRAMES_PER_BATCH = 128


@dataclass
class CollectorConfig:
    """How rollouts are gathered (torchrl collectors over the train scans)."""

    # Environments per collector (None: 256 on the batched backend, 4 on the gym one); env i runs the
    # train scans i, i + num_envs, ... (scan i mod the number of scans when there are more envs than scans).
    num_envs: int | None = ranged(None, optional(COUNT))
    parallel: bool = True  # gym backend: torchrl ParallelEnv (one process per env) or SerialEnv (one process)
    # Frames per iteration, over all envs of all collector workers (None: 16 steps of every env on the
    # batched backend, 128 on the gym one).
    frames_per_batch: int | None = ranged(None, optional(COUNT))
    # The run's frame budget (torchrl's name): --steps follows from it, ceil(total_frames / frames_per_batch).
    total_frames: int | None = ranged(None, optional(COUNT))
    num_workers: int = ranged(1, COUNT)  # > 1: torchrl MultiSyncCollector with this many collector processes
    distributed: str | None = None  # "ray": torchrl's RayCollector (past one machine; the `ray` extra)
    max_steps: int = ranged(40, COUNT)  # an episode is truncated after this many moves during training
    # A policy that reads the CMG feature: each rollout robot's CMG of a scan starts afresh after this many
    # episodes there, the length of the export's and the evaluation's task sequences (None: never).
    cmg_sequence_length: int | None = ranged(50, optional(COUNT))

    def resolve(self, backend: str) -> None:
        """Fill the sizes left to the backend's defaults."""
        if self.num_envs is None:
            self.num_envs = BATCHED_NUM_ENVS if backend == "batched" else GYM_NUM_ENVS
        if self.frames_per_batch is None:
            per = self.num_envs * self.num_workers
            self.frames_per_batch = per * BATCHED_STEPS_PER_ENV if backend == "batched" else max(per, GYM_FRAMES_PER_BATCH // per * per)

    def validate(self) -> None:
        if self.num_envs is not None and self.frames_per_batch is not None:
            per = self.num_envs * self.num_workers
            if self.frames_per_batch < per or self.frames_per_batch % per:
                raise AODInputError(f"collector: frames_per_batch ({self.frames_per_batch}) must be a positive multiple of num_envs x num_workers ({per})")
        if self.distributed not in (None, "ray"):
            raise AODInputError(f"collector: distributed must be null or 'ray', got {self.distributed!r}")


@dataclass
class A2CConfig:
    """The actor-critic update (torchrl `A2CLoss`, GAE advantages)."""

    gamma: float = ranged(0.95, UNIT)
    gae_lambda: float = ranged(0.95, UNIT)
    entropy_coeff: float = ranged(0.01, NON_NEGATIVE)
    critic_coeff: float = ranged(0.5, NON_NEGATIVE)
    loss_critic_type: str = "smooth_l1"
    max_grad_norm: float = ranged(1.0, POSITIVE)
    # The first iterations train the critic only (and warm D up): a random critic's advantages would
    # undo a warm start. Each of them takes critic_warmup_updates steps of the critic on its batch,
    # so that its loss has fallen before the actor moves.
    critic_warmup: int = ranged(10, NON_NEGATIVE_INT)
    critic_warmup_updates: int = ranged(20, NON_NEGATIVE_INT)
    critic_lr: float = ranged(1e-3, POSITIVE)  # the critic head's own learning rate (the generator's is gail.generator_lr)
    # True: the critic learns on top of the actor's features (the shared LSTM trains on the policy loss only).
    separate_losses: bool = True
    # False: the actor's gradient goes through one LSTM step from the recurrent state stored at
    # collection (the same forward values, no sequential unroll); True: torchrl's recurrent mode,
    # back-propagating through each env's sequence of the batch.
    recurrent: bool = False


GAIL_OFFSETS = ("absorbing", "centred", "none")


@dataclass
class GAILConfig:
    """The adversarial part (torchrl `GAILLoss`), the reward it gives the generator, and the warm start."""

    # gail: r = -log(1 - D(s, a)) (the paper's, always positive); airl: log D - log(1 - D); log_d: log D;
    # env: no discriminator, the env's sparse success reward alone (DRL-style training, for comparison).
    reward: str = "gail"
    # How the reward's per-step offset is removed, since episodes end (on `done` or a failure) and a
    # positive per-step reward makes ending look worse than going on: "absorbing" (DAC, Kostrikov et al.
    # 2019: an ended episode goes on in an absorbing state whose reward D learns, its value added to the
    # terminal step), "centred" (the batch's mean reward subtracted), or "none" (the raw reward).
    offset: str = "absorbing"
    # The env's success reward mixed in (1 for a correct `done`), the one signal behaviour cloning lacks;
    # 0 = pure imitation. Ours: 1 (BENCHMARKS.md, "GAIL-AOD": it is what lifts GAIL-AOD above its warm start).
    success_reward_weight: float = ranged(1.0, NON_NEGATIVE)
    # Behaviour cloning kept alongside the adversarial objective (cross-entropy on expert windows of the
    # dataset, weighted so). 0 by default: it holds the generator at the warm start's level (measured).
    bc_weight: float = ranged(0.0, NON_NEGATIVE)
    bc_batch_size: int = ranged(16, COUNT)
    # The behaviour-cloning warm start inside `aod train gail` (steps of `warm_start_batch_size`
    # in-memory expert windows, before iteration 1; --steps=0 writes it alone as a checkpoint).
    warm_start_steps: int = ranged(0, NON_NEGATIVE_INT)
    warm_start_batch_size: int = ranged(64, COUNT)
    warm_start_lr: float | None = ranged(None, optional(POSITIVE))  # None: the policy's optimizer_lr (3e-4), as lerobot-train's preset
    # The generator's Adam learning rate. None: 3e-5 when fine-tuning a warm start (--policy.path or a
    # warm start in this run; the paper's 3e-4 undoes a behaviour-cloning warm start within 30
    # iterations, see BENCHMARKS.md), the policy's own optimizer_lr (3e-4, the paper's) from scratch.
    generator_lr: float | None = ranged(None, optional(POSITIVE))
    discriminator_lr: float = ranged(3e-4, POSITIVE)
    discriminator_batch_size: int = ranged(128, COUNT)  # expert transitions (and as many collected ones) per update
    discriminator_updates: int = ranged(1, NON_NEGATIVE_INT)  # per iteration after the warm-up
    discriminator_warmup_updates: int = ranged(300, NON_NEGATIVE_INT)  # spread over the critic's warm-up iterations
    use_grad_penalty: bool = False
    gp_lambda: float = ranged(10.0, NON_NEGATIVE)
    # False: the image encoder stays as the warm start left it, and rollouts read its per-image features
    # (computed once per scan image); True: it runs on every frame and trains with the actor-critic.
    train_encoder: bool = False

    def validate(self) -> None:
        if self.reward not in GAIL_REWARDS:
            raise AODInputError(f"gail.reward must be one of {', '.join(GAIL_REWARDS)}, got {self.reward!r}")
        if self.offset not in GAIL_OFFSETS:
            raise AODInputError(f"gail.offset must be one of {', '.join(GAIL_OFFSETS)}, got {self.offset!r}")


@dataclass
class RLTrainConfig(TrainPipelineConfig):
    """What every `aod train <algo>` run shares; the algorithms add their own sections."""

    dataset: DatasetConfig | None = None
    env: AVDBTrainEnvConfig = field(default_factory=AVDBTrainEnvConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    steps: int = ranged(200, NON_NEGATIVE_INT)  # at least min_steps, checked in validate
    log_freq: int = ranged(1, COUNT)
    save_freq: int = ranged(50, COUNT)
    # Every env_eval_freq iterations: SR on validation tasks of the train scans (never the test scans).
    env_eval_freq: int = ranged(25, NON_NEGATIVE_INT)
    eval_tasks_per_scene: int = ranged(10, COUNT)
    # Per-image features of frozen encoders (None: ~/.cache/aod_lerobot/image_features, or $AOD_FEATURE_CACHE).
    feature_cache_dir: Path | None = None
    seed: int | None = ranged(0, optional(SEED))
    batch_size: int = 0  # not used by the RL loops (kept from lerobot's config)
    num_workers: int = 0
    # A resumed run must go on with the settings it was started with: any other change (the reward, the
    # batch size, ...) is refused unless this says it is meant; it is then recorded in config_changes.jsonl.
    allow_config_change: bool = False

    def validate(self) -> None:
        if self.resume:
            self._check_resume_source()
        self._resolve_pretrained_from_cli()
        check_ranges(self)  # the policy's too, whether from --policy.type or --policy.path
        if self.policy is None:
            raise AODInputError("no policy: pass --policy.type=<name> (from scratch) or --policy.path=DIR (a saved policy to start from)")
        if self.policy.pretrained_path:
            from aod_lerobot.rl.checkpoint import check_state_file

            model = Path(self.policy.pretrained_path) / "model.safetensors"
            if not model.is_file():
                raise AODInputError(f"{self.policy.pretrained_path}: not a saved policy (no model.safetensors)")
            check_state_file(model)
        self.collector.validate()
        if self.steps < self.min_steps:
            raise AODInputError(f"--steps must be >= {self.min_steps}, got {self.steps}")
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
        if self.resume:
            self._check_resume_config()

    def _check_resume_source(self) -> None:
        """--resume=true needs --config_path naming a local checkpoint whose training state is there."""
        from lerobot.configs import parser

        config_path = parser.parse_arg("config_path")
        if not config_path:
            raise AODInputError("--resume=true needs --config_path=OUT/checkpoints/last/pretrained_model/train_config.json (the checkpoint to go on from)")
        path = Path(config_path)
        model_dir = path.parent if path.is_file() else path
        if not model_dir.is_dir():
            raise AODInputError(f"--config_path={config_path}: no such checkpoint (resume from OUT/checkpoints/<step>/pretrained_model/train_config.json)")
        state = model_dir.parent / "training_state" / "training_step.json"
        if not state.is_file():
            raise AODInputError(f"--config_path={config_path}: {state} is missing, so {model_dir.parent} is not a checkpoint this run can resume from")

    # Settings a resumed run may change: how long it goes on, how often it logs, saves and validates.
    RESUMABLE_CHANGES = ("steps", "resume", "save_freq", "log_freq", "env_eval_freq", "eval_tasks_per_scene", "output_dir", "job_name",
                         "collector.total_frames", "allow_config_change", "feature_cache_dir", "wandb.", "checkpoint_path", "dagger.export_root")  # fmt: skip

    def _check_resume_config(self) -> None:
        """Refuse a resume whose settings differ from the checkpoint's train_config.json (but for
        RESUMABLE_CHANGES) unless --allow_config_change=true, which records the changes."""
        import json

        import draccus

        saved_file = Path(self.checkpoint_path) / "pretrained_model" / "train_config.json"
        try:
            saved = json.loads(saved_file.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise AODInputError(f"{saved_file}: not a readable training config ({exc})") from exc
        now = json.loads(json.dumps(draccus.encode(self), default=str))
        changes = {k: (a, b) for k, (a, b) in _diff(saved, now).items() if not k.startswith(self.RESUMABLE_CHANGES) and k != "policy.pretrained_path"}
        if not changes:
            return
        listed = "; ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in sorted(changes.items()))
        if not self.allow_config_change:
            raise AODInputError(f"resuming {self.checkpoint_path} with other settings than it was trained with ({listed}): drop them, or pass "
                                "--allow_config_change=true if the change is meant (it is then recorded in config_changes.jsonl)")  # fmt: skip
        record = Path(self.output_dir) / "config_changes.jsonl"
        with record.open("a") as fh:
            fh.write(json.dumps({"from_checkpoint": str(self.checkpoint_path), "changes": {k: list(v) for k, v in changes.items()}}) + "\n")

    @property
    def needs_dataset(self) -> bool:
        return False

    @property
    def min_steps(self) -> int:
        return 1


def check_dataset_root(dataset: DatasetConfig, command: str) -> None:
    """A local dataset folder (`aod dataset pull` brings one from the Hub): lerobot would otherwise try the
    Hub, which fails offline only after a long time-out."""
    if dataset.root is None:
        raise AODInputError(f"{command}: --dataset.root=DIR is needed (a LeRobot dataset folder of `aod dataset export`, or `aod dataset pull` "
                            f"to fetch {dataset.repo_id!r} first)")  # fmt: skip
    if not (Path(dataset.root) / "meta" / "info.json").is_file():
        raise AODInputError(f"--dataset.root={dataset.root}: not a LeRobot dataset (no meta/info.json)")


def _diff(a: object, b: object, prefix: str = "") -> dict[str, tuple]:
    """Leaves that differ between two JSON-like trees, by dotted key."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = {}
        for k in set(a) | set(b):
            out.update(_diff(a.get(k), b.get(k), f"{prefix}{k}."))
        return out
    return {} if a == b else {prefix.rstrip("."): (a, b)}


@dataclass
class GAILTrainConfig(RLTrainConfig):
    """`aod train gail`: GAIL-AOD's adversarial phase (expert data from a LeRobot dataset)."""

    a2c: A2CConfig = field(default_factory=A2CConfig)
    gail: GAILConfig = field(default_factory=GAILConfig)

    def validate(self) -> None:
        self.gail.validate()
        super().validate()
        if self.dataset is None:
            raise AODInputError("aod train gail needs the expert data: --dataset.repo_id=... --dataset.root=DIR (a dataset of `aod dataset export`)")
        check_dataset_root(self.dataset, "aod train gail")
        if self.gail.offset == "absorbing" and self.gail.reward != "env" and not getattr(self.policy, "discriminator_absorbing", True):
            raise AODInputError("--gail.offset=absorbing needs a discriminator with the absorbing-state input (--policy.discriminator_absorbing=true)")

    @property
    def min_steps(self) -> int:
        # --steps=0 writes the generator's start alone: a warm start, or the BC it was built as.
        starts = self.gail.warm_start_steps > 0 or bool(getattr(self.policy, "init_from_bc", None) and not self.policy.pretrained_path)
        return 0 if starts else 1

    @property
    def needs_dataset(self) -> bool:
        return True


@dataclass
class DQNConfig:
    """Q-learning (torchrl `DQNLoss` over a prioritized replay buffer, a delayed target network), sized in
    frames as torchrl's sota-implementations/dqn: updates per batch from the update-to-data ratio,
    epsilon annealed over frames, the target network copied every so many frames."""

    buffer_size: int = ranged(200_000, COUNT)
    batch_size: int = ranged(256, COUNT)
    utd_ratio: float = ranged(1.0, POSITIVE)  # sampled transitions per collected frame: updates per batch = utd_ratio x frames / batch_size
    init_random_frames: int = ranged(20_000, NON_NEGATIVE_INT)  # random actions (and no update) before this many frames
    eps_start: float = ranged(1.0, UNIT)
    eps_end: float = ranged(0.05, UNIT)
    annealing_frames: int = ranged(400_000, COUNT)
    gamma: float = ranged(0.95, UNIT)
    target_update_frames: int = ranged(40_000, COUNT)  # frames between hard copies to the target network
    prioritized_alpha: float = ranged(0.6, NON_NEGATIVE)
    prioritized_beta: float = ranged(0.4, UNIT)
    max_grad_norm: float = ranged(10.0, POSITIVE)

    def updates(self, frames_per_batch: int) -> int:
        return max(1, round(self.utd_ratio * frames_per_batch / self.batch_size))


@dataclass
class DQNTrainConfig(RLTrainConfig):
    """`aod train dqn --policy.variant={dqn,dqn_c,d3qn,d3qn_c}`: the Q-learning baselines of Table III."""

    dqn: DQNConfig = field(default_factory=DQNConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)  # kind follows the variant (box, or classification for "-C")


@dataclass
class ReinforceConfig:
    gamma: float = ranged(0.95, UNIT)
    critic_coeff: float = ranged(1.0, NON_NEGATIVE)
    # Entropy bonus (Williams & Peng, 1991; A2C's entropy_coef). Without it the policy's entropy falls from 1.9
    # to ~0.1 within ~40 updates, onto the cheapest way of ending an episode: a `done` wherever it stands (0.32 KE
    # SR, 58 per cent of the tasks `done_too_far`); make that failure dearer (--reward.wrong_done_penalty=2) and it
    # collides instead, raise the learning rate and it says `done` at once (SR 0). With the bonus it keeps
    # searching: 0.1 gives 0.40 KE, 0.2 gives 0.54 (3 seeds each, every one above the bonus-free run; BENCHMARKS.md,
    # "REINFORCE's collapse"). Its greedy policy is evaluated: the sampled one, at entropy ~1.5, is far worse.
    entropy_coeff: float = ranged(0.2, NON_NEGATIVE)
    max_grad_norm: float = ranged(1.0, POSITIVE)


@dataclass
class ReinforceRewardConfig(RewardConfig):
    """REINFORCE's reward: the classification reward of [10], and the plain difference (discount 1), unlike the
    Q-learners' potential-based default: under the potential form REINFORCE's early collapse to saying `done` at
    once never recovered on one seed of two (SR 0), while the plain form's bonus for keeping the target in view lets
    it climb out on both (BENCHMARKS.md, "The deep-RL rows' dense reward"). Its own class, not a default_factory
    of `RewardConfig(...)`: draccus builds a section that any flag names from the class's defaults, so with the
    factory `--reward.classifier_path=C` alone trained on the box reward, potential-based."""

    kind: str = "classification"
    discount: float | None = ranged(1.0, optional(UNIT))


@dataclass
class ReinforceTrainConfig(RLTrainConfig):
    """`aod train reinforce`: REINFORCE with a learned baseline (torchrl `ReinforceLoss`), classification reward."""

    reinforce: ReinforceConfig = field(default_factory=ReinforceConfig)
    reward: ReinforceRewardConfig = field(default_factory=ReinforceRewardConfig)


@dataclass
class DAggerConfig:
    """DAgger (Ross et al. 2011) with the exact expert: roll out a mixture of the policy and the expert,
    label every visited state with the expert's action, aggregate, retrain."""

    # The share of steps the expert's action is executed at iteration i: beta_start * beta_decay^(i - 1).
    beta_start: float = ranged(0.5, UNIT)
    beta_decay: float = ranged(0.7, UNIT)
    updates_per_iteration: int = ranged(100, NON_NEGATIVE_INT)  # cross-entropy steps on the aggregate after each iteration's rollouts
    batch_size: int = ranged(64, COUNT)
    lr: float | None = ranged(None, optional(POSITIVE))  # None: the policy's optimizer_lr
    max_grad_norm: float = ranged(10.0, POSITIVE)
    # The expert frames of --dataset (when given) stay in the aggregate, sampled by their share of it.
    use_expert_data: bool = True
    export_root: Path | None = None  # write the aggregated rollouts as a LeRobot dataset here at the end
    export_repo_id: str = "local/aod_dagger"

    def beta(self, step: int) -> float:
        return self.beta_start * self.beta_decay ** (step - 1)


@dataclass
class DAggerTrainConfig(RLTrainConfig):
    """`aod train dagger`: `aod_bc` or `gail_aod` trained on its own states, labelled by the exact expert."""

    dagger: DAggerConfig = field(default_factory=DAggerConfig)

    def validate(self) -> None:
        super().validate()
        if self.dataset is not None:
            check_dataset_root(self.dataset, "aod train dagger")
