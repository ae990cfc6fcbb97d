"""``spil_franka_ee``: a real Franka-style arm as a LeRobot ``Robot``, for SPIL's relative TCP actions.

Data flow of one control tick (``lerobot-rollout``):

    client.read_state() + read_cameras() -> get_observation(): 15-D CALVIN robot_obs (world frame) + frames
    policy -> {x.vel … gripper.vel} -> send_action():
        ee action pipeline (validate -> scale -> accumulate -> safety limits -> gripper)   [robot side]
        -> world -> base frame, Euler -> quaternion -> client.send_target(EEPoseTarget)

The pipeline lives inside the robot (LeRobot's rollout passes an identity robot-action processor), so the
same safety checks run whatever command drives the arm. A refused action raises
:class:`~lerobot_spil.robots.ee_action_processor.UnsafeActionError` and nothing reaches the client.
"""

import logging
from functools import cached_property
from typing import Any

import cv2
import numpy as np
from lerobot.robots import Robot
from lerobot.utils.errors import DeviceAlreadyConnectedError, DeviceNotConnectedError
from scipy.spatial.transform import Rotation

from lerobot_spil.robots.config_franka_ee import FrankaEEConfig
from lerobot_spil.robots.ee_action_processor import (
    EETargetCommander,
    load_ee_action_pipeline,
    make_ee_action_pipeline,
)
from lerobot_spil.robots.ee_arm_client import ArmState, EEArmClient, EEPoseTarget, make_client
from lerobot_spil.robots.robot_features import (
    REL_ACTION_KEYS,
    STATE_KEYS,
    is_state_target,
    rel_action_to_features,
    state_target_to_rel_action,
)

logger = logging.getLogger(__name__)


def fit_frame(frame: np.ndarray, height: int, width: int) -> np.ndarray:
    """Centre-crop ``frame`` to the aspect ratio of ``height × width``, then resize (area interpolation)."""
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"camera frame has shape {frame.shape} dtype {frame.dtype}, expected (H, W, 3) uint8")
    h, w = frame.shape[:2]
    target_aspect = width / height
    if w / h > target_aspect:  # too wide: crop columns
        new_w = max(1, round(h * target_aspect))
        x0 = (w - new_w) // 2
        frame = frame[:, x0 : x0 + new_w]
    elif w / h < target_aspect:  # too tall: crop rows
        new_h = max(1, round(w / target_aspect))
        y0 = (h - new_h) // 2
        frame = frame[y0 : y0 + new_h]
    if frame.shape[:2] != (height, width):
        frame = cv2.resize(frame, (width, height), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(frame)


class FrankaEE(Robot):
    """LeRobot robot for a Cartesian-controlled 7-DoF arm behind an :class:`EEArmClient`."""

    config_class = FrankaEEConfig
    name = "spil_franka_ee"

    def __init__(self, config: FrankaEEConfig):
        super().__init__(config)
        self.config = config
        self.base_position = np.asarray(config.base_position, dtype=float)
        if config.action_pipeline_path:
            pipeline = load_ee_action_pipeline(config.action_pipeline_path)
        else:
            pipeline = make_ee_action_pipeline(config.safety)
        self.commander = EETargetCommander(pipeline)
        self.client: EEArmClient | None = None
        self._gripper_action = float(config.initial_gripper_action)

    # ------------------------------------------------------------------ features
    @cached_property
    def observation_features(self) -> dict[str, type | tuple]:
        cams = {name: (c.height, c.width, 3) for name, c in self.config.cameras.items()}
        return {**dict.fromkeys(STATE_KEYS, float), **cams}

    @cached_property
    def action_features(self) -> dict[str, type]:
        return dict.fromkeys(REL_ACTION_KEYS, float)

    # ---------------------------------------------------------------- lifecycle
    @property
    def is_connected(self) -> bool:
        return self.client is not None

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        """Nothing to calibrate: the driver reports calibrated Cartesian poses."""

    def configure(self) -> None:
        """Nothing to configure on the LeRobot side; controller settings belong to the client."""

    def connect(self, calibrate: bool = True) -> None:
        if self.is_connected:
            raise DeviceAlreadyConnectedError(f"{self.name} is already connected")
        if not self.config.client_factory:
            raise ValueError(
                "spil_franka_ee needs --robot.client_factory=package.module:callable returning your arm's "
                "EEArmClient (lerobot_spil.robots.fake_ee_arm_client:FakeEEArmClient for a dry run)"
            )
        client = make_client(self.config.client_factory, self.config)
        client.connect()
        self.client = client
        self._gripper_action = float(self.config.initial_gripper_action)
        self.commander.reset()
        logger.info("%s connected through %s", self.name, self.config.client_factory)

    def disconnect(self) -> None:
        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self.name} is not connected")
        try:
            self.client.disconnect()
        finally:
            self.client = None
        logger.info("%s disconnected", self.name)

    # -------------------------------------------------------------- state / obs
    def _world_robot_obs(self, state: ArmState) -> np.ndarray:
        """Client reading (base frame) -> CALVIN robot_obs (15,), world frame."""
        joints = np.asarray(state.joint_positions, dtype=float)
        pos = np.asarray(state.tcp_position, dtype=float)
        quat = np.asarray(state.tcp_quaternion, dtype=float)
        if joints.shape != (7,) or pos.shape != (3,) or quat.shape != (4,):
            raise ValueError(
                f"{self.config.client_factory}.read_state(): joints {joints.shape}, tcp_position {pos.shape}, "
                f"tcp_quaternion {quat.shape}; expected (7,), (3,), (4,) (quaternion w, x, y, z)"
            )
        values = np.concatenate([pos, quat, joints, [state.gripper_width]])
        if not np.all(np.isfinite(values)):
            raise ValueError(f"{self.config.client_factory}.read_state() returned non-finite values {values.tolist()}")
        euler = Rotation.from_quat(np.roll(quat, -1)).as_euler("xyz")  # extrinsic xyz = PyBullet's convention
        return np.concatenate([pos + self.base_position, euler, [state.gripper_width], joints, [self._gripper_action]])

    def get_observation(self) -> dict[str, Any]:
        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self.name} is not connected")
        robot_obs = self._world_robot_obs(self.client.read_state())
        obs: dict[str, Any] = {k: float(v) for k, v in zip(STATE_KEYS, robot_obs, strict=True)}
        frames = self.client.read_cameras()
        for name, cam in self.config.cameras.items():
            if name not in frames:
                raise KeyError(f"client read_cameras() returned {sorted(frames)}; camera {name!r} is configured")
            obs[name] = fit_frame(frames[name], cam.height, cam.width)
        return obs

    # ------------------------------------------------------------------ action
    def send_action(self, action: dict[str, Any]) -> dict[str, Any]:
        """Relative action (``x.vel`` … ``gripper.vel``) -> safe absolute target -> client.

        A dict of state keys (LeRobot's return-to-initial-position) is turned into the relative action that
        moves the TCP toward that position (see ``state_target_to_rel_action``) and takes the same path.
        Returns the relative action actually executed (after clipping).
        """
        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self.name} is not connected")
        robot_obs = self._world_robot_obs(self.client.read_state())
        if is_state_target(action):
            action = rel_action_to_features(
                state_target_to_rel_action(action, robot_obs[:3], self.commander.scale.pos_step_m)
            )
        elif set(action) != set(REL_ACTION_KEYS):
            raise ValueError(f"{self.name}.send_action got keys {sorted(action)}, expected {REL_ACTION_KEYS}")
        target = self.commander.command(action, robot_obs[:6])  # raises UnsafeActionError before sending
        quat_wxyz = np.roll(Rotation.from_euler("xyz", target.euler).as_quat(), 1)
        self.client.send_target(
            EEPoseTarget(
                position=target.position - self.base_position,
                quaternion=quat_wxyz,
                gripper_width=target.gripper_width,
                gripper_close=target.gripper_close,
            )
        )
        self._gripper_action = float(target.executed_action[6])
        return rel_action_to_features(target.executed_action)
