"""The `aod_reinforce` policy: a categorical policy and its REINFORCE baseline."""

from __future__ import annotations

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor

from aod_lerobot.policies.aod_reinforce.configuration_aod_reinforce import AODReinforceConfig
from aod_lerobot.policies.encoders import mlp, select_from_logits
from aod_lerobot.policies.online import OnlineRLPolicy


class AODReinforcePolicy(OnlineRLPolicy, PreTrainedPolicy):
    config_class = AODReinforceConfig
    name = "aod_reinforce"

    def __init__(self, config: AODReinforceConfig, dataset_meta: object | None = None, from_saved: bool = False, **kwargs: object) -> None:
        super().__init__(config)
        self.config = config
        n = self.build_stream(config, from_saved)
        self.actor = mlp(n, config.hidden_dim, config.n_actions)
        self.critic = mlp(n, config.hidden_dim, 1)

    def logits(self, batch: dict[str, Tensor]) -> Tensor:
        return self.actor(self.stream(batch))

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: object) -> Tensor:
        return self.choose(self.action_scores(batch), batch)

    @torch.no_grad()
    def action_scores(self, batch: dict[str, Tensor]) -> Tensor:
        """(B, n_actions) the actor's logits; `choose` picks from them."""
        return self.logits(batch)

    def choose(self, scores: Tensor, batch: dict[str, Tensor]) -> Tensor:
        """`select_action`'s rule over `action_scores`: sampled or greedy, as `action_selection` says."""
        return select_from_logits(scores, self.config.action_selection)
