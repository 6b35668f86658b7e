"""Pre/post processors of `aod_bc`: lerobot's default rename -> batch -> device -> normalize chain."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from aod_lerobot.policies.aod_bc.configuration_aod_bc import AODBCConfig


def make_aod_bc_pre_post_processors(
    config: AODBCConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
