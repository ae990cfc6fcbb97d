"""An in-process stand-in for a real arm driver: it records every command and tracks targets perfectly.

Use it to dry-run a deployment (``--robot.client_factory=lerobot_spil.robots.fake_ee_arm_client:FakeEEArmClient``)
and in tests. It starts at CALVIN's evaluation start pose and returns camera frames at a resolution other
than the policy's (480×640, like a typical USB/RealSense stream) so the robot's resizing is exercised.
"""

import json
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from lerobot_spil.robots.ee_arm_client import ArmState, EEPoseTarget

# CALVIN's evaluation start (calvin_agent/evaluation/utils.py): TCP pose (world) and joints.
CALVIN_START_TCP_WORLD = np.array([0.02586889, -0.2313129, 0.5712808])
CALVIN_START_EULER = np.array([3.09045411, -0.02908596, 1.50013585])
CALVIN_START_JOINTS = np.array([-1.21779124, 1.03987629, 2.11978254, -2.34205014, -0.87015899, 1.64119093, 0.55344928])


class FakeEEArmClient:
    """Implements :class:`~lerobot_spil.robots.ee_arm_client.EEArmClient` in memory.

    ``commands`` holds every :class:`EEPoseTarget` received, in order; ``calls`` every method call's name.
    ``client_options={"track": "false"}`` makes the arm stand still (a stalled controller): commands are
    still recorded, the measured pose stays put. ``client_options={"log_path": "cmds.jsonl"}`` also appends
    every command as a JSON line (to inspect a dry run of ``lerobot-rollout`` from outside the process).
    """

    frame_shape = (480, 640, 3)

    def __init__(self, config: Any = None):
        base = np.asarray(getattr(config, "base_position", [-0.34, -0.46, 0.24]), dtype=float)
        cameras = getattr(config, "cameras", None) or {"static": None, "gripper": None}
        options = getattr(config, "client_options", None) or {}
        self.track = str(options.get("track", "true")).lower() not in ("false", "0", "no")
        self.log_path = options.get("log_path")
        self.camera_names = list(cameras)
        self.commands: list[EEPoseTarget] = []
        self.calls: list[str] = []
        self.connected = False
        quat_xyzw = Rotation.from_euler("xyz", CALVIN_START_EULER).as_quat()
        self._state = ArmState(
            joint_positions=CALVIN_START_JOINTS.copy(),
            tcp_position=CALVIN_START_TCP_WORLD - base,
            tcp_quaternion=np.roll(quat_xyzw, 1),
            gripper_width=0.08,
        )
        self._tick = 0

    def connect(self) -> None:
        self.calls.append("connect")
        self.connected = True

    def disconnect(self) -> None:
        self.calls.append("disconnect")
        self.connected = False

    def _require_connected(self, what: str) -> None:
        if not self.connected:
            raise ConnectionError(f"FakeEEArmClient.{what} called while disconnected")

    def read_state(self) -> ArmState:
        self._require_connected("read_state")
        self.calls.append("read_state")
        s = self._state
        return ArmState(s.joint_positions.copy(), s.tcp_position.copy(), s.tcp_quaternion.copy(), s.gripper_width)

    def read_cameras(self) -> dict[str, np.ndarray]:
        self._require_connected("read_cameras")
        self.calls.append("read_cameras")
        self._tick += 1
        h, w, _ = self.frame_shape
        ramp = (np.arange(w, dtype=np.int32)[None, :] * 255 // (w - 1)).astype(np.uint8)
        frames = {}
        for i, name in enumerate(self.camera_names):
            frame = np.zeros(self.frame_shape, dtype=np.uint8)
            frame[..., 0] = ramp
            frame[..., 1] = (40 * i) % 256
            frame[..., 2] = self._tick % 256
            frames[name] = frame
        return frames

    def send_target(self, target: EEPoseTarget) -> None:
        self._require_connected("send_target")
        self.calls.append("send_target")
        self.commands.append(target)
        if self.log_path:
            with open(self.log_path, "a", encoding="utf-8") as f:
                f.write(json.dumps({k: np.asarray(v).tolist() for k, v in vars(target).items()}) + "\n")
        if not self.track:
            return
        self._state.tcp_position = np.asarray(target.position, dtype=float).copy()
        self._state.tcp_quaternion = np.asarray(target.quaternion, dtype=float).copy()
        self._state.gripper_width = float(target.gripper_width)
