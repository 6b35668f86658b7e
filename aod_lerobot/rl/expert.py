"""The expert data of a LeRobot dataset as every `aod train` loop reads it, loaded into memory once
(`datasets.windows.InMemoryFrames`):

- windows of the policy's own delta indices, the batches stock `lerobot-train` would give it, for
  behaviour cloning (GAIL-AOD's warm start and BC term, DAgger's initial data);
- transitions (state, action, next state, end flag) for the discriminator, with one absorbing state
  per episode when the discriminator has that input.

Batches are drawn from a generator seeded by (seed, step, stream), so a resumed run draws what an
uninterrupted one draws.
"""

from __future__ import annotations

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from aod_lerobot.datasets.windows import InMemoryFrames, delta_indices
from aod_lerobot.errors import AODInputError

OBS_STATE = "observation.state"
OBS_VIEW_FEATURES = "observation.view_features"
# Streams of the (seed, step, stream) generators: each use of the expert data draws its own numbers.
WARM_START, BC_TERM, DISCRIMINATOR = 0, 1, 2


def step_generator(seed: int, step: int, stream: int) -> torch.Generator:
    return torch.Generator().manual_seed(int(np.random.SeedSequence([seed, step, stream]).generate_state(1)[0]))


class ExpertData:
    def __init__(self, dataset: LeRobotDataset, policy: object, preprocessor: object | None = None) -> None:
        wanted = [k for k in policy.config.input_features if k in dataset.meta.features]
        if "action" not in dataset.meta.features:
            raise AODInputError(f"dataset {dataset.root}: no 'action' feature (not an expert dataset of `aod dataset export`)")
        self.dataset = dataset
        self.frames = InMemoryFrames(dataset, [*wanted, "action"])
        self.deltas = delta_indices(policy.config, self.frames.keys)
        self.preprocessor = preprocessor
        f = self.frames
        self.end = f.absolute == f.end - 1  # an episode's last frame: its `done`
        self.next_row = f.row_of[torch.where(self.end, f.absolute, f.absolute + 1)]
        self.episodes = int(self.end.sum())

    def __len__(self) -> int:
        return len(self.frames)

    # -- behaviour cloning ---------------------------------------------------------------------
    def windows(self, rows: torch.Tensor) -> dict:
        """The policy's batch of the frames `rows` (windows, padding masks, task strings), preprocessed."""
        batch = self.frames.batch(rows, self.deltas)
        return self.preprocessor(batch) if self.preprocessor is not None else batch

    def sample_windows(self, n: int, seed: int, step: int, stream: int = BC_TERM) -> dict:
        return self.windows(torch.randint(len(self), (n,), generator=step_generator(seed, step, stream)))

    # -- the discriminator ---------------------------------------------------------------------
    def discriminator_pool(self, policy: object) -> tuple[torch.Tensor, torch.Tensor]:
        """(observations, one-hot actions) of every expert transition as D sees them, plus one
        absorbing state per episode when D has that input."""
        from aod_lerobot.policies.gail_aod.modeling_gail_aod import onehot

        cols = self.frames.columns
        state = cols[OBS_STATE].float()
        feats = cols[OBS_VIEW_FEATURES].float() if OBS_VIEW_FEATURES in cols else None
        if policy.config.discriminator_input == "state+image" and feats is None:
            feats = self._encode(policy)
        with torch.no_grad():
            obs = policy.discriminator_observation(state, feats, state[self.next_row], self.end)
        act = onehot(cols["action"], policy.config.n_actions)
        if policy.config.discriminator_absorbing:
            a_obs, a_act = policy.absorbing_observation(self.episodes)
            obs, act = torch.cat([obs, a_obs]), torch.cat([act, a_act])
        return obs, act

    @torch.no_grad()
    def _encode(self, policy: object) -> torch.Tensor:
        """The frozen encoder's features of the dataset's images (a dataset without per-image features)."""
        key = "observation.image"
        if key not in self.dataset.meta.features:
            raise AODInputError(f"dataset {self.dataset.root}: discriminator_input='state+image' needs {OBS_VIEW_FEATURES} or {key}")
        images = self.dataset.hf_dataset.select_columns([key]).with_format("torch")
        out = []
        for a in range(0, len(images), 256):
            batch = images[a : a + 256][key].float()
            batch = batch.permute(0, 3, 1, 2) if batch.shape[-1] == 3 else batch
            out.append(policy.encoder(batch / 255.0 if batch.max() > 1.5 else batch))
        return torch.cat(out)
