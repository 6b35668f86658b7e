"""The `aod_bc` policy: behaviour cloning as action classification."""

from __future__ import annotations

from collections import deque

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.configs import NormalizationMode
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from aod_lerobot.avdb.scene import DONE, MOVES
from aod_lerobot.avdb.state import BOX, DISTANCE, OBS_MOVE_OUTCOMES, OBS_OPTIMAL, STATE_DIM, state_inputs
from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.aod_bc.configuration_aod_bc import AODBCConfig
from aod_lerobot.policies.augmentation import mirror, random_shift
from aod_lerobot.policies.checks import check_dataset
from aod_lerobot.policies.encoders import (
    DoneFromDistance,
    TargetCrop,
    TargetIdentity,
    box_mask,
    build_policy_encoder,
    outcome_head,
    target_ids,
    veto_losing_moves,
    with_done_gate,
)
from aod_lerobot.policies.saved import LoadsFromOwnFolder

OBS_IMAGE = "observation.image"
OBS_STATE = "observation.state"
OBS_CMG = "observation.cmg"  # the CMG's graph feature (GFE), present for BC-G
OBS_IMAGE_FEATURES = "observation.view_features"
ACTION = "action"


def last_frame(x: Tensor, ndim: int) -> Tensor:
    """The newest frame when a sampler adds a time axis (B, T, ...)."""
    return x[:, -1] if x.ndim == ndim + 1 else x


def state_statistics(config: AODBCConfig, dataset_meta: object | None) -> tuple[Tensor, Tensor]:
    """(STATE_DIM,) mean and std + eps such that the preprocessor's `observation.state` is (x - mean) / std;
    zeros and ones when it is not normalised (or before a saved policy's buffers are loaded)."""
    mean, std = torch.zeros(STATE_DIM), torch.ones(STATE_DIM)
    stats = (getattr(dataset_meta, "stats", None) or {}).get(OBS_STATE)
    if stats is not None and config.normalization_mapping.get("STATE") == NormalizationMode.MEAN_STD:
        mean = torch.as_tensor(stats["mean"], dtype=torch.float32).reshape(-1).clone()
        std = torch.as_tensor(stats["std"], dtype=torch.float32).reshape(-1) + 1e-8  # lerobot's eps
    return mean, std


class AODBCPolicy(LoadsFromOwnFolder, PreTrainedPolicy):
    config_class = AODBCConfig
    name = "aod_bc"

    def __init__(self, config: AODBCConfig, dataset_meta: object | None = None, from_saved: bool = False, **kwargs: object) -> None:
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.on_features = OBS_IMAGE_FEATURES in config.input_features
        # One image normalisation (ImageNet's, inside ImageEncoder) on pixels and in the feature cache.
        self.backbone = build_policy_encoder(config, config.freeze_backbone or self.on_features, from_saved) if config.use_image else None
        if config.random_shift and self.on_features:
            raise AODInputError("aod_bc: --policy.random_shift moves images, but the dataset holds per-image features (observation.view_features)")
        if config.target_crop and self.on_features:
            raise AODInputError("aod_bc: --policy.target_crop crops the image around the box, but the dataset holds per-image features "
                                "(observation.view_features): train it on a dataset with observation.image")  # fmt: skip
        if config.box_channel and self.on_features:
            raise AODInputError("aod_bc: --policy.box_channel draws the box into the image, but the dataset holds per-image features "
                                "(observation.view_features): train it on a dataset with observation.image")  # fmt: skip
        if config.mirror and self.on_features:
            raise AODInputError("aod_bc: --policy.mirror flips images, but the dataset holds per-image features (observation.view_features)")
        self.crop = TargetCrop(config.target_crop, config.target_crop_dim) if config.target_crop else None
        # The preprocessor hands the state over normalised: the crop needs the box in image coordinates and
        # the mirror reflects the state in the env's units, so they keep the statistics with the weights.
        if self.crop is not None or config.box_channel:
            mean, std = state_statistics(config, dataset_meta)
            self.register_buffer("box_mean", mean[BOX].clone())
            self.register_buffer("box_std", std[BOX].clone())
        if config.mirror:
            mean, std = state_statistics(config, dataset_meta)
            self.register_buffer("state_mean", mean)
            self.register_buffer("state_std", std)
        img_dim = self.image_dim + (config.target_crop_dim if self.crop is not None else 0)
        index = state_inputs(config.use_pose, config.use_distance)
        self.register_buffer("state_index", torch.tensor(index, dtype=torch.long), persistent=False)
        self.state_mlp = nn.Sequential(nn.Linear(len(index), config.state_feature_dim), nn.ReLU())
        self.identity = TargetIdentity(config.identity_dim) if config.use_identity else None
        cmg = config.input_features.get(OBS_CMG)
        self.cmg_mlp = nn.Sequential(nn.Linear(cmg.shape[0], config.state_feature_dim), nn.ReLU()) if cmg is not None else None
        frame = img_dim + config.state_feature_dim
        h = config.history
        fused = frame * (h + 1) + config.n_actions * h
        fused += (config.state_feature_dim if cmg is not None else 0) + (config.identity_dim if config.use_identity else 0)
        if dataset_meta is not None:
            check_dataset(self, dataset_meta)
            if config.optimal_set_loss and OBS_OPTIMAL not in getattr(dataset_meta, "features", {}):
                raise AODInputError(
                    f"aod_bc: --policy.optimal_set_loss=true needs {OBS_OPTIMAL} in the dataset at {getattr(dataset_meta, 'root', None)}: "
                    "export it with `aod dataset export --optimal-actions`"
                )
            if config.move_outcome_loss and OBS_MOVE_OUTCOMES not in getattr(dataset_meta, "features", {}):
                raise AODInputError(
                    f"aod_bc: --policy.move_outcome_loss needs {OBS_MOVE_OUTCOMES} in the dataset at {getattr(dataset_meta, 'root', None)}: "
                    "export it with `aod dataset export --move-outcomes`"
                )
        self.head = nn.Sequential(
            nn.Linear(fused, config.hidden_dim), nn.ReLU(), nn.Dropout(config.dropout),
            nn.Linear(config.hidden_dim, config.hidden_dim), nn.ReLU(),
            nn.Linear(config.hidden_dim, config.n_actions),
        )  # fmt: skip
        # Trained beside the head on the same features; it decides only with `move_outcome_veto` (`_vetoed`).
        self.outcome_head = outcome_head(fused, config.hidden_dim, len(MOVES)) if config.move_outcome_loss else None
        self.done_head = None
        if config.done_from_distance:
            # The gate reads the distance in metres, as the task defines the goal: it keeps the statistics
            # that undo the preprocessor's normalisation, and starts its threshold at the data's mean distance.
            mean, std = state_statistics(config, dataset_meta)
            self.register_buffer("distance_mean", mean[DISTANCE].clone())
            self.register_buffer("distance_std", std[DISTANCE].clone())
            self.done_head = DoneFromDistance(tau=float(mean[DISTANCE.start]) or 1.0)
        self.reset()

    def get_optim_params(self) -> dict:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        """A new task: with `history`, the past frames and actions start empty (as padding does in training)."""
        self._frames: deque[Tensor] = deque(maxlen=self.config.history)
        self._actions: deque[Tensor] = deque(maxlen=self.config.history)

    def keep_rows(self, index: Tensor) -> None:
        """Only these batch rows' episodes go on (`eval.batched`): their past frames and actions stay."""
        h = self.config.history
        self._frames = deque([f[index] for f in self._frames], maxlen=h)
        self._actions = deque([a[index] for a in self._actions], maxlen=h)

    @property
    def image_dim(self) -> int:
        return self.backbone.dim if self.backbone is not None else 0

    @property
    def encoder(self) -> nn.Module:
        if self.backbone is None:
            raise AODInputError("this aod_bc policy reads no image (use_image=false): it has no image encoder to take or run")
        if self.config.box_channel:
            raise AODInputError("this aod_bc policy's encoder reads the target's box as a fourth channel (box_channel): it has no "
                                "encoder of an image alone to take or run")  # fmt: skip
        return self.backbone

    def raw_box(self, batch: dict[str, Tensor]) -> Tensor:
        """(..., 4) the target's box in image coordinates, the preprocessor's normalisation undone."""
        return batch[OBS_STATE][..., BOX] * self.box_std + self.box_mean

    def frame_features(self, batch: dict[str, Tensor]) -> Tensor:
        """(..., image features + target crop features + state embedding) of every frame the batch holds."""
        state = batch[OBS_STATE].index_select(-1, self.state_index)
        parts = []
        if self.backbone is not None and OBS_IMAGE_FEATURES in batch:
            parts.append(batch[OBS_IMAGE_FEATURES])
        elif self.backbone is not None:
            image = batch[OBS_IMAGE]
            lead = image.shape[:-3]
            flat = image.reshape(-1, *image.shape[-3:])
            if self.training:
                flat = random_shift(flat, self.config.random_shift)
            mask = box_mask(self.raw_box(batch).reshape(-1, 4), *flat.shape[-2:]) if self.config.box_channel else None
            parts.append(self.backbone(flat, mask).reshape(*lead, -1))
        if self.crop is not None:
            # From the unshifted image: the box locates the target in it as the env gave it.
            image = batch[OBS_IMAGE]
            lead = image.shape[:-3]
            parts.append(self.crop(image.reshape(-1, *image.shape[-3:]), self.raw_box(batch).reshape(-1, 4)).reshape(*lead, -1))
        return torch.cat([*parts, self.state_mlp(state)], dim=-1)

    def _head(self, frames: Tensor, past_actions: Tensor | None, batch: dict[str, Tensor]) -> Tensor:
        """frames (B, h + 1, F) oldest first, past_actions (B, h, n_actions) -> logits."""
        return self._scores(self._fused(frames, past_actions, batch), batch)

    def _scores(self, fused: Tensor, batch: dict[str, Tensor], veto: bool = False) -> Tensor:
        """The head's logits of `fused`, with `veto` its outcome head's veto (`_vetoed`); with `done_from_distance`,
        the log-probabilities of the distance's gate on `done` and, past it, the head's moves (`encoders.with_done_gate`).
        The veto acts among the moves, before the gate: a vetoed move hands its share to the other moves, never
        to a stop the gate did not choose."""
        logits = self.head(fused)
        if veto:
            logits = self._vetoed(logits, fused)
        if self.done_head is None:
            return logits
        distance = last_frame(batch[OBS_STATE], 2)[..., DISTANCE] * self.distance_std + self.distance_mean
        return with_done_gate(logits, self.done_head(distance), DONE)

    def _fused(self, frames: Tensor, past_actions: Tensor | None, batch: dict[str, Tensor]) -> Tensor:
        """What the head reads: the frames, past actions, CMG feature and identity side by side."""
        parts = [frames.flatten(1)]
        if past_actions is not None:
            parts.append(past_actions.flatten(1))
        if self.cmg_mlp is not None:
            parts.append(self.cmg_mlp(last_frame(batch[OBS_CMG], 2)))
        if self.identity is not None:
            parts.append(self.identity(target_ids(batch, (frames.shape[0],))))
        return torch.cat(parts, dim=-1)

    def logits(self, batch: dict[str, Tensor]) -> Tensor:
        """Logits of the batch's last frame; with `history`, the batch holds windows (lerobot's delta
        indices) and the padded past (before the episode's start) reads as zeros."""
        return self._scores(self.fused_features(batch), batch)

    def fused_features(self, batch: dict[str, Tensor]) -> Tensor:
        """What the head reads for the batch's last frame (`logits` is the head of it)."""
        h = self.config.history
        if h == 0:
            single = {k: (last_frame(v, 4 if k == OBS_IMAGE else 2) if k in (OBS_IMAGE, OBS_STATE, OBS_IMAGE_FEATURES) else v) for k, v in batch.items()}
            return self._fused(self.frame_features(single)[:, None], None, batch)
        frames = self.frame_features(batch)  # (B, h + 1, F)
        pad = batch.get(f"{OBS_STATE}_is_pad")
        if pad is not None:
            frames = frames.masked_fill(pad.bool()[..., None], 0.0)
        actions = F.one_hot(batch[ACTION].long().reshape(frames.shape[0], -1)[:, :h], self.config.n_actions).float()
        apad = batch.get(f"{ACTION}_is_pad")
        if apad is not None:
            actions = actions.masked_fill(apad.bool()[:, :h, None], 0.0)
        return self._fused(frames, actions, batch)

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        if self.training and self.config.mirror:
            state = batch[OBS_STATE]
            which = torch.rand(state.shape[0], device=state.device) < 0.5
            batch = mirror(batch, which, self.state_mean, self.state_std)
        fused = self.fused_features(batch)
        logits = self._scores(fused, batch)
        target = batch[ACTION].long().reshape(logits.shape[0], -1)[:, -1]
        pick = logits.argmax(-1)
        stats = {"accuracy": (pick == target).float().mean().item()}
        if not self.config.optimal_set_loss:
            loss = F.cross_entropy(logits, target, reduction=reduction)
        else:
            if OBS_OPTIMAL not in batch:
                raise AODInputError(f"aod_bc: --policy.optimal_set_loss=true, but the batch has no {OBS_OPTIMAL} (export with --optimal-actions)")
            optimal = last_frame(batch[OBS_OPTIMAL], 2) > 0.5
            # A state with no optimal action (no goal reachable from it) keeps the trajectory's own label.
            optimal = torch.where(optimal.any(-1, keepdim=True), optimal, F.one_hot(target, logits.shape[-1]).bool())
            log_p = logits.log_softmax(-1)
            loss = -torch.logsumexp(log_p.masked_fill(~optimal, float("-inf")), dim=-1)
            loss = loss.mean() if reduction == "mean" else loss
            stats["optimal_accuracy"] = optimal.gather(-1, pick[:, None]).float().mean().item()
        if self.outcome_head is not None:
            if OBS_MOVE_OUTCOMES not in batch:
                raise AODInputError(f"aod_bc: --policy.move_outcome_loss, but the batch has no {OBS_MOVE_OUTCOMES} (export with --move-outcomes)")
            keeps = last_frame(batch[OBS_MOVE_OUTCOMES], 2)
            guess = self.outcome_head(fused)
            aux = F.binary_cross_entropy_with_logits(guess, keeps, reduction="none").mean(-1)
            loss = loss + self.config.move_outcome_loss * (aux.mean() if reduction == "mean" else aux)
            stats["move_outcome_accuracy"] = ((guess > 0) == (keeps > 0.5)).float().mean().item()
        return loss, stats

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: object) -> Tensor:
        return self.select_action(batch).unsqueeze(1)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: object) -> Tensor:
        """(B, 1) int64 action indices; with `history`, the frames and actions of this task so far feed it."""
        return self.action_scores(batch).argmax(-1, keepdim=True)

    @torch.no_grad()
    def action_scores(self, batch: dict[str, Tensor]) -> Tensor:
        """(B, n_actions) logits of one decision, `select_action`'s greedy choice their argmax (a memory
        that vetoes an action takes the next best). With `history`, this is the decision: the frame and
        the greedy action join the task's past."""
        h = self.config.history
        if h == 0:
            fused = self.fused_features(batch)
            return self._scores(fused, batch, veto=True)
        current = self.frame_features(batch)  # (B, F)
        b = current.shape[0]
        past = list(self._frames)
        frames = torch.stack([torch.zeros_like(current)] * (h - len(past)) + past + [current], dim=1)
        acts = list(self._actions)
        zeros = torch.zeros(b, self.config.n_actions)
        actions = torch.stack([zeros] * (h - len(acts)) + acts, dim=1)
        fused = self._fused(frames, actions, batch)
        scores = self._scores(fused, batch, veto=True)
        self._frames.append(current)
        self._actions.append(F.one_hot(scores.argmax(-1), self.config.n_actions).float())
        return scores

    def _vetoed(self, scores: Tensor, fused: Tensor) -> Tensor:
        """With `move_outcome_veto`, the moves the outcome head expects to lose the target pushed below every
        other action, unless it expects that of every move."""
        if not self.config.move_outcome_veto:
            return scores
        if self.outcome_head is None:  # set on a loaded policy (a study's policy_config): say so, never ignore it
            raise AODInputError("aod_bc: move_outcome_veto needs the outcome head, which only a policy trained with move_outcome_loss > 0 has")
        return veto_losing_moves(scores, self.outcome_head(fused), self.config.move_outcome_veto)

    def choose(self, scores: Tensor, batch: dict[str, Tensor]) -> Tensor:
        """`select_action`'s rule over `action_scores`: the greedy action."""
        return scores.argmax(-1, keepdim=True)
