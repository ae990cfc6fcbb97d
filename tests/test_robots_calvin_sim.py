"""``calvin_sim``: the MuJoCo CALVIN scene behind LeRobot's Robot interface."""

import json
import logging

import numpy as np
import pytest
from lerobot.robots import RobotConfig, make_robot_from_config
from lerobot.utils.feature_utils import build_dataset_frame, hw_to_dataset_features

from lerobot_spil.envs.calvin.chains import initial_condition_to_obs, initial_scene_states
from lerobot_spil.envs.calvin.controller import EVAL_START_ROBOT_OBS
from lerobot_spil.robots import CalvinSimRobot, CalvinSimRobotConfig, EESafetyConfig, UnsafeActionError
from lerobot_spil.robots.robot_features import REL_ACTION_KEYS, STATE_KEYS, rel_action_to_features


def rel(*values) -> dict[str, float]:
    return rel_action_to_features(np.array(values, dtype=float))


@pytest.fixture
def make_sim(tmp_path):
    robots = []

    def _make(**kwargs) -> CalvinSimRobot:
        robot = make_robot_from_config(CalvinSimRobotConfig(calibration_dir=tmp_path / "calib", **kwargs))
        robot.connect()
        robots.append(robot)
        return robot

    yield _make
    for robot in robots:
        if robot.is_connected:
            robot.disconnect()


def test_registered_features_and_lerobot_state_layout(tmp_path):
    assert RobotConfig.get_choice_class("calvin_sim") is CalvinSimRobotConfig
    robot = make_robot_from_config(CalvinSimRobotConfig(static_size=96, gripper_size=48, calibration_dir=tmp_path))
    assert isinstance(robot, CalvinSimRobot) and not robot.is_connected
    feats = robot.observation_features
    assert list(feats)[:15] == STATE_KEYS and all(feats[k] is float for k in STATE_KEYS)
    assert feats["static"] == (96, 96, 3) and feats["gripper"] == (48, 48, 3)
    assert list(robot.action_features) == REL_ACTION_KEYS
    ds = hw_to_dataset_features(feats, "observation")
    assert set(ds) == {"observation.state", "observation.images.static", "observation.images.gripper"}
    assert ds["observation.state"]["shape"] == (15,)


def test_observation_matches_the_sim(make_sim):
    robot = make_sim(initial_state="eval")
    obs = robot.get_observation()
    assert obs["static"].shape == (200, 200, 3) and obs["static"].dtype == np.uint8
    assert obs["gripper"].shape == (84, 84, 3) and obs["gripper"].std() > 0  # a real rendering, not a blank
    frame = build_dataset_frame(hw_to_dataset_features(robot.observation_features, "observation"), obs, "observation")
    np.testing.assert_allclose(frame["observation.state"], robot.sim.robot_obs(), atol=1e-6)
    # CALVIN's evaluation start: the eval reset pose (TCP by FK to within 1e-5 m, same joints)
    np.testing.assert_allclose(frame["observation.state"][:3], EVAL_START_ROBOT_OBS[:3], atol=1e-5)
    np.testing.assert_allclose(frame["observation.state"][7:14], EVAL_START_ROBOT_OBS[7:14], atol=1e-6)


def test_initial_state_options(make_sim):
    state = initial_scene_states()[7]
    _, scene_obs = initial_condition_to_obs(state, "D", ["block_red", "block_blue", "block_pink"])
    ev = make_sim(initial_state="eval", eval_state_index=7)
    np.testing.assert_allclose(ev.sim.scene_obs()[:2], scene_obs[:2], atol=1e-6)
    np.testing.assert_allclose(ev.sim.scene_obs()[6:9], scene_obs[6:9], atol=1e-3)
    r1, r1b, r2 = (
        make_sim(initial_state="random", seed=1),
        make_sim(initial_state="random", seed=1),
        make_sim(initial_state="random", seed=2),
    )
    np.testing.assert_allclose(r1.sim.robot_obs(), r1b.sim.robot_obs())
    assert np.abs(r1.sim.robot_obs()[7:14] - r2.sim.robot_obs()[7:14]).max() > 1e-3
    assert np.abs(r1.sim.robot_obs()[7:14] - EVAL_START_ROBOT_OBS[7:14]).max() > 1e-3  # joint noise applied


def test_send_action_steps_the_sim(make_sim):
    robot = make_sim()
    start = robot.sim.robot_obs()
    for _ in range(10):
        applied = robot.send_action(rel(0, 1, 0, 0, 0, 0, -1))
    end = robot.sim.robot_obs()
    assert end[1] - start[1] > 0.1  # 10 steps of +0.02 m target increments along y
    assert abs(end[0] - start[0]) < 0.02 and abs(end[2] - start[2]) < 0.02
    assert end[6] < start[6] - 0.03  # gripper closing
    assert end[14] == -1.0 and applied["gripper.vel"] == -1.0
    assert robot.steps == 10 and len(robot.actions) == 10


def test_out_of_range_values_are_clipped_like_calvin(make_sim):
    a, b = make_sim(), make_sim()
    a.send_action(rel(5, 0, 0, 0, 0, 0, 1))
    applied = b.send_action(rel(1, 0, 0, 0, 0, 0, 1))
    np.testing.assert_allclose(a.sim.robot_obs(), b.sim.robot_obs(), atol=1e-9)
    assert applied["x.vel"] == 1.0


def test_nan_is_refused_and_nothing_applied(make_sim):
    robot = make_sim()
    before = robot.sim.get_state().copy()
    with pytest.raises(ValueError, match="NaN or inf"):
        robot.send_action(rel(0, float("nan"), 0, 0, 0, 0, 1))
    np.testing.assert_array_equal(robot.sim.get_state(), before)
    assert robot.steps == 0
    with pytest.raises(ValueError, match="expected"):
        robot.send_action({"x.vel": 0.0})


def test_oracle_summary_logged_and_written(make_sim, tmp_path, caplog):
    """The oracle compares with the scene at connect: opening the drawer counts from the next step on."""
    path = tmp_path / "out" / "summary.json"
    robot = make_sim(task="open_drawer", summary_path=str(path))
    robot.send_action(rel(0, 0, 0, 0, 0, 0, 1))
    scene = robot.sim.scene_obs()
    scene[1] = 0.2  # drawer pulled out by 0.2 m (CALVIN's open_drawer needs +0.12)
    robot.sim.reset(robot_obs=robot.sim.robot_obs(), scene_obs=scene)
    for _ in range(3):
        robot.send_action(rel(0, 0, 0, 0, 0, 0, 1))
    with caplog.at_level(logging.INFO, logger="lerobot_spil.robots.calvin_sim_robot"):
        robot.disconnect()
    assert "task 'open_drawer' DONE at step 2" in caplog.text
    summary = json.loads(path.read_text())
    assert summary["target_task_done"] is True and summary["target_task_first_step"] == 2
    assert summary["completed_tasks"] == {"open_drawer": 2}
    assert summary["steps"] == 4 and len(summary["actions"]) == 4
    assert summary["final_scene_obs"][1] > 0.15


def test_summary_without_success(make_sim, tmp_path, caplog):
    path = tmp_path / "summary.json"
    robot = make_sim(task="move_slider_left", summary_path=str(path))
    for _ in range(5):
        robot.send_action(rel(0, 0, 1, 0, 0, 0, 1))
    with caplog.at_level(logging.INFO, logger="lerobot_spil.robots.calvin_sim_robot"):
        robot.disconnect()
    assert "'move_slider_left' NOT done" in caplog.text
    summary = json.loads(path.read_text())
    assert summary["target_task_done"] is False and summary["completed_tasks"] == {}


def test_unknown_task_is_refused(tmp_path):
    with pytest.raises(ValueError, match="neither a CALVIN task id"):
        CalvinSimRobot(CalvinSimRobotConfig(task="dance a jig", calibration_dir=tmp_path))
    with pytest.raises(ValueError, match="initial_state"):
        CalvinSimRobotConfig(initial_state="somewhere")


def test_ee_pipeline_control_matches_calvin_control(make_sim):
    """The real arm's pipeline in the twin: same targets as CALVIN's own controller while inside the limits."""
    native, piped = make_sim(), make_sim(control="ee_pipeline")
    actions = [rel(1, 0, -0.5, 0, 0, 0.4, 1)] * 4 + [rel(0, -1, 0, 0.3, 0, 0, -1)] * 4
    for a in actions:
        native.send_action(a)
        piped.send_action(a)
    np.testing.assert_allclose(piped.sim.robot_obs(), native.sim.robot_obs(), atol=1e-6)


def test_ee_pipeline_control_enforces_the_workspace(make_sim):
    x0 = EVAL_START_ROBOT_OBS[0]
    limited = make_sim(control="ee_pipeline", safety=EESafetyConfig(workspace_max=[x0 + 0.04, 0.25, 0.9]))
    free = make_sim()
    for _ in range(15):
        limited.send_action(rel(1, 0, 0, 0, 0, 0, 1))
        free.send_action(rel(1, 0, 0, 0, 0, 0, 1))
    assert limited.sim.robot_obs()[0] < x0 + 0.045
    assert free.sim.robot_obs()[0] > x0 + 0.15
    refusing = make_sim(
        control="ee_pipeline",
        safety=EESafetyConfig(workspace_max=[x0 + 0.01, 0.25, 0.9], on_violation="refuse"),
    )
    with pytest.raises(UnsafeActionError):
        refusing.send_action(rel(1, 0, 0, 0, 0, 0, 1))
    assert refusing.steps == 0


def test_return_to_initial_position_is_not_a_policy_step(make_sim):
    robot = make_sim()
    start = {k: v for k, v in robot.get_observation().items() if k.endswith(".pos")}
    for _ in range(5):
        robot.send_action(rel(0, 1, 0, 0, 0, 0, 1))
    away = np.linalg.norm(robot.sim.robot_obs()[:3] - np.array([start[k] for k in STATE_KEYS[:3]]))
    for _ in range(15):
        robot.send_action(start)
    back = np.linalg.norm(robot.sim.robot_obs()[:3] - np.array([start[k] for k in STATE_KEYS[:3]]))
    assert away > 0.05 and back < 0.01
    assert robot.steps == 5 and robot.return_steps == 15


@pytest.mark.parametrize("control", ["rel", "ee_pipeline"])
@pytest.mark.parametrize("task", ["open_drawer", "turn_on_led"])
def test_scripted_expert_through_send_action_is_judged_done(make_sim, task, control):
    """ENV-EVAL's scripted expert drives the twin only through Robot.send_action; the robot's oracle sees the
    task done, at the step the expert's own success check (on the same sim) first holds."""
    from lerobot_spil.envs.calvin.expert import ScriptedExpert
    from lerobot_spil.envs.calvin.tasks import TaskOracle

    robot = make_sim(task=task, control=control, initial_state="eval")
    start_info, oracle = robot.sim.get_info(), TaskOracle()
    first_seen = None
    for step, action in enumerate(ScriptedExpert(robot.sim, seed=0).plan(task), start=1):
        robot.send_action(rel_action_to_features(action))
        if first_seen is None and task in oracle.completed(start_info, robot.sim.get_info(), [task]):
            first_seen = step
        if step >= 360 or first_seen is not None:
            break
    summary = robot.summary()
    assert first_seen is not None, f"the expert did not achieve {task} through send_action"
    assert summary["target_task_done"] is True and summary["target_task_first_step"] == first_seen
    assert summary["steps"] == first_seen


def test_task_given_as_an_instruction_sentence(tmp_path):
    robot = CalvinSimRobot(CalvinSimRobotConfig(task="Open the drawer.", calibration_dir=tmp_path))
    assert robot.target_task == "open_drawer"


def test_reset_on_return_judges_one_episode_per_attempt(make_sim, tmp_path):
    """LeRobot's episodic reset phase (state-keyed actions) starts a fresh, separately judged episode."""
    path = tmp_path / "summary.json"
    robot = make_sim(
        task="open_drawer",
        initial_state="eval",
        eval_state_index=0,
        reset_on_return=True,
        summary_path=str(path),
    )
    start = {k: v for k, v in robot.get_observation().items() if k.endswith(".pos")}
    drawer0 = robot.sim.scene_obs()[1]
    for _ in range(3):
        robot.send_action(rel(0, 1, 0, 0, 0, 0, -1))
    scene = robot.sim.scene_obs()
    scene[1] = drawer0 + 0.2
    robot.sim.reset(robot_obs=robot.sim.robot_obs(), scene_obs=scene)
    robot.send_action(rel(0, 0, 0, 0, 0, 0, 1))  # episode 0: open_drawer done at step 4
    for _ in range(5):  # reset phase: the first state-keyed action resets the scene
        robot.send_action(start)
    expected_robot, expected_scene = initial_condition_to_obs(initial_scene_states()[1], "D", robot.sim.block_names)
    np.testing.assert_allclose(robot.sim.scene_obs()[:2], expected_scene[:2], atol=1e-3)  # CALVIN state 1, drawer shut
    np.testing.assert_allclose(robot.sim.robot_obs()[7:14], expected_robot[7:14], atol=0.05)
    for _ in range(2):
        robot.send_action(rel(0, 0, 1, 0, 0, 0, 1))  # episode 1: nothing done
    for _ in range(3):
        robot.send_action(start)  # LeRobot's teardown return: starts an episode nobody runs
    robot.disconnect()
    summary = json.loads(path.read_text())
    assert summary["num_episodes"] == 2 and summary["return_steps"] == 8
    e0, e1 = summary["episodes"]
    assert (e0["steps"], e0["target_task_done"], e0["target_task_first_step"]) == (4, True, 4)
    assert (e1["steps"], e1["target_task_done"]) == (2, False)
    assert summary["target_task_success_rate"] == 0.5
    assert summary["steps"] == 2 and summary["episode"] == 1  # top level = the last episode


def test_scene_choice(make_sim):
    """Scenes differ in layout: the same eval start state puts the blocks where that scene's slots are."""
    a, d = make_sim(scene="a", initial_state="eval"), make_sim(scene="D", initial_state="eval")
    assert a.config.scene == "A" and a.sim.scene == "A"
    _, expected = initial_condition_to_obs(initial_scene_states()[0], "A", a.sim.block_names)
    np.testing.assert_allclose(a.sim.scene_obs()[6:9], expected[6:9], atol=1e-3)
    assert not np.allclose(a.get_observation()["static"], d.get_observation()["static"])
