"""Prioritized experience replay that runs on the locked stack.

torchrl's `PrioritizedSampler` keeps its priorities in segment trees from torchrl's C++ extension,
and torchrl 0.14.1's extension does not load next to torch 2.11 (an undefined symbol: the wheels
were built against another torch), so `TensorDictPrioritizedReplayBuffer` raises
"SumSegmentTreeFp32 is not available". This is the same proportional scheme (Schaul et al.) as a
torchrl `Sampler` in plain torch: P(i) = p_i^alpha / sum_j p_j^alpha, importance weights
(P(i) / min_j P(j))^-beta as `priority_weight` (which `DQNLoss` reads), new transitions at the largest
priority seen. Sampling is O(buffer size), which is nothing next to a training step at AOD's sizes.
"""

from __future__ import annotations

from typing import Any

import torch
from torchrl.data.replay_buffers.samplers import Sampler


class ProportionalPrioritizedSampler(Sampler):
    def __init__(self, max_size: int, alpha: float = 0.6, beta: float = 0.4, eps: float = 1e-6) -> None:
        super().__init__()
        self.max_size, self.alpha, self.beta, self.eps = max_size, alpha, beta, eps
        self._priority = torch.zeros(max_size, dtype=torch.float64)
        self._max_priority = 1.0

    def sample(self, storage: Any, batch_size: int) -> tuple[torch.Tensor, dict]:
        n = len(storage)
        if n == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        p = self._priority[:n].pow(self.alpha)
        index = torch.multinomial(p / p.sum(), batch_size, replacement=True)
        weight = (p[index] / p.min()).pow(-self.beta).to(torch.float32)
        return index, {"priority_weight": weight}

    def extend(self, index: torch.Tensor) -> None:
        self._priority[torch.as_tensor(index).reshape(-1)] = self._max_priority

    def add(self, index: int) -> None:
        self._priority[index] = self._max_priority

    def update_priority(self, index: torch.Tensor, priority: torch.Tensor, *, storage: Any = None) -> None:
        value = torch.as_tensor(priority, dtype=torch.float64).detach().abs().reshape(-1) + self.eps
        self._priority[torch.as_tensor(index).reshape(-1)] = value
        self._max_priority = max(self._max_priority, float(value.max()))

    def _empty(self) -> None:
        self._priority.zero_()
        self._max_priority = 1.0

    def state_dict(self) -> dict[str, Any]:
        return {"priority": self._priority.clone(), "max_priority": self._max_priority}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._priority = state_dict["priority"].clone()
        self._max_priority = float(state_dict["max_priority"])

    def dumps(self, path: Any) -> None:
        torch.save(self.state_dict(), f"{path}/sampler.pt")

    def loads(self, path: Any) -> None:
        self.load_state_dict(torch.load(f"{path}/sampler.pt"))
