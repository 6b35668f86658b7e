"""Configuration of the `gail_aod` policy (GAIL-AOD, Section III-C and Fig. 4 of the seed paper)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig

from aod_lerobot.avdb.scene import ACTIONS
from aod_lerobot.cmg.features import GFEConfig
from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.encoders import check_encoder_name
from aod_lerobot.ranges import COUNT, DECAY, NON_NEGATIVE, NON_NEGATIVE_INT, POSITIVE, UNIT, check_config, ranged

ACTION_SELECTIONS = ("argmax", "sample")
DISCRIMINATOR_INPUTS = ("state", "state+image", "transition")
OBS_IMAGE = "observation.image"
# Not "observation.image_features": lerobot's statistics treat every key containing "image" as an image.
OBS_IMAGE_FEATURES = "observation.view_features"
OBS_STATE = "observation.state"
OBS_CMG = "observation.cmg"


@PreTrainedConfig.register_subclass("gail_aod")
@dataclass
class GAILAODConfig(PreTrainedConfig):
    """GAIL-AOD: a generator (observation stream -> LSTM -> N1, CMG stream -> N2, N = [N1, N2] -> actor
    and critic heads, eq. 4) and an MLP discriminator over (state features, one-hot action).

    The parameters a user most likely changes:

    - `lstm_hidden_size` (1024, the paper's N1 size): smaller trains faster on a CPU.
    - `encoder` (`cnn`, `torchvision:<name>`, `timm:seresnet50` for the paper's SE-ResNet50), with
      `pretrained_backbone_weights` (a weights file, or a saved lerobot policy folder whose encoder
      is taken, e.g. an `aod_bc` checkpoint) and `freeze_backbone`.
    - `window` (8): frames of history the LSTM is unrolled over in behaviour-cloning pretraining
      under `lerobot-train` (asked for through lerobot's delta indices; padding is masked).
    - `action_selection` (`argmax` or `sample`): how `select_action` picks an action at evaluation.
      Argmax evaluates better here (see the README): sampling adds the exploration noise that the
      adversarial phase needs, but at test time every sampled mistake can end a task.
    - `use_cmg_feature` (True): take `observation.cmg` (the GFE, eqs. 2-3) as the N2 stream when the
      dataset has it; `gfe_*` are its settings (they must match the dataset's).
    - `discriminator_input` (`transition`): what the discriminator sees besides the one-hot action:
      `transition` (ours, the default: it ranks the policy's own optimal actions above its other ones,
      `state` does not, see BENCHMARKS.md) = the box, the mask and the target's distance now and
      after the action, and whether the action ended the episode — what the action did, not only
      where it was taken; `state` = the target box and the feasible-action mask; `state+image` adds
      the frozen image features (needs a frozen encoder).
      `discriminator_absorbing` (True) gives D one more input, the absorbing state of episodes that
      ended (Kostrikov et al.'s DAC), which the zero-offset reward of `aod train gail` reads.
    - `use_distance` (None: the BC's setting when `init_from_bc` names one, else True): the target's
      distance from the depth image (`observation.state[14:16]`), on by default as in `aod_bc` (it is
      what lifts SR in unseen homes, BENCHMARKS.md issue 26); `false` gives the paper's inputs.
    - `use_pose` (False): also feed the scan-frame pose of `observation.state`; `use_identity` (False):
      an embedding of the target's instance (from the task string in lerobot batches,
      `observation.target_id` in torchrl rollouts).
    - `actor_reads_frame` (False): the actor and critic heads also read the current frame's observation
      stream (image features + state embedding), past the LSTM: N = concat(N1, frame, N2). A
      memoryless policy is then a special case of the generator, which `init_from_bc` uses.
    - `init_from_bc` (None): a saved `aod_bc` folder (history 0, no CMG input) the generator starts as:
      its encoder, its state embedding (its normaliser folded in) and its head become the frame path of
      the actor; N1's and N2's columns start at zero, so the new policy's logits are the BC's until
      training moves them (needs `actor_reads_frame`). Read only when the policy is built fresh.
    - `move_outcome_head` (None: whether that BC has one) and `move_outcome_veto` (0): a BC trained with
      `move_outcome_loss` hands over its outcome head too, on the frame's stream, frozen (nothing in the
      adversarial phase labels it). With `move_outcome_veto=P` the actor head sets the logit of every move
      that head gives less than P of keeping the target in view to the mask's -1e9, unless that holds for
      every move: in the rollouts of `aod train gail` as at evaluation, so the phase trains the policy it
      evaluates. It can be set on a saved generator at evaluation too (a study `eval` row's `policy_config`).
    - `done_from_distance` (None: that BC's setting, else False): decide `done` first by a learned threshold
      on the target's distance alone, the moves after it (`aod_bc`'s gate, `encoders.with_done_gate`); a
      generator started as a BC with the gate (aod_bc's default with the distance) takes it over (trainable)
      and must have it. Without a BC it is off unless asked: the gate was measured only taken over.

    Optimisation of the adversarial phase (`aod train gail`) uses Adam at `optimizer_lr` (3e-4, the
    paper's) for generator and discriminator; the rest of its hyper-parameters live in the training
    config (`aod_lerobot.rl.configs`).
    """

    n_obs_steps: int = 1
    n_actions: int = len(ACTIONS)
    lstm_hidden_size: int = ranged(1024, COUNT)
    window: int = ranged(8, COUNT)
    action_selection: str = "argmax"
    use_cmg_feature: bool = True
    use_pose: bool = False
    # The target's distance from depth (observation.state[14:16]). None until __post_init__ settles it: a
    # generator started as a BC must read that BC's inputs, so it takes the BC's choice unless told.
    use_distance: bool | None = None
    use_identity: bool = False  # an embedding of the target's identity (the task string's instance)
    identity_dim: int = ranged(16, COUNT)
    encoder: str = "cnn"
    pretrained_backbone_weights: str | None = None
    freeze_backbone: bool = False
    image_feature_dim: int = ranged(128, COUNT)
    # Set when the policy trains on per-image features (`observation.view_features`): the fingerprint
    # of the frozen encoder and resolution they were computed with; any other features are refused.
    image_features_fingerprint: str | None = None
    image_resolution: list[int] | None = None  # (W, H) the features were computed at
    state_embed_dim: int = ranged(64, COUNT)
    head_hidden_dim: int = ranged(256, COUNT)
    discriminator_input: str = "transition"
    discriminator_hidden_dim: int = ranged(256, COUNT)
    discriminator_absorbing: bool = True
    mask_infeasible_actions: bool = False
    actor_reads_frame: bool = False
    init_from_bc: str | None = None
    # The BC's move-outcome head, taken over on the frame's stream. None until __post_init__: whether the BC
    # that `init_from_bc` names has one (trained with move_outcome_loss > 0); False without a BC.
    move_outcome_head: bool | None = None
    move_outcome_veto: float = ranged(0.0, UNIT)
    # The done gate on the distance (aod_bc's done_from_distance). None until __post_init__: the BC's setting.
    done_from_distance: bool | None = None
    gfe_n_step: int = ranged(3, NON_NEGATIVE_INT)
    gfe_time_unit: str = "task"
    gfe_tau: float = ranged(50.0, DECAY)
    optimizer_lr: float = ranged(3e-4, POSITIVE)
    optimizer_weight_decay: float = ranged(0.0, NON_NEGATIVE)
    # Images are normalised inside the model (ImageNet statistics), so that lerobot's processors and
    # torchrl's rollouts feed the networks the same numbers; nothing else needs rescaling.
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.IDENTITY, "ACTION": NormalizationMode.IDENTITY}
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        check_config(self, "--policy.")
        check_encoder_name(self.encoder)
        GFEConfig(self.gfe_n_step, self.gfe_time_unit, self.gfe_tau)
        if self.action_selection not in ACTION_SELECTIONS:
            raise AODInputError(f"gail_aod: action_selection must be one of {', '.join(ACTION_SELECTIONS)}, got {self.action_selection!r}")
        if self.discriminator_input not in DISCRIMINATOR_INPUTS:
            raise AODInputError(f"gail_aod: discriminator_input must be one of {', '.join(DISCRIMINATOR_INPUTS)}, got {self.discriminator_input!r}")
        if self.window < 1:
            raise AODInputError(f"gail_aod: window must be >= 1, got {self.window}")
        if self.init_from_bc:
            if not self.actor_reads_frame:
                raise AODInputError("gail_aod: --policy.init_from_bc starts the actor's frame path as the BC's head: it needs --policy.actor_reads_frame=true")
            # The BC's head was trained on its own encoder's features: the encoder comes from the same folder.
            if self.pretrained_backbone_weights is None:
                self.pretrained_backbone_weights = self.init_from_bc
            elif str(self.pretrained_backbone_weights) != str(self.init_from_bc):
                raise AODInputError(f"gail_aod: --policy.init_from_bc={self.init_from_bc} takes its encoder from that folder, but "
                                    f"--policy.pretrained_backbone_weights={self.pretrained_backbone_weights} names another")  # fmt: skip
        if self.use_distance is None:
            self.use_distance = bool(_bc_setting(self.init_from_bc, "use_distance", True)) if self.init_from_bc else True
        if self.move_outcome_head is None:
            self.move_outcome_head = bool(_bc_setting(self.init_from_bc, "move_outcome_loss", 0.0)) if self.init_from_bc else False
        if self.done_from_distance is None:
            self.done_from_distance = bool(_bc_setting(self.init_from_bc, "done_from_distance", False)) if self.init_from_bc else False
        if self.done_from_distance and not self.use_distance:
            raise AODInputError("gail_aod: --policy.done_from_distance reads the target's distance: it needs --policy.use_distance=true")
        if self.move_outcome_head and not self.init_from_bc:
            raise AODInputError("gail_aod: --policy.move_outcome_head is the head of the BC the generator starts as: it needs --policy.init_from_bc")
        if self.move_outcome_veto and not self.move_outcome_head:
            raise AODInputError("gail_aod: --policy.move_outcome_veto needs the move-outcome head, which a generator takes over from a BC "
                                "trained with move_outcome_loss > 0 (--policy.init_from_bc)")  # fmt: skip

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay)

    def get_scheduler_preset(self) -> None:
        return None

    @property
    def image_key(self) -> str:
        """`observation.view_features` when the policy trains on per-image features, else the image."""
        return OBS_IMAGE_FEATURES if OBS_IMAGE_FEATURES in self.input_features else OBS_IMAGE

    @property
    def uses_cmg(self) -> bool:
        return OBS_CMG in self.input_features

    def validate_features(self) -> None:
        if not self.use_cmg_feature:
            # Left out altogether: processors, evaluation and the dataset checks then ignore it too.
            self.input_features.pop(OBS_CMG, None)
        if OBS_IMAGE not in self.input_features and OBS_IMAGE_FEATURES not in self.input_features:
            raise AODInputError("gail_aod needs observation.image or observation.view_features in the dataset")
        if OBS_STATE not in self.input_features:
            raise AODInputError("gail_aod needs observation.state (target box, feasible moves, pose) in the dataset")
        if self.discriminator_input == "state+image" and not (self.freeze_backbone or OBS_IMAGE_FEATURES in self.input_features):
            raise AODInputError("gail_aod: discriminator_input='state+image' needs a frozen encoder (freeze_backbone=true or observation.view_features)")

    @property
    def observation_delta_indices(self) -> list[int]:
        return list(range(1 - self.window, 1))

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(1 - self.window, 1))

    @property
    def reward_delta_indices(self) -> None:
        return None

    def gfe_config(self) -> GFEConfig:
        return GFEConfig(self.gfe_n_step, self.gfe_time_unit, self.gfe_tau)


def _bc_setting(folder: str | Path, key: str, absent: object) -> object:
    """The saved `aod_bc` config field `key` at `folder` (`use_distance`, `move_outcome_loss`): a generator
    started as that BC reads its inputs and keeps its heads. A folder not there yet (a plan built before its
    BC trains) gives `absent`; `start_as_bc` checks the two agree once the BC exists. A field the file
    lacks (a BC saved before it existed) reads as that older BC behaved: False / 0."""
    import json

    path = Path(folder) / "config.json"
    if not path.is_file():
        return absent
    try:
        return json.loads(path.read_text()).get(key, False)
    except (OSError, ValueError) as e:
        raise AODInputError(f"gail_aod: --policy.init_from_bc={folder}: cannot read {path}: {e}") from e


def start_as_bc_flags(bc: str | Path) -> list[str]:
    """The `aod train gail` flags of a generator that starts as the saved `aod_bc` at `bc` (issue 28's
    warm start: the BC's logits exactly, the LSTM's and GFE's columns at zero)."""
    return ["--policy.actor_reads_frame=true", f"--policy.init_from_bc={bc}"]
