"""The `aod_dqn` policy: Q-values over the 7 actions, a plain or dueling head."""

from __future__ import annotations

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from aod_lerobot.avdb.state import FEASIBLE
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

    def __init__(self, config: AODDQNConfig, dataset_meta: object | None = None, from_saved: bool = False, **kwargs: object) -> None:
        super().__init__(config)
        self.config = config
        self.q = QHead(self.build_stream(config, from_saved), config.hidden_dim, config.n_actions, config.dueling)
        self._explore = torch.Generator().manual_seed(0)  # the evaluation's exploration: its own stream, the same every run

    def q_values(self, batch: dict[str, Tensor]) -> Tensor:
        return self.q(self.stream(batch))

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: object) -> Tensor:
        """(B, 1) int64: the greedy action, or with probability `eval_epsilon` a random feasible move."""
        return self.choose(self.action_scores(batch), batch)

    @torch.no_grad()
    def action_scores(self, batch: dict[str, Tensor]) -> Tensor:
        """(B, n_actions) the Q-values; `choose` picks from them."""
        return self.q_values(batch)

    def choose(self, scores: Tensor, batch: dict[str, Tensor]) -> Tensor:
        """`select_action`'s rule over `action_scores`: greedy, or with probability `eval_epsilon` a random feasible move."""
        greedy = scores.argmax(-1, keepdim=True)
        eps = self.config.eval_epsilon
        if eps <= 0:
            return greedy
        feasible = batch["observation.state"][..., FEASIBLE] > 0.5
        weights = feasible.float() + (~feasible.any(-1, keepdim=True)).float()  # no feasible move: any move
        move = torch.multinomial(weights, 1, generator=self._explore)
        explore = torch.rand(greedy.shape, generator=self._explore) < eps
        return torch.where(explore, move, greedy)
