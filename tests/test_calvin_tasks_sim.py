"""Task oracle on the real MuJoCo scene: the state is SET DIRECTLY (joints, block poses, a block put between
the fingers), one still step lets physics and contacts settle, and exactly the expected task must fire."""

import mujoco
import numpy as np
import pytest

from lerobot_spil.envs.calvin.chains import block_slots, initial_condition_to_obs
from lerobot_spil.envs.calvin.tasks import TaskOracle

ORACLE = TaskOracle()
OPEN, CLOSE = 1.0, -1.0
# red on the desk, blue on the shelf's left, pink on its right; door right, drawer closed, lights off
BASE_STATE = {"led": 0, "lightbulb": 0, "slider": "right", "drawer": "closed", "red_block": "table",
              "blue_block": "slider_left", "pink_block": "slider_right", "grasped": 0}  # fmt: skip


@pytest.fixture(scope="module")
def sim():
    from lerobot_spil.envs.calvin.sim import CalvinSim

    s = CalvinSim("D", render=False)
    yield s
    s.close()


def start_from(sim, **changes):
    robot_obs, scene_obs = initial_condition_to_obs({**BASE_STATE, **changes}, "D", sim.block_names)
    sim.reset(robot_obs, scene_obs)
    still(sim)
    return sim.get_info()


def still(sim, steps=1, gripper=OPEN):
    for _ in range(steps):
        sim.step(np.array([0, 0, 0, 0, 0, 0, gripper]))


def qpos_adr(sim, joint):
    return sim.model.jnt_qposadr[sim.model.joint(joint).id]


def set_joint(sim, joint, value):
    sim.data.qpos[qpos_adr(sim, joint)] = value
    mujoco.mj_forward(sim.model, sim.data)


def set_block(sim, name, pos=None, yaw=None):
    adr = sim.model.jnt_qposadr[sim.model.body(name).jntadr[0]]
    if pos is not None:
        sim.data.qpos[adr : adr + 3] = pos
    if yaw is not None:
        sim.data.qpos[adr + 3 : adr + 7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    dof = sim.model.jnt_dofadr[sim.model.body(name).jntadr[0]]
    sim.data.qvel[dof : dof + 6] = 0
    mujoco.mj_forward(sim.model, sim.data)


def block_pos(sim, name):
    adr = sim.model.jnt_qposadr[sim.model.body(name).jntadr[0]]
    return sim.data.qpos[adr : adr + 3].copy()


def block_yaw(sim, name):
    adr = sim.model.jnt_qposadr[sim.model.body(name).jntadr[0]]
    w, _, _, z = sim.data.qpos[adr + 3 : adr + 7]
    return 2 * np.arctan2(z, w)


def put_in_gripper(sim, name):
    """Teleport a block between the open fingers at the TCP, across their closing axis, and close on it."""
    axis = sim.data.xaxis[sim.model.joint("panda_finger_joint1").id]
    tcp, _ = sim.tcp_pose()
    set_block(sim, name, pos=tcp, yaw=np.arctan2(-axis[0], axis[1]))  # block's 4 cm side along the fingers
    for finger in ("panda_finger_joint1", "panda_finger_joint2"):
        sim.data.qpos[qpos_adr(sim, finger)] = 0.028
    mujoco.mj_forward(sim.model, sim.data)
    still(sim, steps=3, gripper=CLOSE)


def drawer_spot(sim):
    """A point above the middle of the open drawer's floor (from the drawer body's current pose)."""
    body = sim.model.body("drawer_link").id
    return sim.data.xpos[body] + np.array([0.0, -0.06, 0.03])


def assert_fires(start, end, expected):
    assert ORACLE.completed(start, end) == set(expected)


@pytest.mark.parametrize(
    ("changes", "joint", "value", "expected"),
    [
        ({}, "base__drawer", 0.20, "open_drawer"),
        ({"drawer": "open"}, "base__drawer", 0.02, "close_drawer"),
        ({}, "base__slide", 0.25, "move_slider_left"),
        ({"slider": "left"}, "base__slide", 0.05, "move_slider_right"),
        ({}, "base__switch", 0.088, "turn_on_lightbulb"),
        ({"lightbulb": 1}, "base__switch", 0.0, "turn_off_lightbulb"),
    ],
)
def test_articulations_set_by_joint(sim, changes, joint, value, expected):
    start = start_from(sim, **changes)
    set_joint(sim, joint, value)
    still(sim)
    assert_fires(start, sim.get_info(), {expected})


def press_button(sim, force=10.0):
    """Hold the button down for one step with a force on its joint (its spring beats a teleported press)."""
    dof = sim.model.joint("base__button").dofadr[0]
    sim.data.qfrc_applied[dof] = force
    still(sim)
    sim.data.qfrc_applied[dof] = 0.0


def test_button_press_toggles_led(sim):
    start = start_from(sim)
    press_button(sim)  # past the midpoint: the rising edge toggles the LED
    on = sim.get_info()
    assert_fires(start, on, {"turn_on_led"})
    still(sim, steps=15)  # the spring lets the button come back up; the LED stays on
    up = sim.get_info()
    assert up["scene_info"]["lights"]["led"]["logical_state"] == 1
    assert_fires(on, up, set())
    press_button(sim)
    assert_fires(up, sim.get_info(), {"turn_off_led"})


@pytest.mark.parametrize(("block", "changes", "expected"), [
    ("block_red", {}, "lift_red_block_table"),
    ("block_blue", {}, "lift_blue_block_slider"),
    ("block_pink", {"pink_block": "table", "red_block": "slider_right"}, "lift_pink_block_table"),
])  # fmt: skip
def test_lift_block_into_gripper(sim, block, changes, expected):
    start = start_from(sim, **changes)
    put_in_gripper(sim, block)
    end = sim.get_info()
    assert end["scene_info"]["movable_objects"][block]["contacts"] == {("robot", "base_link")}
    assert_fires(start, end, {expected})


@pytest.mark.parametrize(("delta", "expected"), [(np.deg2rad(90), "rotate_red_block_left"),
                                                 (np.deg2rad(-90), "rotate_red_block_right"),
                                                 (np.deg2rad(45), None)])  # fmt: skip
def test_rotate_block_in_place(sim, delta, expected):
    start = start_from(sim)
    set_block(sim, "block_red", yaw=block_yaw(sim, "block_red") + delta)
    still(sim)
    assert_fires(start, sim.get_info(), {expected} if expected else set())


def test_push_block_along_the_desk(sim):
    start = start_from(sim, blue_block="table", pink_block="slider_right")
    red, blue = block_pos(sim, "block_red"), block_pos(sim, "block_blue")
    sign = 1.0 if blue[0] < red[0] else -1.0  # away from the other block on the desk
    set_block(sim, "block_red", pos=red + [sign * 0.12, 0, 0])
    still(sim)
    assert_fires(start, sim.get_info(), {f"push_red_block_{'right' if sign > 0 else 'left'}"})


def test_push_into_open_drawer(sim):
    start = start_from(sim, drawer="open")
    set_block(sim, "block_red", pos=drawer_spot(sim))
    still(sim, steps=5)
    end = sim.get_info()
    assert ("table", "drawer_link") in end["scene_info"]["movable_objects"]["block_red"]["contacts"]
    assert_fires(start, end, {"push_into_drawer"})


@pytest.mark.parametrize(("place", "expected"), [("drawer", "place_in_drawer"), ("slider", "place_in_slider")])
def test_place_held_block(sim, place, expected):
    start_from(sim, drawer="open", blue_block="table")
    put_in_gripper(sim, "block_red")
    held = sim.get_info()
    assert held["robot_info"]["contacts"] == {("block_red", "base_link")}
    shelf_left = np.array(block_slots("D").slider_left) + [0, 0, 0.005]  # free: blue moved to the desk
    spot = drawer_spot(sim) if place == "drawer" else shelf_left
    set_block(sim, "block_red", pos=spot)
    still(sim, steps=5)
    assert_fires(held, sim.get_info(), {expected})


def test_stack_then_unstack(sim):
    start = start_from(sim, blue_block="table")
    blue = block_pos(sim, "block_blue")
    set_block(sim, "block_red", pos=blue + [0, 0, 0.045], yaw=block_yaw(sim, "block_blue"))
    still(sim, steps=8)
    stacked = sim.get_info()
    assert stacked["scene_info"]["movable_objects"]["block_red"]["contacts"] == {("block_blue", "base_link")}
    assert_fires(start, stacked, {"stack_block"})
    set_block(sim, "block_red", pos=blue + [-0.15 if blue[0] > 0.1 else 0.15, 0, 0.001])
    still(sim, steps=3)
    assert_fires(stacked, sim.get_info(), {"unstack_block"})
