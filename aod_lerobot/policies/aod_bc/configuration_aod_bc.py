"""Configuration of the `aod_bc` policy, registered with lerobot under that name."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig

from aod_lerobot.avdb.scene import ACTIONS
from aod_lerobot.avdb.state import OBS_MOVE_OUTCOMES, OBS_OPTIMAL
from aod_lerobot.cmg.features import GFEConfig
from aod_lerobot.errors import AODInputError, ConfigFieldError
from aod_lerobot.policies.encoders import check_encoder_name
from aod_lerobot.ranges import COUNT, DECAY, NON_NEGATIVE, NON_NEGATIVE_INT, POSITIVE, UNIT, Range, check_config, ranged


@PreTrainedConfig.register_subclass("aod_bc")
@dataclass
class AODBCConfig(PreTrainedConfig):
    """Image encoder + `observation.state` -> MLP -> logits over the 7 AOD actions, cross-entropy.

    `encoder` is `cnn` (a small CNN trained from scratch; works offline), `torchvision:<name>` (e.g.
    `torchvision:resnet18`) or `timm:<name>` (e.g. `timm:seresnet50`, the paper's backbone, when timm
    is installed). `pretrained_backbone_weights` is a local weights file, or for torchvision a weights
    enum name (`DEFAULT`, `IMAGENET1K_V1`) that torchvision can load from its cache; nothing is
    downloaded unless the user's torch hub cache lacks it and a network is there.

    With `observation.view_features` in the dataset (a frozen encoder's per-image features, see
    `aod dataset export --image-features`), the policy reads them instead of running its encoder; it
    keeps that encoder (frozen, from `pretrained_backbone_weights`) to run on pixels at evaluation.

    Inputs are the paper's (the image, the target box and the feasible-action mask of
    `observation.state`, plus `observation.cmg` (BC-G) when the dataset has it) and, by default, the
    target's distance from the depth image with its validity flag (`observation.state[14:16]`,
    `use_distance`): the one input that lifted SR in homes the policy never saw by more than the seed
    spread (+0.08 on KE and on UE, 3 seeds, at 1.2x the training time; BENCHMARKS.md, issue 26), since
    `done` within 1 m is a question of distance that an RGB image of an unseen room answers badly.
    `--policy.use_distance=false` gives the paper's inputs. Beyond the paper, off by default:
    `use_pose` (the scan-frame pose, `observation.state[10:14]`, which means nothing in an unseen
    home), `use_identity` (an embedding of the target's instance, from the task string) and `history`
    (that many past frames and actions: "BC + history"). `use_image=false` builds
    no image encoder: the image-free reference policy. `random_shift=K` moves each training image by up to
    K pixels (augmentation; never at evaluation). `mirror` trains on each sample or, half the time, its
    reflection left to right: the image flipped, the box reflected, left/right and the two rotations
    swapped in the feasible moves and the label (`policies.augmentation.mirror`; a mirrored home is a
    home, a mirrored optimal path an optimal path; never at evaluation). `box_channel` gives the image
    encoder a fourth channel, 1 inside the target's box (`encoders.box_mask`): its filters see what
    stands where relative to the target, not the image alone (`cnn` encoders, trained from scratch; a
    policy so built has no per-image features for gail_aod or a feature dataset). `target_crop=S` adds an S x S crop of the image
    around the target's box, encoded by its own small CNN (a target-centred view; with `use_image=false`
    the crop is the only view). `optimal_set_loss` trains on every action the exact expert
    finds optimal at the frame (`observation.optimal_actions`, `aod dataset export --optimal-actions`):
    the loss is -log of the probability the policy puts on that set, so ties need not be broken the
    trajectory's way; that column is a label, never an input. `done_from_distance` decides `done` first, by a
    learned threshold on the distance alone (`encoders.DoneFromDistance`, `with_done_gate`), and the move
    after it from the full head: the task's own criterion, read the same in any home. `move_outcome_loss` adds a head, trained
    and never read at decision time, that predicts for each move whether the target stays in view
    (`observation.move_outcomes`, `aod dataset export --move-outcomes`): its gradient asks the encoder
    for the geometry that decides it, in every move's case, not only the expert's. `move_outcome_veto=P`
    lets that head decide too: a move it gives less than P of keeping the target in view is taken only
    when it says so of every move (set on a trained policy at evaluation by a study row's `policy_config`).
    `gfe_*` are the settings of the CMG feature the policy is evaluated with (they must match the
    dataset's `observation.cmg`, see `aod dataset export --cmg-feature`).
    """

    # Fields whose default changed after folders were saved without them: such a folder's policy behaved
    # as the value here, and `policies.saved` loads it so (its weights have no part of the newer default).
    SAVED_BEFORE: ClassVar[dict[str, object]] = {"done_from_distance": False}

    n_obs_steps: int = 1
    n_actions: int = len(ACTIONS)
    # false: the image-free reference policy (box, feasible moves, and the distance when asked): what the
    # image adds, or costs, in a home the policy never saw
    use_image: bool = True
    # Pixels each training image is moved by at most (DrQ's random shift; 0: off); evaluation never shifts.
    random_shift: int = ranged(0, NON_NEGATIVE_INT)
    mirror: bool = False  # train on each sample or its mirror image, half and half (policies.augmentation)
    box_channel: bool = False  # the target's box as a fourth image channel of the encoder (encoders.box_mask)
    # Side in pixels of a crop of the image around the target's box (the box's longer side x 2, resampled),
    # encoded by its own small CNN beside the whole image: a target-centred view (0: off). Needs pixels.
    target_crop: int = ranged(0, NON_NEGATIVE_INT)
    target_crop_dim: int = ranged(64, COUNT)
    # true: the label is the set of optimal actions, not the trajectory's one pick among ties (29 per cent of the main
    # job's frames have several): the policy need not learn which way the expert broke a tie
    optimal_set_loss: bool = False
    # > 0: a second head learns, from the same features, whether each move keeps the target in view
    # (`observation.move_outcomes`, `aod dataset export --move-outcomes`), weighted so beside the action loss:
    # the scan's graph labels every move at every frame, the expert's label only the one it took
    move_outcome_loss: float = ranged(0.0, NON_NEGATIVE)
    # > 0 (with that head): at decision time a move the head gives less than this probability of keeping the
    # target in view is taken only when it says so of every move; 0: the head never decides
    move_outcome_veto: float = ranged(0.0, UNIT)
    # true: whether to stop is a learned threshold on the target's distance alone (a gate before the moves),
    # not the full head's done: a task ends within the goal distance in any home, and the full head's done,
    # read through the image, stops at 1.0-1.1 m in unseen homes (issue 26's per-decision hazards; +0.054
    # mean SR over 3 seeds). None until __post_init__: on wherever the policy reads the distance. A folder
    # saved before the field existed loads as it behaved, without the gate (`SAVED_BEFORE`).
    done_from_distance: bool | None = None
    use_pose: bool = False
    use_distance: bool = True  # the target's distance from depth (observation.state[14:16]); false: the paper's inputs
    use_identity: bool = False  # an embedding of the target's identity (the task string's instance)
    identity_dim: int = ranged(16, COUNT)
    history: int = ranged(0, NON_NEGATIVE_INT)  # past frames and actions the policy also sees (lerobot's delta indices)
    use_cmg_feature: bool = True  # take observation.cmg (BC-G) when the dataset has it
    gfe_n_step: int = ranged(3, NON_NEGATIVE_INT)
    gfe_time_unit: str = "task"
    gfe_tau: float = ranged(50.0, DECAY)
    encoder: str = "cnn"
    pretrained_backbone_weights: str | None = None
    freeze_backbone: bool = False
    # Set when the policy trains on per-image features (`observation.view_features`, see gail_aod).
    image_features_fingerprint: str | None = None
    image_resolution: list[int] | None = None
    image_feature_dim: int = ranged(128, COUNT)
    state_feature_dim: int = ranged(64, COUNT)
    hidden_dim: int = ranged(256, COUNT)
    dropout: float = ranged(0.1, Range(0, 1, hi_open=True))
    optimizer_lr: float = ranged(1e-3, POSITIVE)
    optimizer_weight_decay: float = ranged(1e-4, NON_NEGATIVE)
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            # Images are normalised inside the encoder (ImageNet statistics, `encoders.ImageEncoder`), the
            # same way on pixels and in the per-image feature cache: an encoder trained here gives the
            # features it was trained on when gail_aod or a feature dataset reuses it.
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            # Actions are class indices: never rescale them.
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        check_config(self, "--policy.")
        check_encoder_name(self.encoder)
        if self.random_shift and not self.use_image:
            raise ConfigFieldError("--policy.random_shift augments images: a policy with --policy.use_image=false reads none")
        if self.box_channel and not self.use_image:
            raise ConfigFieldError("--policy.box_channel adds the box to the image encoder's input: a policy with --policy.use_image=false has none")
        if self.box_channel and (self.random_shift or self.freeze_backbone):
            raise ConfigFieldError("--policy.box_channel: the box channel is drawn where the image shows the target, so the image cannot be "
                                   "shifted (random_shift) and the encoder, trained with it from scratch, cannot be frozen (freeze_backbone)")  # fmt: skip
        if self.mirror and self.use_pose:
            raise ConfigFieldError("--policy.mirror reflects the view, and the scan-frame pose (--policy.use_pose=true) has no reflection")
        if 0 < self.target_crop < 4:
            raise ConfigFieldError(f"--policy.target_crop must be 0 (off) or at least 4 pixels, got {self.target_crop}")
        if self.done_from_distance is None:
            self.done_from_distance = self.use_distance
        if self.done_from_distance and not self.use_distance:
            raise ConfigFieldError("--policy.done_from_distance reads the target's distance: it needs --policy.use_distance=true")
        if self.move_outcome_veto and not self.move_outcome_loss:
            raise ConfigFieldError("--policy.move_outcome_veto is the outcome head's: it needs --policy.move_outcome_loss > 0 (the head trained)")
        GFEConfig(self.gfe_n_step, self.gfe_time_unit, self.gfe_tau)  # fails early on a bad setting

    def gfe_config(self) -> GFEConfig:
        return GFEConfig(self.gfe_n_step, self.gfe_time_unit, self.gfe_tau)

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay)

    def get_scheduler_preset(self) -> None:
        return None

    @property
    def uses_cmg(self) -> bool:
        return "observation.cmg" in self.input_features

    def validate_features(self) -> None:
        # A label carried as an observation key (lerobot's processors keep only those): never an input.
        self.input_features.pop(OBS_OPTIMAL, None)
        self.input_features.pop(OBS_MOVE_OUTCOMES, None)
        if not self.use_cmg_feature:
            # Left out altogether: processors, evaluation and the dataset checks then ignore it too.
            self.input_features.pop("observation.cmg", None)
        if not self.use_image:
            # Images stay an input feature (they tell the resolution the env renders at), never read.
            self.input_features.pop("observation.view_features", None)
        elif not self.image_features and "observation.view_features" not in self.input_features:
            raise AODInputError("aod_bc needs observation.image or observation.view_features in the dataset")
        if self.robot_state_feature is None:
            raise AODInputError("aod_bc needs observation.state (target box, feasible moves, pose)")
        if self.mirror and "observation.cmg" in self.input_features:
            raise AODInputError("aod_bc: --policy.mirror reflects the view, and the CMG feature (observation.cmg, BC-G) describes the "
                                "unreflected home: train it with --policy.use_cmg_feature=false")  # fmt: skip
        if self.target_crop and "observation.image" not in self.input_features:
            raise AODInputError("aod_bc: --policy.target_crop crops observation.image around the box: the dataset has no observation.image")

    @property
    def observation_delta_indices(self) -> list[int] | None:
        return list(range(-self.history, 1)) if self.history else None

    @property
    def action_delta_indices(self) -> list[int] | None:
        return list(range(-self.history, 1)) if self.history else None

    @property
    def reward_delta_indices(self) -> None:
        return None
