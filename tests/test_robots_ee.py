"""The real-arm path: robot-side EE pipeline + ``spil_franka_ee`` against an in-process fake client."""

import json

import numpy as np
import pytest
from lerobot.processor import RenameObservationsProcessorStep
from lerobot.robots import RobotConfig, make_robot_from_config
from lerobot.utils.feature_utils import build_dataset_frame, hw_to_dataset_features
from scipy.spatial.transform import Rotation

from lerobot_spil.datasets.schema import ROBOT_OBS_NAMES
from lerobot_spil.robots import EECameraConfig, EESafetyConfig, FrankaEE, FrankaEEConfig, UnsafeActionError
from lerobot_spil.robots.ee_action_processor import (
    MEASURED_POSE_KEYS,
    PIPELINE_CONFIG_FILENAME,
    load_ee_action_pipeline,
    make_ee_action_pipeline,
)
from lerobot_spil.robots.fake_ee_arm_client import CALVIN_START_EULER, CALVIN_START_TCP_WORLD
from lerobot_spil.robots.robot_features import REL_ACTION_KEYS, STATE_KEYS

FAKE = "lerobot_spil.robots.fake_ee_arm_client:FakeEEArmClient"
BASE = np.array([-0.34, -0.46, 0.24])


def rel(*values) -> dict[str, float]:
    return dict(zip(REL_ACTION_KEYS, map(float, values), strict=True))


def make_arm(tmp_path, still: bool = False, **kwargs) -> FrankaEE:
    """A connected arm on the fake client; ``still=True``: the fake never moves (targets only recorded)."""
    options = {"track": "false"} if still else {}
    cfg = FrankaEEConfig(client_factory=FAKE, client_options=options, calibration_dir=tmp_path / "calib", **kwargs)
    robot = make_robot_from_config(cfg)
    robot.connect()
    return robot


def command_world_pose(cmd) -> np.ndarray:
    euler = Rotation.from_quat(np.roll(cmd.quaternion, -1)).as_euler("xyz")
    return np.concatenate([np.asarray(cmd.position) + BASE, euler])


def same_rotation(euler_a, euler_b) -> float:
    return (Rotation.from_euler("xyz", euler_a) * Rotation.from_euler("xyz", euler_b).inv()).magnitude()


def test_registered_and_built_by_lerobot(tmp_path):
    assert RobotConfig.get_choice_class("spil_franka_ee") is FrankaEEConfig
    robot = make_arm(tmp_path)
    assert isinstance(robot, FrankaEE)
    assert list(robot.action_features) == REL_ACTION_KEYS
    assert list(robot.observation_features)[:15] == STATE_KEYS
    robot.disconnect()


@pytest.mark.parametrize("still", [False, True])
def test_relative_actions_accumulate_into_absolute_targets(tmp_path, still):
    """CALVIN's use_target_pose: p* += 0.02·a, e* += 0.05·a, whether or not the arm has moved yet."""
    robot = make_arm(tmp_path, still=still)
    actions = [
        rel(1, 0, 0, 0, 0, 0, 1),
        rel(0, -0.5, 0.25, 0, 0, 0, 1),
        rel(0, 0, 0, 0, 0, 1, -1),
        rel(0.5, 0, 0, -1, 0, 0, -1),
    ]
    expected = np.concatenate([CALVIN_START_TCP_WORLD, CALVIN_START_EULER])
    for action in actions:
        robot.send_action(action)
        a = np.array(list(action.values()))
        expected = expected + np.concatenate([0.02 * a[:3], 0.05 * a[3:6]])
        got = command_world_pose(robot.client.commands[-1])
        np.testing.assert_allclose(got[:3], expected[:3], atol=1e-9)
        assert same_rotation(got[3:], expected[3:]) < 1e-9
    assert len(robot.client.commands) == len(actions)
    np.testing.assert_allclose(
        robot.client.commands[0].position, CALVIN_START_TCP_WORLD + [0.02, 0, 0] - BASE, atol=1e-9
    )
    robot.disconnect()


def test_measured_reference_does_not_accumulate_on_a_still_arm(tmp_path):
    robot = make_arm(tmp_path, still=True, safety=EESafetyConfig(reference="measured"))
    for _ in range(3):
        robot.send_action(rel(1, 0, 0, 0, 0, 0, 1))
    xs = [c.position[0] + BASE[0] for c in robot.client.commands]
    np.testing.assert_allclose(xs, [CALVIN_START_TCP_WORLD[0] + 0.02] * 3, atol=1e-9)
    robot.disconnect()


def test_workspace_clip_holds_the_boundary_without_windup(tmp_path):
    x_max = CALVIN_START_TCP_WORLD[0] + 0.05
    safety = EESafetyConfig(workspace_max=[x_max, 0.25, 0.9])
    robot = make_arm(tmp_path, safety=safety)
    for _ in range(5):  # 5 × 0.02 m would reach start + 0.10
        executed = robot.send_action(rel(1, 0, 0, 0, 0, 0, 1))
    assert command_world_pose(robot.client.commands[-1])[0] == pytest.approx(x_max)
    assert executed["x.vel"] == pytest.approx(0.0, abs=1e-9)  # the last step was fully clipped
    robot.send_action(rel(-1, 0, 0, 0, 0, 0, 1))  # one step back leaves the boundary at once
    assert command_world_pose(robot.client.commands[-1])[0] == pytest.approx(x_max - 0.02)
    robot.disconnect()


def test_workspace_refuse_sends_nothing(tmp_path):
    x_max = CALVIN_START_TCP_WORLD[0] + 0.03
    robot = make_arm(tmp_path, safety=EESafetyConfig(workspace_max=[x_max, 0.25, 0.9], on_violation="refuse"))
    robot.send_action(rel(1, 0, 0, 0, 0, 0, 1))  # start + 0.02: inside
    with pytest.raises(UnsafeActionError, match="outside workspace"):
        robot.send_action(rel(1, 0, 0, 0, 0, 0, 1))  # start + 0.04: outside
    assert len(robot.client.commands) == 1
    robot.disconnect()


@pytest.mark.parametrize("on_violation", ["clip", "refuse"])
def test_per_step_speed_limits(on_violation):
    """A coarse scaling (0.1 m, 0.5 rad per unit) exceeds the per-step limits: clipped onto them or refused."""
    pipeline = make_ee_action_pipeline(
        EESafetyConfig(
            pos_step_m=0.1,
            rot_step_rad=0.5,
            max_step_translation_m=0.03,
            max_step_rotation_rad=0.1,
            on_violation=on_violation,
        )
    )
    start = np.array([0.0, -0.2, 0.6, 3.0, 0.0, 1.5])
    obs = dict(zip(MEASURED_POSE_KEYS, start.tolist(), strict=True))
    action = rel(1, 1, 0, 0, 0, 1, 1)
    if on_violation == "refuse":
        with pytest.raises(UnsafeActionError, match="translation step"):
            pipeline((action, obs))
        return
    out = pipeline((action, obs))
    target = np.array([out[f"ee.{a}"] for a in ("x", "y", "z", "ex", "ey", "ez")])
    step = target[:3] - start[:3]
    assert np.linalg.norm(step) == pytest.approx(0.03)
    np.testing.assert_allclose(step / np.linalg.norm(step), [2**-0.5, 2**-0.5, 0], atol=1e-9)  # direction kept
    assert same_rotation(start[3:], target[3:]) == pytest.approx(0.1, rel=1e-4)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("index", [0, 4, 6])
def test_non_finite_actions_are_refused_and_nothing_is_sent(tmp_path, bad, index):
    robot = make_arm(tmp_path)
    robot.send_action(rel(0, 0, 0, 0, 0, 0, 1))
    values = [0.1] * 7
    values[index] = bad
    with pytest.raises(UnsafeActionError, match="non-finite"):
        robot.send_action(rel(*values))
    assert len(robot.client.commands) == 1
    # the arm is still usable afterwards and continues from the last good target
    robot.send_action(rel(1, 0, 0, 0, 0, 0, 1))
    assert command_world_pose(robot.client.commands[-1])[0] == pytest.approx(CALVIN_START_TCP_WORLD[0] + 0.02)
    robot.disconnect()


def test_out_of_range_clip_or_refuse(tmp_path):
    clip = make_arm(tmp_path)
    clip.send_action(rel(3.0, 0, 0, 0, 0, 0, 1))
    assert command_world_pose(clip.client.commands[-1])[0] == pytest.approx(CALVIN_START_TCP_WORLD[0] + 0.02)
    clip.disconnect()
    refuse = make_arm(tmp_path, safety=EESafetyConfig(out_of_range="refuse"))
    with pytest.raises(UnsafeActionError, match=r"outside \[-1, 1\]"):
        refuse.send_action(rel(1.5, 0, 0, 0, 0, 0, 1))
    assert refuse.client.commands == []
    refuse.disconnect()


def test_wrong_action_keys_are_refused(tmp_path):
    robot = make_arm(tmp_path)
    with pytest.raises(ValueError, match="expected"):
        robot.send_action({"joint_1.vel": 0.1})
    assert robot.client.commands == []
    robot.disconnect()


@pytest.mark.parametrize(
    ("g", "width", "close"), [(1.0, 0.08, False), (0.3, 0.08, False), (0.0, 0.0, True), (-1.0, 0.0, True)]
)
def test_gripper_mapping(tmp_path, g, width, close):
    """Documented: a > 0 opens to gripper_open_width_m; a <= 0 grasps at gripper_closed_width_m."""
    robot = make_arm(tmp_path)
    executed = robot.send_action(rel(0, 0, 0, 0, 0, 0, g))
    cmd = robot.client.commands[-1]
    assert cmd.gripper_width == pytest.approx(width)
    assert cmd.gripper_close is close
    assert executed["gripper.vel"] == (-1.0 if close else 1.0)
    assert robot.get_observation()["gripper_action.pos"] == (-1.0 if close else 1.0)
    robot.disconnect()


def test_custom_gripper_widths(tmp_path):
    robot = make_arm(tmp_path, safety=EESafetyConfig(gripper_open_width_m=0.06, gripper_closed_width_m=0.01))
    robot.send_action(rel(0, 0, 0, 0, 0, 0, 1))
    robot.send_action(rel(0, 0, 0, 0, 0, 0, -1))
    assert [c.gripper_width for c in robot.client.commands] == [0.06, 0.01]
    robot.disconnect()


def test_pipeline_save_load_round_trip(tmp_path):
    safety = EESafetyConfig(
        pos_step_m=0.01,
        workspace_min=[-0.2, -0.5, 0.4],
        workspace_max=[0.04, 0.1, 0.8],
        on_violation="clip",
        gripper_open_width_m=0.07,
    )
    make_ee_action_pipeline(safety).save_pretrained(tmp_path / "pipe")
    saved = json.loads((tmp_path / "pipe" / PIPELINE_CONFIG_FILENAME).read_text())
    assert [s["registry_name"] for s in saved["steps"]] == [
        "spil_validate_relative_action", "spil_scale_relative_action", "spil_accumulate_ee_target",
        "spil_ee_safety_limits", "spil_gripper_command",
    ]  # fmt: skip
    from_fields = make_arm(tmp_path, safety=safety)
    from_file = make_arm(tmp_path, action_pipeline_path=str(tmp_path / "pipe"))  # default `safety` is ignored
    assert [s.get_config() for s in from_file.commander.pipeline.steps] == [
        s.get_config() for s in from_fields.commander.pipeline.steps
    ]
    actions = [rel(1, 0.5, 0, 0, 0, 0.2, 1)] * 3 + [rel(0, 0, -1, 0.4, 0, 0, -1)]
    for a in actions:
        from_fields.send_action(a)
        from_file.send_action(a)
    for c1, c2 in zip(from_fields.client.commands, from_file.client.commands, strict=True):
        np.testing.assert_allclose(c1.position, c2.position)
        np.testing.assert_allclose(c1.quaternion, c2.quaternion)
        assert (c1.gripper_width, c1.gripper_close) == (c2.gripper_width, c2.gripper_close)
    assert command_world_pose(from_file.client.commands[2])[0] == pytest.approx(0.04)  # the saved workspace applies


def test_loading_a_pipeline_without_safety_steps_is_refused(tmp_path):
    pipe = make_ee_action_pipeline()
    pipe.steps = [s for s in pipe.steps if type(s).__name__ != "EESafetyLimitsStep"]
    pipe.save_pretrained(tmp_path)
    with pytest.raises(ValueError, match="spil_ee_safety_limits"):
        load_ee_action_pipeline(str(tmp_path))


def test_client_factory_errors(tmp_path):
    with pytest.raises(ValueError, match="client_factory"):
        FrankaEE(FrankaEEConfig(calibration_dir=tmp_path)).connect()
    with pytest.raises(ValueError, match="module:callable"):
        FrankaEE(FrankaEEConfig(client_factory="no_colon", calibration_dir=tmp_path)).connect()
    with pytest.raises(AttributeError, match="has no attribute"):
        FrankaEE(
            FrankaEEConfig(client_factory="lerobot_spil.robots.fake_ee_arm_client:Nope", calibration_dir=tmp_path)
        ).connect()


def test_bad_safety_values_fail_at_config_time():
    with pytest.raises(ValueError, match="workspace_min"):
        EESafetyConfig(workspace_min=[0.5, 0, 0], workspace_max=[0.4, 1, 1])
    with pytest.raises(ValueError, match="on_violation"):
        EESafetyConfig(on_violation="ignore")


def test_observation_is_calvin_robot_obs_and_cameras_map_through_rename(tmp_path):
    """Client frames (480×640) are cropped and resized; LeRobot's feature helpers give the 15-D state in
    CALVIN order; --rename_map's step maps the camera names onto the policy's keys."""
    cams = {"front": EECameraConfig(height=200, width=200), "wrist": EECameraConfig(height=84, width=84)}
    robot = make_arm(tmp_path, cameras=cams)
    obs = robot.get_observation()
    assert obs["front"].shape == (200, 200, 3) and obs["wrist"].shape == (84, 84, 3)
    assert obs["front"].dtype == np.uint8
    # the fake's 640-wide ramp (0..255) is centre-cropped to columns 80..559 before resizing
    assert 28 < obs["front"][0, 0, 0] < 36 and 218 < obs["front"][0, -1, 0] < 226

    features = hw_to_dataset_features(robot.observation_features, "observation")
    assert features["observation.state"]["names"] == STATE_KEYS
    assert [n.removesuffix(".pos") for n in STATE_KEYS] == ROBOT_OBS_NAMES
    frame = build_dataset_frame(features, obs, prefix="observation")
    np.testing.assert_allclose(frame["observation.state"][:3], CALVIN_START_TCP_WORLD, atol=1e-6)
    np.testing.assert_allclose(frame["observation.state"][3:6], CALVIN_START_EULER, atol=1e-6)
    assert frame["observation.state"][6] == pytest.approx(0.08) and frame["observation.state"][14] == 1.0

    rename = RenameObservationsProcessorStep(
        rename_map={
            "observation.images.front": "observation.images.static",
            "observation.images.wrist": "observation.images.gripper",
        }
    )
    renamed = rename.observation(frame)
    assert set(renamed) == {"observation.state", "observation.images.static", "observation.images.gripper"}
    assert renamed["observation.images.gripper"].shape == (84, 84, 3)
    robot.disconnect()


def test_return_to_initial_position_follows_position_and_holds_orientation(tmp_path):
    """LeRobot's teardown sends interpolated `.pos` state dicts; they go through the same limits."""
    robot = make_arm(tmp_path)
    start = {k: v for k, v in robot.get_observation().items() if k.endswith(".pos")}
    for _ in range(3):
        robot.send_action(rel(1, 0, 0, 0, 0, 1, -1))
    moved = command_world_pose(robot.client.commands[-1])
    target = dict(start)
    robot.send_action(target)
    back = command_world_pose(robot.client.commands[-1])
    assert back[0] == pytest.approx(moved[0] - 0.02)  # one clipped step toward the start position
    assert same_rotation(back[3:], moved[3:]) < 1e-9  # orientation held
    assert robot.client.commands[-1].gripper_close is False  # start had the gripper open
    for _ in range(5):
        robot.send_action(target)
    np.testing.assert_allclose(command_world_pose(robot.client.commands[-1])[:3], CALVIN_START_TCP_WORLD, atol=1e-9)
    robot.disconnect()


def test_fit_frame_crops_to_the_target_aspect_then_resizes():
    from lerobot_spil.robots.franka_ee import fit_frame

    tall = np.zeros((400, 100, 3), dtype=np.uint8)
    tall[:150] = 255  # only the top 150 rows are white: a centre crop (rows 150..249) drops them
    out = fit_frame(tall, 84, 84)
    assert out.shape == (84, 84, 3) and out.max() == 0
    with pytest.raises(ValueError, match=r"expected \(H, W, 3\) uint8"):
        fit_frame(np.zeros((10, 10), dtype=np.uint8), 84, 84)
    with pytest.raises(ValueError, match="uint8"):
        fit_frame(np.zeros((10, 10, 3), dtype=np.float32), 84, 84)


def test_bad_client_readings_are_reported(tmp_path):
    robot = make_arm(tmp_path)
    robot.client._state.joint_positions = np.zeros(6)
    with pytest.raises(ValueError, match=r"joints \(6,\).*expected \(7,\)"):
        robot.get_observation()
    robot.client._state.joint_positions = np.full(7, np.nan)
    with pytest.raises(ValueError, match="non-finite"):
        robot.send_action(rel(0, 0, 0, 0, 0, 0, 1))
    assert robot.client.commands == []
    robot.disconnect()


def test_missing_camera_is_reported(tmp_path):
    robot = make_arm(tmp_path, cameras={"static": EECameraConfig(200, 200), "top": EECameraConfig(84, 84)})
    robot.client.camera_names = ["static"]
    with pytest.raises(KeyError, match="camera 'top' is configured"):
        robot.get_observation()
    robot.disconnect()
