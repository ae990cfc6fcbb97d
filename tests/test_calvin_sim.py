"""CalvinSim: kinematics, observations, bad input, state snapshots, contacts, scenes A–D and cameras."""

import mujoco
import numpy as np
import pytest

from lerobot_spil.envs.calvin.controller import (
    EVAL_START_ROBOT_OBS,
    INITIAL_JOINTS,
    ControlConfig,
    euler_to_mat,
    euler_to_quat,
    mat_to_euler,
    quat_to_euler,
)
from lerobot_spil.envs.calvin.scene_params import SCENE_PARAMS, SCENES, get_scene_params
from lerobot_spil.envs.calvin.sim import CalvinSim


@pytest.fixture(scope="module")
def sim_d():
    sim = CalvinSim("D")
    yield sim
    sim.close()


@pytest.fixture
def sim(sim_d):
    sim_d.reset()
    return sim_d


def test_fk_reproduces_calvin_eval_start_pose(sim):
    """From CALVIN's initial joints the TCP (0.14 m below the hand) sits at calvin_env's eval-start robot_obs."""
    obs = sim.robot_obs()
    np.testing.assert_allclose(obs[7:14], INITIAL_JOINTS, atol=1e-12)
    np.testing.assert_allclose(obs[:3], EVAL_START_ROBOT_OBS[:3], atol=1e-4)
    np.testing.assert_allclose(obs[3:6], EVAL_START_ROBOT_OBS[3:6], atol=1e-4)
    assert obs[6] == pytest.approx(0.08, abs=1e-6)  # both fingers open 0.04
    assert obs[14] == 1.0
    # the gripper camera rides on the hand at calvin_env's gripper_cam link
    np.testing.assert_allclose(sim.data.cam("gripper").xpos, [0.0114, -0.3346, 0.7081], atol=2e-4)
    pos, quat = sim.tcp_pose()
    np.testing.assert_allclose(quat_to_euler(quat), obs[3:6], atol=1e-9)


def test_euler_conventions_are_extrinsic_xyz():
    rng = np.random.default_rng(0)
    for _ in range(20):
        e = rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi])
        rot = euler_to_mat(e)
        # extrinsic x, then y, then z about the fixed axes = Rz @ Ry @ Rx
        rx = np.array([[1, 0, 0], [0, np.cos(e[0]), -np.sin(e[0])], [0, np.sin(e[0]), np.cos(e[0])]])
        ry = np.array([[np.cos(e[1]), 0, np.sin(e[1])], [0, 1, 0], [-np.sin(e[1]), 0, np.cos(e[1])]])
        rz = np.array([[np.cos(e[2]), -np.sin(e[2]), 0], [np.sin(e[2]), np.cos(e[2]), 0], [0, 0, 1]])
        np.testing.assert_allclose(rot, rz @ ry @ rx, atol=1e-12)
        np.testing.assert_allclose(mat_to_euler(rot), e, atol=1e-9)
        np.testing.assert_allclose(quat_to_euler(euler_to_quat(e)), e, atol=1e-9)
        # the closed-form quaternion is the rotation matrix's (up to the sign MuJoCo picks), with w >= 0
        quat, expected = euler_to_quat(e), np.empty(4)
        mujoco.mju_mat2Quat(expected, rot.ravel())
        assert quat[0] >= 0 and np.isclose(np.linalg.norm(quat), 1.0)
        np.testing.assert_allclose(quat, expected * np.sign(expected[0]), atol=1e-12)
        # a quaternion from anywhere on the sphere (either sign) gives the angles of its matrix
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        mat = np.empty(9)
        mujoco.mju_quat2Mat(mat, q)
        np.testing.assert_allclose(quat_to_euler(q), mat_to_euler(mat.reshape(3, 3)), atol=1e-9)
        np.testing.assert_allclose(quat_to_euler(-q), quat_to_euler(q), atol=1e-9)


def test_observation_layout_and_default_scene_state(sim):
    robot, scene = sim.robot_obs(), sim.scene_obs()
    assert robot.shape == (15,) and scene.shape == (24,)
    params = get_scene_params("D")
    assert sim.block_names == ["block_red", "block_blue", "block_pink"]
    np.testing.assert_allclose(scene[:6], 0.0, atol=1e-3)  # after reset's one physics step
    np.testing.assert_allclose(scene[6:], params.default_scene_obs[6:], atol=1e-3)


def test_reset_restores_given_states_and_light_logic(sim):
    scene_obs = np.array(get_scene_params("D").default_scene_obs)
    scene_obs[:6] = [0.2, 0.1, 0.0, 0.07, 0.0, 1.0]  # door, drawer, button, switch on (> 0.044), bulb given 0, LED on
    scene_obs[6:9] = [0.2, -0.1, 0.46]
    robot_obs = EVAL_START_ROBOT_OBS.copy()
    robot_obs[7] += 0.1
    robot_obs[6], robot_obs[14] = 0.03, -1.0
    sim.reset(robot_obs=robot_obs, scene_obs=scene_obs)
    got = sim.scene_obs()
    np.testing.assert_allclose(got[:4], scene_obs[:4], atol=1e-3)
    assert got[4] == 1  # bulb recomputed from the switch joint, not taken from scene_obs[4]
    assert got[5] == 1  # LED restored from scene_obs[5]
    np.testing.assert_allclose(got[6:9], [0.2, -0.1, 0.46], atol=1e-3)
    r = sim.robot_obs()
    assert r[7] == pytest.approx(INITIAL_JOINTS[0] + 0.1)
    assert r[6] == pytest.approx(0.03) and r[14] == -1.0
    assert tuple(sim.model.geom_rgba[sim.model.geom("led").id]) == (0.0, 1.0, 0.0, 1.0)
    assert tuple(sim.model.geom_rgba[sim.model.geom("lightbulb").id]) == (1.0, 1.0, 0.0, 1.0)
    with pytest.raises(ValueError, match=r"scene_obs has shape \(23,\), expected \(24,\)"):
        sim.reset(scene_obs=np.zeros(23))
    with pytest.raises(ValueError, match="robot_obs .* NaN"):
        sim.reset(robot_obs=np.full(15, np.nan))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_is_refused_and_state_untouched(sim, bad):
    for _ in range(3):
        sim.step(np.array([0.5, 0.2, -0.3, 0.1, 0.0, 0.2, -1.0]))
    before = sim.get_state()
    obs_before = sim.robot_obs(), sim.scene_obs()
    action = np.array([0.1, 0.0, bad, 0.0, 0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="NaN or inf"):
        sim.step(action)
    np.testing.assert_array_equal(sim.get_state(), before)
    np.testing.assert_array_equal(sim.robot_obs(), obs_before[0])
    np.testing.assert_array_equal(sim.scene_obs(), obs_before[1])


def test_bad_action_shape_and_mode_are_refused(sim):
    with pytest.raises(ValueError, match=r"shape \(6,\), expected \(7,\)"):
        sim.step(np.zeros(6))
    with pytest.raises(ValueError, match=r"unknown action mode 'joint'.*\['rel', 'abs'\]"):
        sim.step(np.zeros(7), mode="joint")


def test_out_of_range_relative_action_is_clipped(sim):
    start = sim.get_state()
    big = np.array([5.0, -3.0, 2.0, -4.0, 7.0, 1.5, 9.0])
    for _ in range(4):
        sim.step(big)
    clipped_path = sim.robot_obs()
    sim.set_state(start)
    for _ in range(4):
        sim.step(np.clip(big, -1, 1))
    np.testing.assert_allclose(sim.robot_obs(), clipped_path, atol=1e-12)
    # the target moved exactly 4 × 0.02 m per unit action, no more
    np.testing.assert_allclose(sim.get_state()[-10:-7] - start[-10:-7], 4 * 0.02 * np.array([1, -1, 1]), atol=1e-12)


def test_replay_reproduces_tcp_path(sim):
    rng = np.random.default_rng(7)
    actions = rng.uniform(-1, 1, size=(45, 7))
    start = sim.get_state()

    def path():
        sim.set_state(start)
        out = []
        for a in actions:
            sim.step(a)
            out.append(sim.robot_obs()[:3])
        return np.array(out)

    first, second = path(), path()
    assert np.abs(first - second).max() < 1e-3  # identical physics: well within a few millimetres
    assert np.linalg.norm(first[-1] - first[0]) > 0.02  # and the robot really moved


def test_get_set_state_round_trip_includes_controller_and_lights(sim):
    for _ in range(5):
        sim.step(np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.5, -1.0]))
    state = sim.get_state()
    nxt = np.array([0.0, 0.4, -0.2, 0.0, 0.0, 0.0, 1.0])
    sim.step(nxt)
    expected = sim.robot_obs(), sim.scene_obs()
    sim.reset()
    sim.set_state(state)
    sim.step(nxt)
    np.testing.assert_allclose(sim.robot_obs(), expected[0], atol=1e-12)
    np.testing.assert_allclose(sim.scene_obs(), expected[1], atol=1e-12)
    with pytest.raises(ValueError, match="state has shape"):
        sim.set_state(state[:-1])


def test_abs_mode_reaches_a_world_pose(sim):
    goal = np.array([0.1, -0.15, 0.52])
    euler = sim.robot_obs()[3:6] + [0.0, 0.0, 0.3]
    for _ in range(30):
        sim.step(np.concatenate([goal, euler, [1.0]]), mode="abs")
    obs = sim.robot_obs()
    np.testing.assert_allclose(obs[:3], goal, atol=3e-3)
    np.testing.assert_allclose(obs[5], euler[2], atol=0.01)


def test_contacts_follow_the_contract(sim):
    info = sim.get_info()
    blocks = info["scene_info"]["movable_objects"]
    assert list(blocks) == sim.block_names
    # scene D default: red on the desk top, blue and pink on the shelf plank inside the cabinet
    assert blocks["block_red"]["contacts"] == {("table", "base_link")}
    assert blocks["block_blue"]["contacts"] == {("table", "plank_link")}
    assert info["robot_info"]["contacts"] == set()
    # xyzw quaternion of the red block = its yaw (-0.731) about z
    orn = blocks["block_red"]["current_orn"]
    np.testing.assert_allclose(orn, [0, 0, np.sin(-0.731 / 2), np.cos(-0.731 / 2)], atol=2e-3)
    assert set(info["scene_info"]["doors"]) == {"base__slide", "base__drawer"}
    assert info["scene_info"]["lights"] == {"lightbulb": {"logical_state": 0}, "led": {"logical_state": 0}}
    assert info["robot_info"]["gripper_opening_width"] == pytest.approx(0.08)
    # a block stacked on another reports the block (and only it)
    scene_obs = np.array(get_scene_params("D").default_scene_obs)
    scene_obs[12:18] = [0.01, -0.135, 0.50, 0, 0, -0.731]  # blue onto red
    sim.reset(scene_obs=scene_obs)
    for _ in range(5):
        sim.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
    info = sim.get_info()["scene_info"]["movable_objects"]
    assert info["block_blue"]["contacts"] == {("block_red", "base_link")}
    assert ("block_blue", "base_link") in info["block_red"]["contacts"]


@pytest.mark.parametrize("scene", SCENES)
def test_scenes_build_with_their_own_layout(scene):
    sim = CalvinSim(scene, render=False)
    params = SCENE_PARAMS[scene]
    m = sim.model
    assert sim.block_names == params.block_names
    np.testing.assert_allclose(m.body("button_link").pos[:2], params.button_xy)
    assert m.body("switch_link").pos[0] == pytest.approx(params.switch_x)
    assert m.body("slide_link").pos[0] == pytest.approx(params.slider_x)
    assert m.body("drawer_link").pos[0] == pytest.approx(params.drawer_x)
    assert m.jnt_range[m.joint("base__slide").id, 1] == pytest.approx(params.slider_range)
    for joint in ("base__slide", "base__drawer", "base__button", "base__switch"):
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint) >= 0
    # blocks: per-scene size and colour
    for block in params.blocks:
        np.testing.assert_allclose(m.geom(block.name).size, block.half_size)
    # blocks start at rest where the scene puts them
    np.testing.assert_allclose(sim.scene_obs()[6:], params.default_scene_obs[6:], atol=1e-3)


def test_scenes_differ_where_calvin_scenes_differ():
    a, b, c, d = (SCENE_PARAMS[s] for s in SCENES)
    assert a.button_xy != b.button_xy and c.button_xy == d.button_xy
    assert a.switch_x == d.switch_x != b.switch_x
    assert len({p.slider_range for p in (a, b, c)}) == 3
    assert len({p.desk_rgb for p in (a, b, c, d)}) == 4
    assert [blk.size for blk in d.blocks] == ["middle", "small", "big"]
    assert a.block_names == ["block_pink", "block_blue", "block_red"]
    with pytest.raises(ValueError, match=r"unknown CALVIN scene 'E'; expected one of \['A', 'B', 'C', 'D'\]"):
        CalvinSim("E", render=False)


def test_cameras_render_calvin_sizes_and_see_the_scene(sim):
    images = sim.render()
    assert images["static"].shape == (200, 200, 3) and images["static"].dtype == np.uint8
    assert images["gripper"].shape == (84, 84, 3)
    # the red block is in both views (CALVIN renders of D show it in front of the robot)
    for image in images.values():
        red = (image[..., 0] > 150) & (image[..., 1] < 60) & (image[..., 2] < 60)
        assert red.sum() > 10
    # an LED switched on turns green in the static view
    scene_obs = np.array(get_scene_params("D").default_scene_obs)
    scene_obs[5] = 1
    before = images["static"].astype(int)
    sim.reset(scene_obs=scene_obs)
    after = sim.render()["static"].astype(int)
    greener = (after[..., 1] - after[..., 0]) - (before[..., 1] - before[..., 0])
    assert (greener > 80).sum() > 5


def test_camera_sizes_are_configurable_and_render_false_refuses():
    sim = CalvinSim("A", static_size=(64, 96), gripper_size=32)
    images = sim.render()
    assert images["static"].shape == (64, 96, 3) and images["gripper"].shape == (32, 32, 3)
    sim.close()
    with pytest.raises(ValueError, match="static_size must be"):
        CalvinSim("A", static_size=0)
    blind = CalvinSim("A", render=False)
    with pytest.raises(RuntimeError, match="render=False"):
        blind.render()


def test_control_config_validation():
    with pytest.raises(ValueError, match="position_gain must be in"):
        ControlConfig(position_gain=1.5)
    with pytest.raises(ValueError, match="max_rel_pos must be > 0"):
        ControlConfig(max_rel_pos=0)


def test_full_render_path_adds_shadows_but_keeps_the_view():
    fast = CalvinSim("D", render=True, fast_render=True).render()["static"].astype(int)
    full_sim = CalvinSim("D", render=True, fast_render=False)
    full = full_sim.render()["static"].astype(int)
    full_sim.close()
    assert full.shape == fast.shape
    # same camera and layout: images agree on average, but shadows darken some pixels
    assert np.abs(full - fast).mean() < 25
    assert ((fast.sum(-1) - full.sum(-1)) > 60).sum() > 200


def test_two_sims_given_the_same_actions_agree():
    rng = np.random.default_rng(3)
    actions = rng.uniform(-1, 1, size=(20, 7))
    a, b = CalvinSim("B", render=False), CalvinSim("B", render=False)
    for action in actions:
        a.step(action)
        b.step(action)
    np.testing.assert_array_equal(a.robot_obs(), b.robot_obs())
    np.testing.assert_array_equal(a.scene_obs(), b.scene_obs())


def test_block_in_the_open_drawer_touches_the_drawer_link(sim):
    params = get_scene_params("D")
    scene_obs = np.array(params.default_scene_obs)
    scene_obs[1] = 0.22  # drawer open
    scene_obs[6:12] = [params.drawer_x, -0.28, 0.36, 0, 0, 0]  # red block dropped into it
    sim.reset(scene_obs=scene_obs)
    for _ in range(15):
        sim.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
    red = sim.get_info()["scene_info"]["movable_objects"]["block_red"]
    assert red["contacts"] == {("table", "drawer_link")}
    assert red["current_pos"][2] == pytest.approx(0.325 + 0.02, abs=0.003)  # resting on the drawer bottom
    assert sim.scene_obs()[1] == pytest.approx(0.22, abs=0.003)  # 4 N friction holds the drawer open
