"""Environments; importing registers their EnvConfigs with LeRobot."""

from lerobot_spil.envs import calvin  # noqa: F401
