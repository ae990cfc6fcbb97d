"""SPIL's two policies and the HULC baseline; importing registers their configs with LeRobot."""

from lerobot_spil.policies import hulc, skill_prior, spil  # noqa: F401
