"""CalvinSim dynamics against calvin_env: step responses, gripper, and each articulated part driven by the robot.

Reference profiles were measured in the original PyBullet CALVIN (scene D, from the evaluation start pose); the
issue asks for a match within 15 %.
"""

import numpy as np
import pytest

from lerobot_spil.envs.calvin.sim import CalvinSim

CALVIN_X_MM = [10.0, 15.0, 17.5, 18.5, 19.0]  # TCP displacement per step under a constant +x = 1.0
CALVIN_YAW_RAD = [0.022, 0.042, 0.047, 0.049, 0.05]  # TCP yaw change per step under a constant +yaw = 1.0
SLOPE_UP = np.array([0.0, 0.5, np.sqrt(3) / 2])  # up the cabinet's 60° front


@pytest.fixture(scope="module")
def sim():
    return CalvinSim("D", render=False)


def _steps(sim, action, n):
    sim.reset()
    out = [sim.robot_obs()]
    for _ in range(n):
        sim.step(np.asarray(action, dtype=float))
        out.append(sim.robot_obs())
    return np.array(out)


def test_translation_profile_matches_calvin(sim):
    obs = _steps(sim, [1, 0, 0, 0, 0, 0, 1], 10)
    per_step_mm = 1000 * np.linalg.norm(np.diff(obs[:, :3], axis=0), axis=1)
    np.testing.assert_allclose(per_step_mm[:5], CALVIN_X_MM, rtol=0.15)
    np.testing.assert_allclose(per_step_mm[5:], 19.0, rtol=0.15)  # then ~19 mm a step
    # it moves along +x only
    drift = np.abs(obs[-1, 1:3] - obs[0, 1:3]).max()
    assert drift < 0.005


def test_rotation_profile_matches_calvin(sim):
    obs = _steps(sim, [0, 0, 0, 0, 0, 1, 1], 8)
    per_step = np.diff(obs[:, 5])
    np.testing.assert_allclose(per_step[:5], CALVIN_YAW_RAD, rtol=0.15)
    np.testing.assert_allclose(per_step[5:], 0.05, rtol=0.15)
    np.testing.assert_allclose(obs[-1, :3], obs[0, :3], atol=0.005)  # turning in place


def test_gripper_profile_matches_calvin(sim):
    closing = _steps(sim, [0, 0, 0, 0, 0, 0, -1], 3)[:, 6]
    assert closing[0] == pytest.approx(0.08, abs=1e-4)
    assert closing[3] == pytest.approx(0.006, rel=0.15)  # 0.080 -> ~0.006 within 3 steps
    widths = []
    for _ in range(9):
        sim.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
        widths.append(sim.robot_obs()[6])
    steps_to_open = next(i + 1 for i, w in enumerate(widths) if w >= 0.0795)
    assert 5 <= steps_to_open <= 7  # back to 0.080 in ~6
    assert sim.robot_obs()[14] == 1.0


def move_to(sim, goal, gripper=-1.0, max_steps=40, speed=0.5, tol=0.003, yaw=None):
    """A hand-written policy step: relative actions toward `goal` at `speed` (fraction of full speed), optionally
    turning the TCP to `yaw` (rad) on the way."""
    for _ in range(max_steps):
        obs = sim.robot_obs()
        err = np.asarray(goal, dtype=float) - obs[:3]
        yaw_err = 0.0 if yaw is None else (yaw - obs[5] + np.pi) % (2 * np.pi) - np.pi
        if np.linalg.norm(err) < tol and abs(yaw_err) < 0.01:
            return
        action = np.zeros(7)
        action[:3] = err / 0.02
        norm = np.linalg.norm(action[:3])
        if norm > speed:
            action[:3] *= speed / norm
        action[5] = np.clip(yaw_err / 0.05, -1, 1)
        action[6] = gripper
        sim.step(action)


def test_robot_grasps_and_lifts_a_block_off_the_table(sim):
    sim.reset()
    red = sim.block_names.index("block_red")
    x, y, _, _, _, block_yaw = sim.scene_obs()[6 + 6 * red : 12 + 6 * red]
    assert sim.get_info()["scene_info"]["movable_objects"]["block_red"]["contacts"] == {("table", "base_link")}
    # fingers open along the hand's y = world (sin yaw, -cos yaw): turn them across the block's 0.04 m sides
    grasp_yaw = (block_yaw + np.pi + np.pi) % (2 * np.pi) - np.pi
    move_to(sim, [x, y, 0.53], gripper=1.0, yaw=grasp_yaw, max_steps=60)  # crosses the ±π Euler seam
    move_to(sim, [x, y, 0.47], gripper=1.0, yaw=grasp_yaw)  # fingertips 1.5 cm above the desk
    for _ in range(5):
        sim.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
    assert sim.robot_obs()[6] == pytest.approx(0.04 - 2 * 0.0039, abs=0.002)  # pads (0.0039 inset) on the block
    move_to(sim, [x, y, 0.56], gripper=-1.0, yaw=grasp_yaw)
    info = sim.get_info()
    block = info["scene_info"]["movable_objects"]["block_red"]
    assert block["current_pos"][2] > 0.46 + 0.05  # CALVIN's lift_*_block_table: dz > 0.05 ...
    assert block["contacts"] == {("robot", "base_link")}  # ... touching only the robot
    assert ("block_red", "base_link") in info["robot_info"]["contacts"]
    move_to(sim, [x + 0.15, y + 0.03, 0.56], gripper=-1.0, yaw=grasp_yaw)  # carried along
    assert np.linalg.norm(sim.scene_obs()[6 + 6 * red : 8 + 6 * red] - [x + 0.15, y + 0.03]) < 0.02


def test_robot_presses_button_and_led_toggles(sim):
    sim.reset()
    bx, by = sim.scene_params.button_xy
    move_to(sim, [bx, by, 0.54])
    assert sim.scene_obs()[5] == 0
    move_to(sim, [bx, by, 0.47], max_steps=15)  # fingertips press the button down past its midpoint
    assert sim.scene_obs()[2] > 0.01 and sim.scene_obs()[5] == 1
    assert ("table", "button_link") in sim.get_info()["robot_info"]["contacts"]
    move_to(sim, [bx, by, 0.56])
    assert sim.scene_obs()[2] < 0.003  # the spring pushes it back up; the LED stays on
    assert sim.scene_obs()[5] == 1
    move_to(sim, [bx, by, 0.47], max_steps=15)  # second press: off again
    move_to(sim, [bx, by, 0.56])
    assert sim.scene_obs()[5] == 0


def test_robot_pushes_the_sliding_door_left(sim):
    sim.reset()
    hx = sim.scene_params.slider_x + 0.06  # handle on the door, 0.06 from its left edge
    for goal in ([hx + 0.07, 0.0, 0.62], [hx + 0.07, 0.045, 0.56], [hx - 0.06, 0.045, 0.56]):
        move_to(sim, goal)
    moved = sim.scene_obs()[0]
    assert moved > 0.1  # pushed along -x by the handle
    move_to(sim, [hx - 0.25, 0.045, 0.56])
    assert sim.scene_obs()[0] > 0.15  # CALVIN's move_slider_left threshold
    assert sim.scene_obs()[0] <= sim.scene_params.slider_range + 0.005  # stopped by the joint limit
    move_to(sim, [sim.robot_obs()[0], -0.05, 0.62])
    rest = sim.scene_obs()[0]
    for _ in range(15):
        sim.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
    assert abs(sim.scene_obs()[0] - rest) < 1e-3  # 4 N friction holds it where it was left


def test_robot_pulls_the_drawer_open_by_its_handle(sim):
    sim.reset()
    dx = sim.scene_params.drawer_x
    for goal in ([dx, -0.215, 0.47], [dx, -0.215, 0.37]):  # fingers down behind the handle bar
        move_to(sim, goal)
    assert sim.scene_obs()[1] < 0.005
    move_to(sim, [dx, -0.45, 0.37])
    assert sim.scene_obs()[1] > 0.12  # CALVIN's open_drawer threshold
    assert sim.scene_obs()[1] <= sim.scene_params.drawer_range + 0.005


def test_robot_flips_the_switch_and_the_bulb_follows(sim):
    sim.reset()
    sx = sim.scene_params.switch_x
    start = np.array([sx, -0.03, 0.52])  # fingertips in front of the switch's lower edge
    for goal in ([sx, -0.06, 0.56], start, start + [0, 0.025, 0]):
        move_to(sim, goal)
    assert ("table", "switch_link") in sim.get_info()["robot_info"]["contacts"]
    assert sim.scene_obs()[4] == 0
    for k in range(12):  # push it up the slope in 1 cm waypoints, pressing into its edge
        move_to(sim, start + [0, 0.03, 0] + 0.01 * k * SLOPE_UP, max_steps=3)
    scene = sim.scene_obs()
    assert scene[3] > 0.044 and scene[4] == 1  # bulb on iff switch past its midpoint
    assert scene[3] <= sim.scene_params.switch_range + 0.005
    info = sim.get_info()["scene_info"]
    assert info["lights"]["lightbulb"]["logical_state"] == 1
    assert info["switches"]["base__switch"]["joint_state"] == pytest.approx(scene[3])
    # 4 N friction holds it there against gravity down the slope (2 N)
    move_to(sim, [sx, -0.03, 0.66])
    held = sim.scene_obs()[3]
    for _ in range(30):
        sim.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
    assert abs(sim.scene_obs()[3] - held) < 1e-3 and sim.scene_obs()[4] == 1
    # pressing down on its top face from above slides it back down: bulb off
    for goal in ([sx, 0.08, 0.68], [sx, 0.08, 0.62], [sx, 0.07, 0.60], [sx, 0.06, 0.58]):
        move_to(sim, goal)
    assert sim.scene_obs()[3] < 0.044 and sim.scene_obs()[4] == 0


@pytest.mark.parametrize("scale", [0.5, 1.0])
def test_native_motor_law_follows_the_per_substep_law(scale):
    """The fast path (the motor law run by MuJoCo for the substeps where no velocity command saturates) moves the
    robot exactly as the law evaluated in Python at every substep, on paths that use both."""
    fast, reference = CalvinSim("D", render=False), CalvinSim("D", render=False)
    reference.fast_motors = False
    rng = np.random.default_rng(0)
    laws = []
    for t in range(60):
        if t % 9 == 0:  # piecewise-constant actions, like the recorded PyBullet paths; the gripper flips too
            action = rng.uniform(-1, 1, 7) * scale
            action[6] = np.sign(action[6])
        fast.step(action)
        reference.step(action)
        laws.append(fast.python_substeps)
        np.testing.assert_allclose(fast.data.qpos, reference.data.qpos, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fast.data.qvel, reference.data.qvel, rtol=0, atol=1e-7)
    assert reference.python_substeps == 8
    if scale == 0.5:
        assert laws.count(0) >= 30  # at moderate speed the fast path carries most steps
    else:
        assert any(0 < n < 8 for n in laws)  # full-speed commands saturate: the law ran in Python, then natively
