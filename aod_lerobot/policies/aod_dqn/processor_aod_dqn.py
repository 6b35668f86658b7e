"""Pre/post processors of `aod_dqn`: lerobot's default chain; every feature's normalisation is the
identity (images are normalised inside the model), so torchrl rollouts and lerobot feed the same numbers."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from aod_lerobot.policies.aod_dqn.configuration_aod_dqn import AODDQNConfig


def make_aod_dqn_pre_post_processors(
    config: AODDQNConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
