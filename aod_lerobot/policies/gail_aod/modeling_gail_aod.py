"""The `gail_aod` policy: GAIL-AOD's generator and discriminator (Fig. 4 of the seed paper).

Generator: the observation stream (image features, the target box and the feasible-action mask,
concatenated) runs through an LSTM to N1; the CMG stream is the GFE vector N2 (eqs. 2-3); N =
concat(N1, N2) (eq. 4) feeds an actor head (7 logits) and a critic head (a value). The discriminator
is an MLP over (state features, one-hot action) giving the probability that the pair is the expert's.

The pieces are separate `nn.Module`s so that torchrl's modules (`aod_lerobot.rl.modules`) wrap these
very instances: what `aod train gail` optimises is what `save_pretrained` writes.

Under stock `lerobot-train`, `forward` is behaviour-cloning pretraining of the actor: each sample is
a window of `window` past frames (lerobot's delta indices), the LSTM starts from zero at the first
real frame of the window (padding before an episode's start is skipped), and every real frame's
action is a cross-entropy target.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from aod_lerobot.avdb.scene import DONE, MOVES
from aod_lerobot.avdb.state import BOX, DISTANCE, FEASIBLE, state_inputs
from aod_lerobot.cmg.features import GFE_DIM
from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.checks import check_dataset
from aod_lerobot.policies.encoders import (
    VETOED,
    DoneFromDistance,
    ObservationFusion,
    build_policy_encoder,
    mlp,
    outcome_head,
    select_from_logits,
    target_ids,
    veto_losing_moves,
    with_done_gate,
)
from aod_lerobot.policies.gail_aod.configuration_gail_aod import OBS_CMG, OBS_IMAGE, OBS_IMAGE_FEATURES, OBS_STATE, GAILAODConfig
from aod_lerobot.policies.saved import LoadsFromOwnFolder

ACTION = "action"
# What a transition discriminator reads of the state before and after the action: box, mask, distance.
TRANSITION_STATE = [*range(BOX.start, FEASIBLE.stop), *range(DISTANCE.start, DISTANCE.stop)]


class Fusion(nn.Module):
    """N = concat(N1, N2) (eq. 4); N2 is the GFE, layer-normalised (its scale grows with the sub-CMG).
    With `reads_frame`, the frame's observation stream (the LSTM's input) joins between them."""

    def __init__(self, cmg_dim: int, reads_frame: bool = False) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(cmg_dim) if cmg_dim else None
        self.reads_frame = reads_frame

    def forward(self, n1: Tensor, *streams: Tensor) -> Tensor:
        """`streams`: the frame's stream when `reads_frame`, then the GFE when there is one (torchrl's
        modules pass tensors by position)."""
        streams = list(streams)
        parts = [n1]
        if self.reads_frame:
            parts.append(streams.pop(0))
        if self.norm is not None:
            parts.append(self.norm(streams.pop(0)))
        return torch.cat(parts, dim=-1) if len(parts) > 1 else n1

    def inputs(self, n1: Tensor, frame: Tensor, cmg: Tensor | None) -> Tensor:
        """N from all three streams, each taken only when this fusion reads it."""
        return self(n1, *([frame] if self.reads_frame else []), *([cmg] if self.norm is not None else []))


class MoveOutcomes(nn.Module):
    """A BC's move-outcome head (`aod_bc`'s `move_outcome_loss`) on the frame columns of N, which are that
    BC's own features: per move, the logit that it keeps the target in view. Frozen: nothing after the BC
    labels it."""

    def __init__(self, start: int, frame_dim: int, hidden: int, n_moves: int, config: GAILAODConfig) -> None:
        super().__init__()
        self.net = outcome_head(frame_dim, hidden, n_moves).requires_grad_(False)
        self.start, self.stop = start, start + frame_dim
        self.config = config  # the threshold is read at each call: set on a loaded policy, it applies at once

    def forward(self, features: Tensor) -> Tensor:
        return self.net(features[..., self.start : self.stop])

    def veto(self, features: Tensor, logits: Tensor) -> Tensor:
        p = self.config.move_outcome_veto
        return veto_losing_moves(logits, self(features), p) if p else logits


class ActorHead(nn.Module):
    """Logits over the 7 actions; optionally moves the feasible-action mask forbids are never chosen, and
    (with `outcomes` and `move_outcome_veto`) moves expected to lose the target neither."""

    def __init__(self, n_in: int, hidden: int, n_actions: int, mask_infeasible: bool, outcomes: MoveOutcomes | None = None,
                 done_gate: DoneFromDistance | None = None) -> None:  # fmt: skip
        super().__init__()
        self.net = mlp(n_in, hidden, n_actions)
        self.mask_infeasible = mask_infeasible
        self.outcomes = outcomes
        self.done_gate = done_gate

    def forward(self, features: Tensor, state: Tensor, veto: bool = True) -> Tensor:
        """`veto=False`: the scores the behaviour-cloning loss trains, before the decision rule. `state` is raw
        (metres for the distance the done gate reads)."""
        logits = self.net(features)
        if self.mask_infeasible:
            blocked = state[..., FEASIBLE] < 0.5
            blocked = torch.cat([blocked, torch.zeros_like(blocked[..., :1])], dim=-1)  # done is always possible
            logits = logits.masked_fill(blocked, VETOED)
        if veto and self.outcomes is not None:
            logits = self.outcomes.veto(features, logits)
        if self.done_gate is not None:  # after the moves' mask and veto: what they take away goes to other moves
            logits = with_done_gate(logits, self.done_gate(state[..., DISTANCE]), DONE)
        return logits


class CriticHead(nn.Module):
    def __init__(self, n_in: int, hidden: int) -> None:
        super().__init__()
        self.net = mlp(n_in, hidden, 1)

    def forward(self, features: Tensor) -> Tensor:
        return self.net(features)


class Discriminator(nn.Module):
    """D(s, a): the probability that (state features, one-hot action) comes from the expert."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: int) -> None:
        super().__init__()
        self.n_actions = n_actions
        self.net = mlp(obs_dim + n_actions, hidden, 1)

    def forward(self, observation: Tensor, action: Tensor) -> Tensor:
        return torch.sigmoid(self.logit(observation, action))

    def logit(self, observation: Tensor, action: Tensor) -> Tensor:
        return self.net(torch.cat([observation, action.to(observation.dtype)], dim=-1))


class GAILAODPolicy(LoadsFromOwnFolder, PreTrainedPolicy):
    config_class = GAILAODConfig
    name = "gail_aod"

    def __init__(self, config: GAILAODConfig, dataset_meta: object | None = None, from_saved: bool = False, **kwargs: object) -> None:
        super().__init__(config)
        config.validate_features()
        self.config = config
        on_features = config.image_key == OBS_IMAGE_FEATURES
        # Trained on per-image features, the policy still carries the (frozen) encoder they came from,
        # so that it runs on raw pixels at evaluation (aod eval, lerobot-eval).
        self.encoder = build_policy_encoder(config, config.freeze_backbone or on_features, from_saved)
        img_dim = self.encoder.dim
        identity_dim = config.identity_dim if config.use_identity else 0
        self.state_index = state_inputs(config.use_pose, config.use_distance)
        self.step_input = ObservationFusion(self.state_index, config.state_embed_dim, identity_dim)
        self.lstm = nn.LSTM(img_dim + config.state_embed_dim + identity_dim, config.lstm_hidden_size, batch_first=True)
        cmg_dim = GFE_DIM if config.uses_cmg else 0
        self.fusion = Fusion(cmg_dim, config.actor_reads_frame)
        frame_dim = img_dim + config.state_embed_dim + identity_dim
        n = config.lstm_hidden_size + (frame_dim if config.actor_reads_frame else 0) + cmg_dim
        outcomes = MoveOutcomes(config.lstm_hidden_size, frame_dim, config.head_hidden_dim, len(MOVES), config) if config.move_outcome_head else None
        gate = DoneFromDistance() if config.done_from_distance else None
        self.actor = ActorHead(n, config.head_hidden_dim, config.n_actions, config.mask_infeasible_actions, outcomes, gate)
        self.critic = CriticHead(n, config.head_hidden_dim)
        self.register_buffer("transition_index", torch.tensor(TRANSITION_STATE, dtype=torch.long), persistent=False)
        if config.discriminator_input == "transition":
            d_obs = 2 * len(TRANSITION_STATE) + 1
        else:
            d_obs = len(self.state_index) + (img_dim if config.discriminator_input == "state+image" else 0)
        self.discriminator = Discriminator(d_obs + int(config.discriminator_absorbing), config.n_actions, config.discriminator_hidden_dim)
        if config.init_from_bc and not from_saved:
            start_as_bc(self, config.init_from_bc)
        if dataset_meta is not None:
            check_dataset(self, dataset_meta)
        self.reset()

    # -- lerobot API ------------------------------------------------------------------------------
    def get_optim_params(self) -> list[nn.Parameter]:
        """The generator's trainable parameters (the discriminator has its own optimiser)."""
        skip = {id(p) for p in self.discriminator.parameters()}
        return [p for p in self.parameters() if p.requires_grad and id(p) not in skip]

    def reset(self) -> None:
        """A new task: the LSTM starts from zero."""
        self._hidden: tuple[Tensor, Tensor] | None = None

    def keep_rows(self, index: Tensor) -> None:
        """Only these batch rows' episodes go on (`eval.batched`): their LSTM state stays."""
        if self._hidden is not None:
            self._hidden = (self._hidden[0][:, index], self._hidden[1][:, index])

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Behaviour cloning over windows: cross-entropy on every real (non-padded) frame."""
        state = batch[OBS_STATE]
        if state.ndim == 2:  # no time axis (window 1 without delta indices): one frame per sample
            batch = {k: (v.unsqueeze(1) if isinstance(v, Tensor) else v) for k, v in batch.items()}
            state = batch[OBS_STATE]
        b, w = state.shape[:2]
        pad = batch.get(f"{OBS_STATE}_is_pad")
        pad = torch.zeros(b, w, dtype=torch.bool, device=state.device) if pad is None else pad.bool()
        # The padding is a prefix (frames before the episode's start): shift each row so that its real
        # frames come first, run the LSTM once from zero, and score only the real positions.
        n_pad = pad.sum(1)
        idx = (torch.arange(w, device=state.device)[None] + n_pad[:, None]).clamp(max=w - 1)
        real = torch.arange(w, device=state.device)[None] < (w - n_pad)[:, None]

        def shifted(x: Tensor) -> Tensor:
            return x.gather(1, idx.view(b, w, *([1] * (x.ndim - 2))).expand(b, w, *x.shape[2:]))

        feats = self.image_features(batch)
        ids = target_ids(batch, (b, w)) if self.config.use_identity else None
        x = self.step_input(shifted(feats), shifted(state), ids)
        n1, _ = self.lstm(x)
        cmg = shifted(batch[OBS_CMG]) if self.config.uses_cmg else None
        logits = self.actor(self.fusion.inputs(n1, x, cmg), shifted(state), veto=False)
        target = shifted(batch[ACTION].long().reshape(b, w, -1))[..., 0]
        ce = F.cross_entropy(logits[real], target[real], reduction="none")
        loss = ce.mean() if reduction == "mean" else ce
        acc = (logits[real].argmax(-1) == target[real]).float().mean().item()
        last = (logits[:, -1] if n_pad.max() == 0 else logits[torch.arange(b), w - 1 - n_pad]).argmax(-1)
        acc_last = (last == target[torch.arange(b), w - 1 - n_pad]).float().mean().item()
        return loss, {"accuracy": acc, "accuracy_last_frame": acc_last}

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: object) -> Tensor:
        return self.select_action(batch).unsqueeze(1)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: object) -> Tensor:
        """(B, 1) int64 actions; the LSTM state carries over to the next call until `reset()`."""
        return self.choose(self.action_scores(batch), batch)

    @torch.no_grad()
    def action_scores(self, batch: dict[str, Tensor]) -> Tensor:
        """(B, n_actions) the actor's logits of one decision (the LSTM steps); `choose` picks from them."""
        return self.step(batch)

    def choose(self, scores: Tensor, batch: dict[str, Tensor]) -> Tensor:
        """`select_action`'s rule over `action_scores`: sampled or greedy, as `action_selection` says."""
        return select_from_logits(scores, self.config.action_selection)

    # -- the networks, one step ----------------------------------------------------------------------
    def image_features(self, batch: dict[str, Tensor]) -> Tensor:
        """Per-image features from the batch when it has them, else the encoder's on its images."""
        if OBS_IMAGE_FEATURES in batch:
            return batch[OBS_IMAGE_FEATURES]
        if OBS_IMAGE not in batch:
            raise AODInputError(f"{self.name}: the batch has neither {OBS_IMAGE} nor {OBS_IMAGE_FEATURES}")
        return self.encoder(batch[OBS_IMAGE])

    def step(self, batch: dict[str, Tensor]) -> Tensor:
        """One step of the generator for a batch of single frames: the actor's logits."""
        state = batch[OBS_STATE]
        ids = target_ids(batch, (state.shape[0],)) if self.config.use_identity else None
        x = self.step_input(self.image_features(batch), state, ids)
        n1, self._hidden = self.lstm(x[:, None], self._hidden)
        cmg = batch.get(OBS_CMG) if self.config.uses_cmg else None
        if self.config.uses_cmg and cmg is None:
            raise AODInputError(f"{self.name} takes the CMG feature ({OBS_CMG}): run it wrapped in the CMG (aod eval --cmg)")
        if self.config.move_outcome_veto and self.actor.outcomes is None:  # set on a loaded policy: say so, never ignore it
            raise AODInputError(f"{self.name}: move_outcome_veto needs the move-outcome head, which only a generator started as a BC with one has")
        return self.actor(self.fusion.inputs(n1[:, 0], x, cmg), state)

    def discriminator_observation(
        self, state: Tensor, image_features: Tensor | None = None, next_state: Tensor | None = None, end: Tensor | None = None
    ) -> Tensor:  # fmt: skip
        """What the discriminator sees besides the action (`discriminator_input`): the state, with the
        image features, or the transition to `next_state` with its `end` flag; then a 0 in the
        absorbing-state column when D has one."""
        kind = self.config.discriminator_input
        if kind == "transition":
            if next_state is None or end is None:
                raise AODInputError(f"{self.name}: discriminator_input='transition' needs the next state and the end flag")
            idx = self.transition_index
            obs = torch.cat([state.index_select(-1, idx), next_state.index_select(-1, idx), end.to(state.dtype).reshape(*state.shape[:-1], 1)], dim=-1)
        else:
            obs = state.index_select(-1, self.step_input.state_index)
            if kind == "state+image":
                obs = torch.cat([obs, image_features.detach()], dim=-1)
        if self.config.discriminator_absorbing:
            obs = torch.cat([obs, torch.zeros_like(obs[..., :1])], dim=-1)
        return obs

    def absorbing_observation(self, n: int) -> tuple[Tensor, Tensor]:
        """`n` copies of the absorbing state (zeros, its flag set) with the null action D pairs it with."""
        if not self.config.discriminator_absorbing:
            raise AODInputError(f"{self.name}: the discriminator has no absorbing-state input (discriminator_absorbing=false)")
        d_in = self.discriminator.net[0].in_features - self.config.n_actions
        obs = torch.zeros(n, d_in)
        obs[:, -1] = 1.0
        return obs, torch.zeros(n, self.config.n_actions)


@torch.no_grad()
def start_as_bc(policy: GAILAODPolicy, folder: str | Path) -> None:
    """Make the generator compute a saved `aod_bc` policy's logits: the BC's state layer (its MEAN_STD
    normaliser folded into the weights, since gail_aod reads the state raw) becomes the state embedding,
    its head the actor's layers on the frame columns, and the columns of N1 and N2 start at zero. The
    encoder is the BC's already (`init_from_bc` names it as the backbone weights)."""
    from lerobot.processor import PolicyProcessorPipeline

    from aod_lerobot.policies.aod_bc.modeling_aod_bc import AODBCPolicy

    folder = Path(folder)
    if not (folder / "config.json").is_file():
        raise AODInputError(f"gail_aod: --policy.init_from_bc={folder} is not a saved policy folder (no config.json)")
    bc = AODBCPolicy.from_pretrained(folder)
    c, bcc = policy.config, bc.config
    wanted = {"history": (bcc.history, 0), "use_image": (bcc.use_image, True), "CMG input": (bc.cmg_mlp is not None, False),
              "target_crop": (getattr(bcc, "target_crop", 0), 0),
              "done_from_distance": (bcc.done_from_distance, bool(c.done_from_distance)),
              "move outcome head": (bc.outcome_head is not None, bool(c.move_outcome_head)),
              "use_pose": (bcc.use_pose, c.use_pose), "use_distance": (bcc.use_distance, c.use_distance), "use_identity": (bcc.use_identity, c.use_identity),
              "state_feature_dim": (bcc.state_feature_dim, c.state_embed_dim), "hidden_dim": (bcc.hidden_dim, c.head_hidden_dim),
              "image_feature_dim": (bcc.image_feature_dim, c.image_feature_dim), "encoder": (bcc.encoder, c.encoder)}  # fmt: skip
    if c.use_identity:
        wanted["identity_dim"] = (bcc.identity_dim, c.identity_dim)
    wrong = [f"{k} {have!r} (gail_aod needs {need!r})" for k, (have, need) in wanted.items() if have != need]
    if wrong:
        raise AODInputError(f"gail_aod: --policy.init_from_bc={folder} cannot start this generator: its " + ", ".join(wrong))
    pre = PolicyProcessorPipeline.from_pretrained(folder, config_filename="policy_preprocessor.json")
    norm = next((s for s in pre.steps if getattr(s, "stats", None) and OBS_STATE in s.stats), None)
    if norm is None:
        raise AODInputError(f"gail_aod: {folder}/policy_preprocessor.json has no normaliser statistics of {OBS_STATE}")
    idx = bc.state_index
    mean = torch.as_tensor(norm.stats[OBS_STATE]["mean"], dtype=torch.float32)[idx]
    std = torch.as_tensor(norm.stats[OBS_STATE]["std"], dtype=torch.float32)[idx]
    # (x - mean) / (std + eps) folded into W x + b. A column constant in the BC's data (std 0) reads 0
    # there, as the BC saw it, instead of a 1e8 weight.
    scale = torch.where(std > 0, 1.0 / (std + norm.eps), torch.zeros_like(std))
    w, b = bc.state_mlp[0].weight, bc.state_mlp[0].bias
    embed = policy.step_input.embed[0]
    embed.weight.copy_(w * scale)
    embed.bias.copy_(b - (w * scale) @ mean)
    if c.use_identity:
        policy.step_input.identity.load_state_dict(bc.identity.state_dict())
    first, n1 = policy.actor.net[0], c.lstm_hidden_size
    frame = bc.head[0].in_features
    first.weight.zero_()
    first.weight[:, n1 : n1 + frame] = bc.head[0].weight
    first.bias.copy_(bc.head[0].bias)
    for mine, theirs in ((policy.actor.net[2], bc.head[3]), (policy.actor.net[4], bc.head[5])):
        mine.load_state_dict(theirs.state_dict())
    if bc.outcome_head is not None:  # it read the BC's features, which are N's frame columns
        policy.actor.outcomes.net.load_state_dict(bc.outcome_head.state_dict())
    if bc.done_head is not None:  # both read the distance in metres: the gate carries over as it is
        policy.actor.done_gate.load_state_dict(bc.done_head.state_dict())


def onehot(action: Tensor, n: int) -> Tensor:
    """(..., 1) or (...) action indices -> (..., n) float one-hot."""
    a = action.long()
    if a.ndim and a.shape[-1] == 1:
        a = a[..., 0]
    return F.one_hot(a, n).float()
