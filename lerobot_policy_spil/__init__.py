"""Plugin entry point that LeRobot imports by distribution name (see pyproject.toml)."""

import lerobot_spil  # noqa: F401  (registers the SPIL policies, CALVIN envs and robots)
