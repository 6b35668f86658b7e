"""Pre/post processors of `gail_aod`: lerobot's default rename -> batch -> device -> normalize chain.

Its normalisation mapping is the identity for every feature (images are normalised inside the model,
the state is already in [0, 1] or a flag, actions are class indices), so the lerobot path and
torchrl's rollouts hand the networks the same tensors.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from aod_lerobot.policies.gail_aod.configuration_gail_aod import GAILAODConfig


def make_gail_aod_pre_post_processors(
    config: GAILAODConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
