"""The `aod_dqn` policy: Q-values over the 7 actions, a plain or dueling head."""

from __future__ import annotations

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from aod_lerobot.policies.aod_dqn.configuration_aod_dqn import AODDQNConfig
from aod_lerobot.policies.encoders import mlp
from aod_lerobot.policies.online import OnlineRLPolicy


class QHead(nn.Module):
    """Q(s, .): an MLP, or the dueling form Q = V(s) + A(s, .) - mean_a A(s, a)."""

    def __init__(self, n_in: int, hidden: int, n_actions: int, dueling: bool) -> None:
        super().__init__()
        self.dueling = dueling
        self.advantage = mlp(n_in, hidden, n_actions)
        self.value = mlp(n_in, hidden, 1) if dueling else None

    def forward(self, features: Tensor) -> Tensor:
        a = self.advantage(features)
        if self.value is None:
            return a
        return self.value(features) + a - a.mean(dim=-1, keepdim=True)


class AODDQNPolicy(OnlineRLPolicy, PreTrainedPolicy):
    config_class = AODDQNConfig
    name = "aod_dqn"

    def __init__(self, config: AODDQNConfig, dataset_meta: object | None = None, **kwargs: object) -> None:
        super().__init__(config)
        self.config = config
        self.q = QHead(self.build_stream(config), config.hidden_dim, config.n_actions, config.dueling)

    def q_values(self, batch: dict[str, Tensor]) -> Tensor:
        return self.q(self.stream(batch))

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: object) -> Tensor:
        """(B, 1) int64: the greedy action."""
        return self.q_values(batch).argmax(-1, keepdim=True)
