"""Config fields that were renamed, and their old names still read from configs saved before the rename.

draccus refuses a key that is not a field of the config class, so an old ``config.json`` or
``train_config.json`` (read by ``PreTrainedConfig.from_pretrained``, ``lerobot-train --config_path`` /
``--resume``, ``lerobot-eval --policy.path``, and stage 2's recorded stage-1 config) would stop loading. As
LeRobot does for its own retired fields (e.g. ``GrootConfig``), each old name stays a field, ``None`` by default;
the config's ``__post_init__`` calls :func:`apply_renamed_fields`, which moves a given old value onto the new
field (converted where the meaning changed) with a warning, and clears the old one.
"""

import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RenamedField:
    """``old`` is the former name of ``new``; ``convert`` maps an old value to the new field's value."""

    old: str
    new: str
    convert: Callable[[float], float] = float
    meaning: str = ""  # how the old value is read, for the warning (empty: the same value)


def _same(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is b
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def apply_renamed_fields(config, renames: tuple[RenamedField, ...]) -> None:
    """Move each old field's value onto its new field and clear the old one (see the module docstring).

    Raises ``ValueError`` when a config gives an old field and its new field with values that disagree (the new
    field counts as given when it differs from its default).
    """
    defaults = {f.name: f.default for f in dataclasses.fields(config)}
    for rename in renames:
        old_value = getattr(config, rename.old)
        if old_value is None:
            continue
        value = rename.convert(old_value)
        new_value = getattr(config, rename.new)
        what = f"{type(config).__name__}: `{rename.old}` is the old name of `{rename.new}`{rename.meaning}"
        if not _same(new_value, defaults[rename.new]) and not _same(new_value, value):
            raise ValueError(
                f"{what}; got {rename.old}={old_value} (= {rename.new}={value}) and {rename.new}={new_value}. "
                f"Keep only `{rename.new}`"
            )
        logger.warning("%s; reading %s=%s as %s=%s", what, rename.old, old_value, rename.new, value)
        setattr(config, rename.new, value)
        setattr(config, rename.old, None)
