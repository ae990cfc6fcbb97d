"""The narrow interface between the ``spil_franka_ee`` robot and a user's arm driver.

A driver (franka_ros/libfranka, Polymetis, deoxys, a vendor SDK, …) is wrapped in a small object with five
methods (:class:`EEArmClient`): pose target in, joint state + TCP pose + camera frames out. The robot is told
where to find it by ``--robot.client_factory=module:callable``; the callable receives the robot config and
returns the client. Everything else (CALVIN state layout, action pipeline, safety limits, image resizing)
is on the LeRobot side and tested against :class:`~lerobot_spil.robots.fake_ee_arm_client.FakeEEArmClient`.

Frames: the client speaks in the arm's *base* frame; the robot converts to CALVIN's world frame with
``base_position`` (CALVIN's Panda base sits at (-0.34, -0.46, 0.24) with identity orientation).
"""

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np


@dataclass
class ArmState:
    """One reading of the arm (base frame)."""

    joint_positions: np.ndarray  # (7,) rad
    tcp_position: np.ndarray  # (3,) m; the TCP is CALVIN's: 0.14 m beyond the Franka hand flange frame
    tcp_quaternion: np.ndarray  # (4,) w, x, y, z
    gripper_width: float  # m, opening between the fingers


@dataclass
class EEPoseTarget:
    """One command to the arm (base frame). Sent only after every safety check passed."""

    position: np.ndarray  # (3,) m
    quaternion: np.ndarray  # (4,) w, x, y, z
    gripper_width: float  # m: the opening to move to (open), or to grasp at (close)
    gripper_close: bool  # True: grasp (apply force); False: open to gripper_width


@runtime_checkable
class EEArmClient(Protocol):
    def connect(self) -> None:
        """Open the connection; the arm should hold its pose afterwards."""

    def disconnect(self) -> None:
        """Stop streaming targets and release the connection."""

    def read_state(self) -> ArmState:
        """Latest joint positions, TCP pose and gripper width."""

    def read_cameras(self) -> dict[str, np.ndarray]:
        """Latest frame of every camera, ``name -> (H, W, 3) uint8 RGB``, any resolution."""

    def send_target(self, target: EEPoseTarget) -> None:
        """Track this Cartesian target (e.g. with an impedance controller) until the next one."""


def load_client_factory(spec: str) -> Callable[[Any], EEArmClient]:
    """Resolve ``"package.module:callable"`` to the callable (a class or a function taking the config)."""
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"client_factory={spec!r} must look like 'package.module:callable'")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise ImportError(f"client_factory={spec!r}: cannot import module {module_name!r}: {e}") from e
    factory = module
    for part in attr.split("."):
        if not hasattr(factory, part):
            raise AttributeError(f"client_factory={spec!r}: {module_name!r} has no attribute {attr!r}")
        factory = getattr(factory, part)
    if not callable(factory):
        raise TypeError(f"client_factory={spec!r} is not callable")
    return factory


def make_client(spec: str, config: Any) -> EEArmClient:
    client = load_client_factory(spec)(config)
    missing = [
        m
        for m in ("connect", "disconnect", "read_state", "read_cameras", "send_target")
        if not callable(getattr(client, m, None))
    ]
    if missing:
        raise TypeError(
            f"client_factory={spec!r} returned {type(client).__name__}, which lacks {missing} (see EEArmClient)"
        )
    return client
