"""Pre- and post-processing pipelines of the SPIL policy (LeRobot's standard steps + instruction embedding)."""

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines

from lerobot_spil.language import LanguageEmbeddingStep
from lerobot_spil.policies.configuration_hulc_encoder import HULCEncoderConfig


def make_spil_pre_post_processors(
    config: HULCEncoderConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Rename → batch → embed ``task`` (``spil_language_embedding``) → device → normalise; unnormalise → CPU.

    The standard steps keep their registry names, so lerobot-eval's and lerobot-train's overrides
    (``device_processor``, ``rename_observations_processor``, ``normalizer_processor``…) apply. SPIL keeps
    images, robot_obs and actions raw (IDENTITY), so the normaliser passes them through unchanged. ``hulc``
    uses the same pipeline.
    """
    s = make_default_policy_processor_steps(config, dataset_stats, normalizer_device=config.device)
    language = LanguageEmbeddingStep(
        model_name_or_path=config.sentence_model, embedding_dim=config.language_embedding_dim
    )
    return make_policy_processor_pipelines(
        input_steps=[s.rename_observations, s.add_batch_dim, language, s.to_device, s.normalize],
        output_steps=[s.unnormalize, s.to_cpu],
    )
