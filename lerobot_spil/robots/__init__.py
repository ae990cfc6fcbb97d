"""Deployment through LeRobot's ``Robot`` abstraction (``lerobot-rollout --robot.type=...``).

Importing this package registers, with ``RobotConfig.register_subclass``:

- ``calvin_sim``: the MuJoCo CALVIN scene as a robot (a digital twin to rehearse a deployment);
- ``spil_franka_ee``: a Franka-style arm driven by TCP pose targets through a user-supplied client,

and, with ``ProcessorStepRegistry``, the robot-side action steps of :mod:`.ee_action_processor`.
LeRobot's ``make_robot_from_config`` finds each robot class from its config class name
(``CalvinSimRobotConfig`` -> ``CalvinSimRobot``, ``FrankaEEConfig`` -> ``FrankaEE``) in this package.
"""

from lerobot_spil.robots.calvin_sim_robot import CalvinSimRobot
from lerobot_spil.robots.config_calvin_sim_robot import CalvinSimRobotConfig
from lerobot_spil.robots.config_franka_ee import EECameraConfig, FrankaEEConfig
from lerobot_spil.robots.ee_action_processor import EESafetyConfig, UnsafeActionError, make_ee_action_pipeline
from lerobot_spil.robots.franka_ee import FrankaEE

__all__ = [
    "CalvinSimRobot",
    "CalvinSimRobotConfig",
    "EECameraConfig",
    "EESafetyConfig",
    "FrankaEE",
    "FrankaEEConfig",
    "UnsafeActionError",
    "make_ee_action_pipeline",
]
