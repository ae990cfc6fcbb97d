"""Task oracle on synthetic ``info`` dicts (contract §A layout): every task family, thresholds, and that exactly
the expected task fires. The oracle on the real simulator (state set directly) is in test_calvin_tasks_sim.py."""

import copy

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lerobot_spil.envs.calvin.tasks import (
    CATEGORY_NAMES,
    SYMBOLIC_TABLE,
    TASK_CATEGORIES,
    TASK_NAMES,
    TaskOracle,
    next_symbolic_states,
)

ORACLE = TaskOracle()
TABLE = ("table", "base_link")
DRAWER = ("table", "drawer_link")
PLANK = ("table", "plank_link")
ROBOT = ("robot", "base_link")


def make_info(blocks=None, slider=0.0, drawer=0.0, lightbulb=0, led=0, robot_contacts=()):
    """A synthetic info; ``blocks`` maps block name -> dict(pos, yaw, contacts, lin_vel, ang_vel, rot)."""
    defaults = {
        "block_red": {"pos": (0.05, -0.12, 0.46), "contacts": {TABLE}},
        "block_blue": {"pos": (0.23, -0.12, 0.46), "contacts": {TABLE}},
        "block_pink": {"pos": (-0.24, 0.09, 0.461), "contacts": {PLANK}},
    }
    for name, spec in (blocks or {}).items():
        defaults[name] = {**defaults[name], **spec}
    movable = {}
    for name, spec in defaults.items():
        rot = spec.get("rot", Rotation.from_euler("z", spec.get("yaw", 1.57)))
        movable[name] = {
            "current_pos": np.array(spec["pos"], dtype=float),
            "current_orn": rot.as_quat(),  # xyzw like PyBullet
            "contacts": set(spec["contacts"]),
            "current_lin_vel": np.array(spec.get("lin_vel", (0.0, 0.0, 0.0))),
            "current_ang_vel": np.array(spec.get("ang_vel", (0.0, 0.0, 0.0))),
        }
    return {
        "robot_info": {
            "tcp_pos": np.zeros(3),
            "tcp_orn": np.array([0, 0, 0, 1.0]),
            "gripper_opening_width": 0.08,
            "contacts": set(robot_contacts),
        },
        "scene_info": {
            "doors": {"base__slide": {"current_state": slider}, "base__drawer": {"current_state": drawer}},
            "buttons": {"base__button": {"joint_state": 0.0}},
            "switches": {"base__switch": {"joint_state": 0.088 * lightbulb}},
            "lights": {"lightbulb": {"logical_state": lightbulb}, "led": {"logical_state": led}},
            "movable_objects": movable,
        },
    }


def fired(start, end):
    return ORACLE.completed(start, end)


def test_34_tasks_11_categories():
    assert len(TASK_NAMES) == len(set(TASK_NAMES)) == 34
    assert set(TASK_CATEGORIES.values()) == set(CATEGORY_NAMES) == set(range(1, 12))
    counts = {c: sum(1 for v in TASK_CATEGORIES.values() if v == c) for c in CATEGORY_NAMES}
    assert counts == {1: 12, 2: 2, 3: 2, 4: 3, 5: 3, 6: 3, 7: 2, 8: 4, 9: 1, 10: 1, 11: 1}
    assert TASK_CATEGORIES["push_into_drawer"] == 9 and TASK_CATEGORIES["push_red_block_left"] == 1


def test_nothing_changed_nothing_fires():
    info = make_info()
    assert fired(info, copy.deepcopy(info)) == set()


@pytest.mark.parametrize("color", ["red", "blue"])
@pytest.mark.parametrize(("deg", "expected"), [(75, "left"), (-75, "right"), (55, None), (-55, None), (179, "left")])
def test_rotate(color, deg, expected):
    name = f"block_{color}"
    start = make_info()
    end = make_info({name: {"yaw": 1.57 + np.deg2rad(deg)}})
    assert fired(start, end) == ({f"rotate_{color}_block_{expected}"} if expected else set())


def test_rotate_rejects_tilt_motion_and_held_only():
    start = make_info()
    tilted = Rotation.from_euler("xyz", [35, 0, 0], degrees=True) * Rotation.from_euler("z", 1.57 + 1.4)
    assert fired(start, make_info({"block_red": {"rot": tilted}})) == set()
    # rotated but moved 0.11 m (> 0.1): not a rotation (and |dx| 0.11 makes it a push to the right)
    moved = make_info({"block_red": {"yaw": 1.57 + 1.4, "pos": (0.16, -0.12, 0.46)}})
    assert fired(start, moved) == {"push_red_block_right"}
    # rotated while touching only the robot (held in the air): not counted
    held = make_info(
        {"block_red": {"yaw": 1.57 + 1.4, "contacts": {ROBOT}}}, robot_contacts={("block_red", "base_link")}
    )
    assert "rotate_red_block_left" not in fired(start, held)


@pytest.mark.parametrize(
    ("dx", "expected"), [(0.12, "push_blue_block_right"), (-0.12, "push_blue_block_left"), (0.09, None)]
)
def test_push(dx, expected):
    start = make_info()
    end = make_info({"block_blue": {"pos": (0.23 + dx, -0.12, 0.46), "contacts": {TABLE, ROBOT}}})
    assert fired(start, end) == ({expected} if expected else set())


def test_push_needs_same_surface_contacts():
    start = make_info()
    lifted = make_info({"block_blue": {"pos": (0.36, -0.12, 0.46), "contacts": {ROBOT}}})
    assert fired(start, lifted) == set()
    # moved 0.13 m right but now in the drawer: not a push right (it is a push into the drawer)
    onto_drawer = make_info({"block_blue": {"pos": (0.36, -0.3, 0.35), "contacts": {DRAWER}}})
    assert fired(start, onto_drawer) == {"push_into_drawer"}


@pytest.mark.parametrize(
    ("joint", "before", "after", "expected"),
    [
        ("slider", 0.0, 0.16, "move_slider_left"),
        ("slider", 0.28, 0.12, "move_slider_right"),
        ("slider", 0.0, 0.14, None),
        ("drawer", 0.0, 0.13, "open_drawer"),
        ("drawer", 0.22, 0.09, "close_drawer"),
        ("drawer", 0.0, 0.11, None),
    ],
)
def test_doors(joint, before, after, expected):
    assert fired(make_info(**{joint: before}), make_info(**{joint: after})) == ({expected} if expected else set())


@pytest.mark.parametrize(
    ("light", "before", "after", "expected"),
    [("lightbulb", 0, 1, "turn_on_lightbulb"), ("lightbulb", 1, 0, "turn_off_lightbulb"),
     ("led", 0, 1, "turn_on_led"), ("led", 1, 0, "turn_off_led"), ("led", 1, 1, None)],
)  # fmt: skip
def test_lights(light, before, after, expected):
    assert fired(make_info(**{light: before}), make_info(**{light: after})) == ({expected} if expected else set())


@pytest.mark.parametrize(
    ("surface", "start_contact", "dz", "expected"),
    [("table", TABLE, 0.06, True), ("table", TABLE, 0.04, False), ("slider", PLANK, 0.035, True),
     ("slider", PLANK, 0.025, False), ("drawer", DRAWER, 0.06, True)],
)  # fmt: skip
def test_lift_thresholds_per_surface(surface, start_contact, dz, expected):
    start = make_info({"block_red": {"pos": (0.0, 0.0, 0.46), "contacts": {start_contact}}})
    end = make_info(
        {"block_red": {"pos": (0.0, 0.0, 0.46 + dz), "contacts": {ROBOT}}}, robot_contacts={("block_red", "base_link")}
    )
    assert fired(start, end) == ({f"lift_red_block_{surface}"} if expected else set())


def test_lift_requires_robot_only_at_end():
    start = make_info()
    still_touching_table = make_info({"block_red": {"pos": (0.05, -0.12, 0.52), "contacts": {ROBOT, TABLE}}})
    assert fired(start, still_touching_table) == set()
    flying = make_info({"block_red": {"pos": (0.05, -0.12, 0.52), "contacts": set()}})
    assert fired(start, flying) == set()


@pytest.mark.parametrize(("link", "task"), [(DRAWER, "place_in_drawer"), (PLANK, "place_in_slider")])
def test_place(link, task):
    held = {"block_blue": {"pos": (0.0, 0.0, 0.55), "contacts": {ROBOT}}}
    start = make_info(held, robot_contacts={("block_blue", "base_link")})
    end = make_info({"block_blue": {"pos": (0.0, 0.0, 0.45), "contacts": {link}}})
    assert fired(start, end) == {task}
    # still held at the end: not placed
    end_held = make_info({"block_blue": {"pos": (0.0, 0.0, 0.45), "contacts": {link, ROBOT}}},
                         robot_contacts={("block_blue", "base_link")})  # fmt: skip
    assert task not in fired(start, end_held)
    # robot touching two things at the start (block and desk): calvin_env does not count it
    start_two = make_info(held, robot_contacts={("block_blue", "base_link"), TABLE})
    assert task not in fired(start_two, end)


def test_stack_and_unstack():
    start = make_info()
    on_blue = {"block_red": {"pos": (0.23, -0.12, 0.50), "contacts": {("block_blue", "base_link")}}}
    stacked = make_info({**on_blue, "block_blue": {"contacts": {TABLE, ("block_red", "base_link")}}})
    assert fired(start, stacked) == {"stack_block"}
    fast = make_info({"block_red": {**on_blue["block_red"], "lin_vel": (0, 0, -1.5)},
                      "block_blue": {"contacts": {TABLE, ("block_red", "base_link")}}})  # fmt: skip
    assert fired(start, fast) == set()
    # unstack: the top block goes back to the table (1 m/s limit applies to the start state)
    back = make_info({"block_red": {"pos": (0.05, -0.12, 0.46), "contacts": {TABLE}}})
    assert fired(stacked, back) == {"unstack_block"}


@pytest.mark.parametrize("strict", [False, True])
def test_push_into_drawer_and_strict_variant(strict):
    oracle = TaskOracle(strict_push_into=strict)
    start = make_info(drawer=0.22)
    end = make_info({"block_red": {"pos": (0.18, -0.30, 0.35), "contacts": {DRAWER}}}, drawer=0.22)
    assert oracle.completed(start, end) == {"push_into_drawer"}
    touched = make_info({"block_red": {"pos": (0.18, -0.30, 0.35), "contacts": {DRAWER, ROBOT}}}, drawer=0.22)
    # calvin_env's code never rejects a robot contact at the end; its docstring (strict) does
    assert ("push_into_drawer" in oracle.completed(start, touched)) is (not strict)
    # the block must have touched only the desk top at the start
    start_two = make_info({"block_red": {"contacts": {TABLE, ("block_blue", "base_link")}}}, drawer=0.22)
    assert "push_into_drawer" not in oracle.completed(start_two, end)


def test_task_filter_and_unknown_names():
    start, end = make_info(drawer=0.0), make_info(drawer=0.2, lightbulb=1)
    assert ORACLE.completed(start, end) == {"open_drawer", "turn_on_lightbulb"}
    assert ORACLE.completed(start, end, {"open_drawer"}) == {"open_drawer"}
    assert ORACLE.completed(start, end, ["close_drawer"]) == set()
    with pytest.raises(
        ValueError, match="unknown task name.*open_door.*valid CALVIN tasks are: rotate_red_block_right"
    ):
        ORACLE.completed(start, end, {"open_door"})


def test_missing_block_in_info_is_named():
    start, end = make_info(), make_info()
    del end["scene_info"]["movable_objects"]["block_pink"]
    with pytest.raises(KeyError, match="block_pink"):
        ORACLE.completed(start, end, {"lift_pink_block_slider"})


def test_symbolic_table():
    assert set(SYMBOLIC_TABLE) == set(TASK_NAMES)
    state = {"led": 0, "lightbulb": 1, "slider": "right", "drawer": "closed", "red_block": "table",
             "blue_block": "slider_left", "pink_block": "slider_right", "grasped": 0}  # fmt: skip
    assert next_symbolic_states(state, "turn_off_lightbulb") == [{**state, "lightbulb": 0}]
    assert next_symbolic_states(state, "turn_on_lightbulb") == []
    assert next_symbolic_states(state, "lift_blue_block_slider") == [{**state, "blue_block": "grasped", "grasped": 1}]
    assert next_symbolic_states(state, "lift_pink_block_slider") == []  # the door covers the right side
    assert next_symbolic_states(state, "push_into_drawer") == []  # drawer closed
    opened = {**state, "drawer": "open"}
    assert next_symbolic_states(opened, "push_into_drawer") == [{**opened, "red_block": "drawer"}]
    held = {**state, "red_block": "grasped", "grasped": 1}
    assert next_symbolic_states(held, "place_in_slider") == [{**held, "red_block": "slider_right", "grasped": 0}]
    assert next_symbolic_states(held, "open_drawer") == []  # nothing else while holding a block
    two_on_table = {**state, "blue_block": "table"}
    held2 = {**two_on_table, "red_block": "grasped", "grasped": 1}
    assert next_symbolic_states(held2, "stack_block") == [
        {**held2, "red_block": "stacked_top", "blue_block": "stacked_bottom", "grasped": 0}
    ]


def test_relative_euler_matches_scipy():
    from lerobot_spil.envs.calvin.tasks import relative_euler_xyz_deg

    rng = np.random.default_rng(0)
    starts, ends = Rotation.random(300, random_state=1), Rotation.random(300, random_state=2)
    for s, e in zip(starts, ends, strict=True):
        expected = (e * s.inv()).as_euler("xyz", degrees=True)
        if abs(expected[1]) > 85:  # gimbal lock: the roll/yaw split is arbitrary (and fails |pitch| < 30 anyway)
            continue
        np.testing.assert_allclose(relative_euler_xyz_deg(s.as_quat(), e.as_quat()), expected, atol=1e-6)
    q = Rotation.from_euler("z", rng.uniform(-3, 3)).as_quat()
    np.testing.assert_allclose(relative_euler_xyz_deg(q, q), 0, atol=1e-9)
