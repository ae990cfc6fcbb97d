"""Shared by the deployment tests and ``benchmarks/bench_control_loop.py``: a tiny, deterministic SPIL checkpoint.

The checkpoint is a normal LeRobot one (``config.json``, ``model.safetensors``, ``policy_preprocessor.json``,
``policy_postprocessor.json``), built with the real stage-1 and stage-2 classes and saved with
``save_pretrained``; its networks are small so that CPU inference is fast, and random (untrained): the
deployment tests check plumbing (what reaches the policy and the simulator), not skill.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import torch
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_spil.datasets.schema import (
    ACTION,
    ACTION_DIM,
    GRIPPER_IMAGE,
    GRIPPER_SHAPE,
    ROBOT_OBS_DIM,
    STATE,
    STATIC_IMAGE,
    STATIC_SHAPE,
)

TINY_SPIL = dict(
    visual_features=8, goal_hidden_dim=16, latent_goal_dim=8, plan_transformer_heads=2, plan_transformer_layers=1,
    plan_transformer_feedforward=16, plan_sequence_features=16, plan_proposal_hidden_dim=16, plan_proposal_layers=1,
    plan_categoricals=4, plan_classes=4, clip_projection_dim=8, skill_selector_hidden_dim=16, skill_selector_layers=1,
    base_skill_selector_hidden_dim=16, base_skill_selector_layers=1, language_encoder_hidden_dim=16,
    language_encoder_dim=8,
)  # fmt: skip
TINY_PRIOR = dict(encoder_hidden_dim=16, decoder_hidden_dim=16, locator_hidden_dim=8)


def build_tiny_spil_checkpoint(
    root: Path,
    seed: int = 0,
    paper_size: bool = False,
    cache_sentences: tuple[str, ...] = (),
    **spil_overrides,
) -> Path:
    """Stage 1 (random) -> stage 2 (random, ``plan_sampling="mode"`` so inference is deterministic) -> folder.

    ``paper_size=True`` keeps the configs' defaults (the paper's network sizes) instead of tiny ones, for
    timing the real model. ``cache_sentences`` are embedded into the preprocessor's saved sentence cache, as a
    trained checkpoint holds its training instructions: rollouts with them never load the sentence model.
    """
    from lerobot_spil.policies.skill_prior.configuration_skill_prior import SkillPriorConfig
    from lerobot_spil.policies.skill_prior.modeling_skill_prior import SkillPriorPolicy
    from lerobot_spil.policies.spil.configuration_spil import SPILConfig
    from lerobot_spil.policies.spil.modeling_spil import SPILPolicy
    from lerobot_spil.policies.spil.processor_spil import make_spil_pre_post_processors

    torch.manual_seed(seed)
    root = Path(root)
    state = PolicyFeature(type=FeatureType.STATE, shape=(ROBOT_OBS_DIM,))
    action = PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,))
    prior_cfg = SkillPriorConfig(device="cpu", **({} if paper_size else TINY_PRIOR))
    prior_cfg.input_features, prior_cfg.output_features = {STATE: state}, {ACTION: action}
    SkillPriorPolicy(prior_cfg).save_pretrained(root / "prior")

    cfg = SPILConfig(
        device="cpu",
        skill_prior_path=str(root / "prior"),
        plan_sampling="mode",
        **{**({} if paper_size else TINY_SPIL), **spil_overrides},
    )
    cfg.input_features = {
        STATIC_IMAGE: PolicyFeature(type=FeatureType.VISUAL, shape=(3, *STATIC_SHAPE[:2])),
        GRIPPER_IMAGE: PolicyFeature(type=FeatureType.VISUAL, shape=(3, *GRIPPER_SHAPE[:2])),
        STATE: state,
    }
    cfg.output_features = {ACTION: action}
    policy = SPILPolicy(cfg)
    out = root / "spil"
    policy.save_pretrained(out)
    pre, post = make_spil_pre_post_processors(cfg, dataset_stats=None)
    if cache_sentences:
        language = next(step for step in pre.steps if hasattr(step, "embedder"))
        language.embedder(list(cache_sentences))
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out


def lerobot_env() -> dict[str, str]:
    """Environment for LeRobot console commands in a subprocess: offline, headless, 2 threads."""
    env = {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "WANDB_MODE": "disabled",
        "OMP_NUM_THREADS": "2",
        "MUJOCO_GL": "egl",
    }
    env["PYOPENGL_PLATFORM"] = "egl"
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    return env


def console(name: str) -> str:
    return shutil.which(name, path=lerobot_env()["PATH"]) or str(Path(sys.executable).parent / name)


def run_console(args: list[str], timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [console(args[0]), *args[1:]], env=lerobot_env(), capture_output=True, text=True, timeout=timeout
    )
