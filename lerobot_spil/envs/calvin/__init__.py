"""MuJoCo CALVIN benchmark: simulator, task oracle, instructions, LH-MTLC chains and the LeRobot env types.

Importing this package registers the ``EnvConfig`` types ``calvin`` and ``calvin_a`` … ``calvin_d`` with LeRobot
(the simulator itself is only built when an env is reset).
"""

from lerobot_spil.envs.calvin.configuration_calvin import (  # noqa: F401  (registers the env types)
    CalvinAEnvConfig,
    CalvinBEnvConfig,
    CalvinCEnvConfig,
    CalvinDEnvConfig,
    CalvinEnvConfig,
)
