"""Pre/post processors of `aod_bc`: lerobot's default rename -> batch -> device -> normalize chain.

A frozen encoder's per-image features (`observation.view_features`) are never normalised: at
evaluation the policy computes them from pixels inside the model, after this chain, so features
normalised with the dataset's statistics in training would meet raw ones at test time.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from aod_lerobot.policies.aod_bc.configuration_aod_bc import AODBCConfig
from aod_lerobot.policies.checks import OBS_IMAGE_FEATURES


def make_aod_bc_pre_post_processors(
    config: AODBCConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    if dataset_stats is not None:
        dataset_stats = {k: v for k, v in dataset_stats.items() if k != OBS_IMAGE_FEATURES}
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
