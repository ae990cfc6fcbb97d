"""SPIL stage 1: the skill prior (policy type ``spil_skill_prior``). Importing registers its config."""

from lerobot_spil.policies.skill_prior.configuration_skill_prior import SkillPriorConfig

__all__ = ["SkillPriorConfig"]
