"""A lerobot policy's own `nn.Module`s as torchrl modules, so that torchrl trains exactly what
`save_pretrained` writes (no copies of the weights).

For `gail_aod`: [image encoder ->] ObservationFusion -> torchrl `LSTMModule` (over the policy's `nn.LSTM`,
its hidden state carried in the tensordict and reset by `is_init`) -> Fusion with the CMG stream ->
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
    mods.append(Mod(policy.fusion, in_keys=["n1", OBS_CMG] if policy.config.uses_cmg else ["n1"], out_keys=["features"]))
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
