"""SPIL's two policies; importing registers their configs with LeRobot."""

from lerobot_spil.policies import skill_prior, spil  # noqa: F401
