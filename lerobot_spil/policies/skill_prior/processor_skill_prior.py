"""Pre/post-processing pipelines of the skill prior: LeRobot's default steps, normalisation IDENTITY.

The generator's output space must be the raw rel-action space and the frame conversion needs the raw
robot_obs Euler angles, so ``observation.state`` and ``action`` pass through the normaliser unchanged
(``SkillPriorConfig.normalization_mapping``). The standard registered steps are kept so that
``lerobot-train``/``lerobot-eval`` overrides (device, renames, normaliser stats) find them.
"""

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from .configuration_skill_prior import SkillPriorConfig


def make_spil_skill_prior_pre_post_processors(
    config: SkillPriorConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Rename → batch → device → normalise (identity) / unnormalise (identity) → CPU."""
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
