"""Pre/post processors of `aod_reinforce`: lerobot's default chain; every feature's normalisation is the
identity (images are normalised inside the model), so torchrl rollouts and lerobot feed the same numbers."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from aod_lerobot.policies.aod_reinforce.configuration_aod_reinforce import AODReinforceConfig


def make_aod_reinforce_pre_post_processors(
    config: AODReinforceConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
