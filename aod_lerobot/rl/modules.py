"""A lerobot policy's own `nn.Module`s as torchrl modules, so that torchrl trains exactly what
`save_pretrained` writes (no copies of the weights).

For `gail_aod`: [image encoder ->] ObservationFusion -> torchrl `LSTMModule` (over the policy's `nn.LSTM`,
its hidden state carried in the tensordict and reset by `is_init`) -> Fusion with the CMG stream (and the
frame's own stream, `actor_reads_frame`) ->
a `ProbabilisticActor` over a categorical of the actor head's logits, and a value module over the
critic head.
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule as Mod
from tensordict.nn import TensorDictSequential as Seq
from torch import nn
from torch.distributions import Categorical
from torchrl.modules import LSTMModule, ProbabilisticActor, QValueActor

from aod_lerobot.policies.encoders import OBS_TARGET_ID
from aod_lerobot.policies.gail_aod.configuration_gail_aod import OBS_CMG, OBS_IMAGE, OBS_IMAGE_FEATURES, OBS_STATE
from aod_lerobot.policies.gail_aod.modeling_gail_aod import GAILAODPolicy

RECURRENT_KEYS = ("recurrent_state_h", "recurrent_state_c")


def generator_trunk(policy: GAILAODPolicy, from_features: bool) -> tuple[Seq, LSTMModule]:
    """Observation -> N (eq. 4), and the LSTM module whose primer the env needs. `from_features`: the
    env supplies per-image features (a frozen encoder's, cached); else the encoder runs on images."""
    mods = []
    if not from_features:
        mods.append(Mod(policy.encoder, in_keys=[OBS_IMAGE], out_keys=[OBS_IMAGE_FEATURES]))
    identity = [OBS_TARGET_ID] if policy.config.use_identity else []
    mods.append(Mod(policy.step_input, in_keys=[OBS_IMAGE_FEATURES, OBS_STATE, *identity], out_keys=["lstm_input"]))
    lstm = LSTMModule(lstm=policy.lstm, in_keys=["lstm_input", *RECURRENT_KEYS], out_keys=["n1", *(("next", k) for k in RECURRENT_KEYS)])
    mods.append(lstm)
    streams = ["n1", *(["lstm_input"] if policy.config.actor_reads_frame else []), *([OBS_CMG] if policy.config.uses_cmg else [])]
    mods.append(Mod(policy.fusion, in_keys=streams, out_keys=["features"]))
    return Seq(*mods), lstm


def actor_critic(policy: GAILAODPolicy, action_spec: object, from_features: bool) -> tuple[ProbabilisticActor, Seq, LSTMModule]:
    """(actor, critic, lstm): the actor samples from Categorical(logits) and returns its log-prob; the
    critic writes the trunk's "features" beside "state_value"."""
    trunk, lstm = generator_trunk(policy, from_features)
    actor = ProbabilisticActor(
        Seq(trunk, Mod(policy.actor, in_keys=["features", OBS_STATE], out_keys=["logits"])),
        in_keys=["logits"], out_keys=["action"], spec=action_spec, distribution_class=Categorical, return_log_prob=True,
    )  # fmt: skip
    critic = Seq(trunk, Mod(policy.critic, in_keys=["features"], out_keys=["state_value"]))
    return actor, critic, lstm


def critic_head(policy: GAILAODPolicy) -> Mod:
    """The critic head alone, over the trunk's features already in the tensordict."""
    return Mod(policy.critic, in_keys=["features"], out_keys=["state_value"])


def discriminator_module(policy: GAILAODPolicy) -> Mod:
    """D over (observation, one-hot action) -> "d_logits" (a probability: torchrl's GAILLoss reads it so)."""
    return Mod(policy.discriminator, in_keys=["observation", "action"], out_keys=["d_logits"])


class PixelsToImage(nn.Module):
    """(..., H, W, 3) uint8 pixels (as the replay buffers keep them) -> (..., 3, H, W) floats in [0, 1],
    what lerobot's `preprocess_observation` hands a policy."""

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        return pixels.movedim(-1, -3).float() / 255.0


def observation_trunk(policy: object, from_features: bool) -> Seq:
    """uint8 pixels (or cached per-image features) + state -> "features", over the policy's encoder
    and fusion (the deep-RL baselines)."""
    mods = []
    if not from_features:
        mods += [Mod(PixelsToImage(), in_keys=["pixels"], out_keys=[OBS_IMAGE]), Mod(policy.encoder, in_keys=[OBS_IMAGE], out_keys=[OBS_IMAGE_FEATURES])]
    mods.append(Mod(policy.fusion, in_keys=[OBS_IMAGE_FEATURES, OBS_STATE], out_keys=["features"]))
    return Seq(*mods)


def q_value_actor(policy: object, action_spec: object, from_features: bool) -> QValueActor:
    """A torchrl `QValueActor` over an `aod_dqn` policy's Q head (greedy action, "action_value")."""
    net = Seq(observation_trunk(policy, from_features), Mod(policy.q, in_keys=["features"], out_keys=["action_value"]))
    return QValueActor(net, in_keys=net.in_keys, spec=action_spec)


def policy_and_baseline(policy: object, action_spec: object, from_features: bool) -> tuple[ProbabilisticActor, Seq]:
    """(actor, critic) over an `aod_reinforce` policy's heads."""
    trunk = observation_trunk(policy, from_features)
    actor = ProbabilisticActor(
        Seq(trunk, Mod(policy.actor, in_keys=["features"], out_keys=["logits"])),
        in_keys=["logits"], out_keys=["action"], spec=action_spec, distribution_class=Categorical, return_log_prob=True,
    )  # fmt: skip
    return actor, Seq(trunk, Mod(policy.critic, in_keys=["features"], out_keys=["state_value"]))


# -- behaviour policies of DAgger -------------------------------------------------------------------------
BC_FRAMES, BC_ACTIONS = "bc_frames", "bc_past_actions"


class _BCLogits(nn.Module):
    """An `aod_bc` policy's logits from the env's keys, one frame (no history), through its own
    preprocessor (it normalises the state with the dataset's statistics, as at evaluation)."""

    def __init__(self, policy: nn.Module, keys: list[str], preprocessor: object) -> None:
        super().__init__()
        self.policy, self.keys, self.preprocessor = policy, keys, preprocessor

    def forward(self, *values: torch.Tensor) -> torch.Tensor:
        return self.policy.logits(self.preprocessor(dict(zip(self.keys, values, strict=True))))


class _BCHistoryLogits(nn.Module):
    """An `aod_bc` policy with `history` h: its logits from the current frame and the h frames and
    actions before it (kept in the tensordict as a recurrent state, zero at a task's start, as
    `select_action` keeps them)."""

    def __init__(self, policy: nn.Module, keys: list[str], preprocessor: object) -> None:
        super().__init__()
        self.policy, self.keys, self.preprocessor = policy, keys, preprocessor

    def forward(self, past_frames: torch.Tensor, past_actions: torch.Tensor, *values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        batch = self.preprocessor(dict(zip(self.keys, values, strict=True)))
        current = self.policy.frame_features(batch)
        frames = torch.cat([past_frames, current[:, None]], dim=1)
        return self.policy._head(frames, past_actions, batch), current


class _PushHistory(nn.Module):
    """The frame just seen and the action just taken, appended to the history (the oldest dropped)."""

    def __init__(self, n_actions: int) -> None:
        super().__init__()
        self.n_actions = n_actions

    def forward(self, past_frames: torch.Tensor, past_actions: torch.Tensor, current: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        onehot = torch.nn.functional.one_hot(action.long().reshape(-1), self.n_actions).to(past_actions.dtype)
        return torch.cat([past_frames[:, 1:], current[:, None]], 1), torch.cat([past_actions[:, 1:], onehot[:, None]], 1)


class _Mixture(nn.Module):
    """DAgger's beta-mixture: the expert's action with probability beta (where the expert has one),
    else the policy's greedy action."""

    def __init__(self) -> None:
        super().__init__()
        self.beta = 1.0

    def forward(self, logits: torch.Tensor, expert_action: torch.Tensor) -> torch.Tensor:
        own = logits.argmax(-1)
        expert = expert_action.reshape(own.shape)
        take = (torch.rand(own.shape) < self.beta) & (expert >= 0)
        return torch.where(take, expert, own)


def dagger_actor(policy: nn.Module, preprocessor: object, from_features: bool) -> tuple[Seq, _Mixture, list]:
    """(actor, its mixture, the env's primers): the policy's logits ("logits", "policy_action"), then
    the executed action. `gail_aod` carries its LSTM state, `aod_bc` with `history` its past frames and
    actions, as recurrent states in the tensordict (`primers` resets them at every task's start)."""
    from torchrl.data import Unbounded
    from torchrl.envs import TensorDictPrimer

    mixture = _Mixture()
    greedy = Mod(lambda logits: logits.argmax(-1), in_keys=["logits"], out_keys=["policy_action"])
    mix = Mod(mixture, in_keys=["logits", "expert_action"], out_keys=["action"])
    if policy.name == "gail_aod":
        trunk, lstm = generator_trunk(policy, from_features)
        head = Mod(policy.actor, in_keys=["features", OBS_STATE], out_keys=["logits"])
        return Seq(trunk, head, greedy, mix), mixture, [lstm.make_tensordict_primer()]
    cfg = policy.config
    keys = [OBS_IMAGE_FEATURES if from_features else OBS_IMAGE, OBS_STATE]
    keys += [OBS_CMG] if cfg.uses_cmg else []
    keys += [OBS_TARGET_ID] if cfg.use_identity else []
    if cfg.history == 0:
        return Seq(Mod(_BCLogits(policy, keys, preprocessor), in_keys=keys, out_keys=["logits"]), greedy, mix), mixture, []
    h = cfg.history
    width = policy.image_dim + cfg.state_feature_dim
    logits = Mod(_BCHistoryLogits(policy, keys, preprocessor), in_keys=[BC_FRAMES, BC_ACTIONS, *keys], out_keys=["logits", "bc_current"])
    push = Mod(_PushHistory(cfg.n_actions), in_keys=[BC_FRAMES, BC_ACTIONS, "bc_current", "action"],
               out_keys=[("next", BC_FRAMES), ("next", BC_ACTIONS)])  # fmt: skip
    primer = TensorDictPrimer({BC_FRAMES: Unbounded(shape=(h, width)), BC_ACTIONS: Unbounded(shape=(h, cfg.n_actions))}, expand_specs=True)
    return Seq(logits, greedy, mix, push), mixture, [primer]
