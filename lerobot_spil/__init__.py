"""lerobot-spil: SPIL policies and a MuJoCo CALVIN benchmark as a LeRobot plugin.

Importing this package registers, in LeRobot's own registries:
- policies ``spil_skill_prior`` (stage 1) and ``spil`` (stage 2),
- envs ``calvin`` and ``calvin_a`` … ``calvin_d``,
- robots ``calvin_sim`` and the end-effector arm of ``lerobot_spil.robots``.
"""

from lerobot_spil import envs, policies, robots  # noqa: F401

__version__ = "0.1.0"
