"""Pre- and post-processing of the HULC policy: the same pipeline as SPIL's (LeRobot's standard steps + the
instruction embedding step)."""

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline

from lerobot_spil.policies.spil.processor_spil import make_spil_pre_post_processors

from .configuration_hulc import HULCConfig


def make_hulc_pre_post_processors(
    config: HULCConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Rename → batch → embed ``task`` (``spil_language_embedding``) → device → normalise; unnormalise → CPU:
    SPIL's pipeline, built from the fields both configs share (sentence model, embedding size, device)."""
    return make_spil_pre_post_processors(config, dataset_stats)
