"""Config of ``--robot.type=spil_franka_ee``: a Franka-style arm under Cartesian (end-effector) control."""

from dataclasses import dataclass, field

from lerobot.robots import RobotConfig

from lerobot_spil.datasets.schema import GRIPPER_SHAPE, STATIC_SHAPE
from lerobot_spil.robots.ee_action_processor import EESafetyConfig
from lerobot_spil.robots.robot_features import GRIPPER_CAMERA, STATIC_CAMERA


@dataclass
class EECameraConfig:
    """Output size of one camera. Client frames are centre-cropped to this aspect ratio, then resized."""

    height: int
    width: int
    fps: int = 30  # LeRobot's RobotConfig requires it; frames are read once per control tick

    def __post_init__(self):
        if self.height <= 0 or self.width <= 0:
            raise ValueError(f"camera size {self.height}x{self.width} must be positive")


def _default_cameras() -> dict[str, EECameraConfig]:
    return {
        STATIC_CAMERA: EECameraConfig(height=STATIC_SHAPE[0], width=STATIC_SHAPE[1]),
        GRIPPER_CAMERA: EECameraConfig(height=GRIPPER_SHAPE[0], width=GRIPPER_SHAPE[1]),
    }


@RobotConfig.register_subclass("spil_franka_ee")
@dataclass
class FrankaEEConfig(RobotConfig):
    """A 7-DoF arm with a parallel gripper, driven by absolute TCP pose targets through a user client.

    Args:
        client_factory: ``"package.module:callable"`` returning an
            :class:`~lerobot_spil.robots.ee_arm_client.EEArmClient` when called with this config. Required:
            there is no default driver. ``lerobot_spil.robots.fake_ee_arm_client:FakeEEArmClient`` dry-runs.
        client_options: free-form strings for the client (IP address, controller gains, …).
        cameras: camera name -> output size. Names are the client's camera names and become
            ``observation.images.<name>``; use LeRobot's ``--rename_map`` to map them onto the policy's
            ``observation.images.static`` / ``observation.images.gripper`` (the defaults need no map).
        base_position: position of the arm's base in CALVIN's world frame (m). CALVIN's Panda stands at
            (-0.34, -0.46, 0.24) with identity orientation; the policy sees TCP positions in that frame.
        safety: scaling, workspace and speed limits, gripper widths (see ``EESafetyConfig``).
        action_pipeline_path: load the robot-side action pipeline from this directory / JSON file (written by
            ``save_pretrained``) instead of building it from ``safety``; it must keep the safety steps.
        initial_gripper_action: value of ``gripper_action`` in the state before the first command
            (CALVIN's evaluation start has the gripper open: +1).
    """

    client_factory: str | None = None
    client_options: dict[str, str] = field(default_factory=dict)
    cameras: dict[str, EECameraConfig] = field(default_factory=_default_cameras)
    base_position: list[float] = field(default_factory=lambda: [-0.34, -0.46, 0.24])
    safety: EESafetyConfig = field(default_factory=EESafetyConfig)
    action_pipeline_path: str | None = None
    initial_gripper_action: float = 1.0

    def __post_init__(self):
        super().__post_init__()
        if len(self.base_position) != 3:
            raise ValueError(f"base_position={self.base_position} must have 3 numbers (m, CALVIN world frame)")
        if not self.cameras:
            raise ValueError("cameras is empty; SPIL needs a static and a gripper camera")
        if self.initial_gripper_action not in (-1.0, 1.0):
            raise ValueError(f"initial_gripper_action={self.initial_gripper_action} must be -1 or 1")
