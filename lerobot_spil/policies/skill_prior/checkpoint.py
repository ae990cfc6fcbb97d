"""Reading a stage-1 (``spil_skill_prior``) checkpoint: the folder (local or Hub), its config and the weights of
the skill generator f_θ and base skill locator f_κ that stage 2 freezes.

Every failure names the file or path and what a stage-1 checkpoint folder holds (``config.json`` and
``model.safetensors``, the ``pretrained_model`` folder of a ``lerobot-train --policy.type=spil_skill_prior`` run).
"""

import json
import re
from pathlib import Path

import draccus
from lerobot.configs import PreTrainedConfig
from safetensors.torch import load_file

from .configuration_skill_prior import SkillPriorConfig
from .modeling_skill_prior import BaseSkillLocator, SkillGenerator, SkillPriorPolicy

SKILL_PRIOR_TYPE = SkillPriorPolicy.name
_HUB_ID = re.compile(r"^[A-Za-z0-9][\w.-]*/[\w.-]+$")


def resolve_skill_prior_folder(path: str, revision: str | None = None) -> Path:
    """The local folder of a stage-1 checkpoint given as a folder or a Hub id ``owner/name`` (downloaded)."""
    folder = Path(path).expanduser()
    if folder.is_dir():
        return folder
    if folder.exists():
        raise ValueError(f"skill_prior_path={path!r} is a file; expected a spil_skill_prior checkpoint folder")
    if not _HUB_ID.match(path):
        raise FileNotFoundError(
            f"skill_prior_path={path!r}: no such folder. Expected a stage-1 checkpoint folder holding config.json "
            "and model.safetensors (e.g. outputs/prior/checkpoints/last/pretrained_model) or a Hub id 'owner/name'"
        )
    from huggingface_hub import snapshot_download

    try:
        return Path(snapshot_download(path, revision=revision, allow_patterns=["config.json", "model.safetensors"]))
    except Exception as e:  # offline, missing repo, auth: all mean the same thing to the user
        raise FileNotFoundError(
            f"skill_prior_path={path!r}: not a local folder, and downloading it from the Hub failed ({e})"
        ) from e


def read_skill_prior_config(folder: Path) -> SkillPriorConfig:
    """The stage-1 config of a checkpoint folder; a clear error for a missing file or another policy type."""
    config_file = folder / "config.json"
    if not config_file.is_file():
        raise FileNotFoundError(f"{config_file}: missing; a spil_skill_prior checkpoint folder holds config.json")
    with open(config_file, encoding="utf-8") as f:
        raw = json.load(f)
    if raw.get("type") != SKILL_PRIOR_TYPE:
        raise ValueError(
            f"{config_file}: policy type {raw.get('type')!r}, expected {SKILL_PRIOR_TYPE!r} (a SPIL stage-1 "
            "checkpoint, trained with lerobot-train --policy.type=spil_skill_prior)"
        )
    return skill_prior_config_from_dict(raw)


def skill_prior_config_from_dict(raw: dict) -> SkillPriorConfig:
    """A stage-1 config from its JSON form (a checkpoint's config.json, or the copy a stage-2 config records)."""
    config = draccus.decode(PreTrainedConfig, raw)
    if not isinstance(config, SkillPriorConfig):
        raise ValueError(f"stored skill prior config has type {raw.get('type')!r}, expected {SKILL_PRIOR_TYPE!r}")
    return config


def skill_prior_config_to_dict(config: SkillPriorConfig) -> dict:
    """The JSON form of a stage-1 config (inverse of :func:`skill_prior_config_from_dict`)."""
    return draccus.encode(config, PreTrainedConfig)


def load_skill_networks(folder: Path, config: SkillPriorConfig) -> tuple[SkillGenerator, BaseSkillLocator]:
    """f_θ and f_κ with the weights of the checkpoint folder, strictly: every weight must be present and fit."""
    weights_file = folder / "model.safetensors"
    if not weights_file.is_file():
        raise FileNotFoundError(f"{weights_file}: missing; the stage-1 checkpoint has no weights")
    from safetensors import SafetensorError

    try:
        state = load_file(str(weights_file))
    except (SafetensorError, OSError) as e:
        raise ValueError(
            f"{weights_file}: cannot be read as safetensors ({e}); expected the weights of the stage-1 checkpoint "
            "(the file is truncated or corrupt: copy it again, or retrain stage 1)"
        ) from e
    generator, locator = SkillGenerator(config), BaseSkillLocator(config)
    for module, prefix in ((generator, "model.generator."), (locator, "model.locator.")):
        sub = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
        try:
            module.load_state_dict(sub, strict=True)
        except RuntimeError as e:
            raise ValueError(f"{weights_file}: weights under {prefix!r} do not fit the stage-1 config: {e}") from e
    return generator, locator
