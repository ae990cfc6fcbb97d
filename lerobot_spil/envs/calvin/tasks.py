"""CALVIN's 34 tasks: success conditions (the task oracle), categories and the symbolic table for chains.

The oracle decides which tasks were completed between the ``info`` at the start of a subtask and the
current ``info`` (layout in ``notes/contracts.md`` §A, same keys as calvin_env's ``get_info()``), with the
conditions and thresholds of calvin_env's ``envs/tasks.py`` + ``conf/tasks/new_playtable_tasks.yaml``.
PyBullet contacts ``(uid, link)`` become ``(body, link)`` name pairs here; where calvin_env compares body
uids only, so do we (``_bodies``).

The symbolic table (conditions and effects over slider, drawer, lights, block places and "grasped") and the
11 task categories are those of calvin_agent's ``evaluation/multistep_sequences.py``; ``chains.py`` uses
them to build LH-MTLC chains.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

COLORS = ("red", "blue", "pink")
BLOCKS = tuple(f"block_{c}" for c in COLORS)
ROBOT = "robot"
TABLE = "table"

# Task names in calvin_agent's symbolic-table order: chain sampling draws from this list, so the order is
# part of the reproducibility of chains (same as CALVIN's for the same seed).
TASK_NAMES: tuple[str, ...] = (
    *(f"rotate_{c}_block_{d}" for c in COLORS for d in ("right", "left")),
    *(f"push_{c}_block_{d}" for c in COLORS for d in ("right", "left")),
    "move_slider_left",
    "move_slider_right",
    "open_drawer",
    "close_drawer",
    *(f"lift_{c}_block_{s}" for c in COLORS for s in ("table", "slider", "drawer")),
    "place_in_slider",
    "place_in_drawer",
    "stack_block",
    "unstack_block",
    "turn_on_lightbulb",
    "turn_off_lightbulb",
    "turn_on_led",
    "turn_off_led",
    "push_into_drawer",
)

# Thresholds of new_playtable_tasks.yaml / tasks.py (metres, degrees, joint units as in scene_obs).
ROTATE_Z_DEG = 60.0  # rotate_object: |relative yaw| must exceed this ...
ROTATE_Z_MAX_DEG = 180.0  # ... and stay below this
ROTATE_XY_MAX_DEG = 30.0  # roll and pitch of the relative rotation must stay below this
ROTATE_MAX_MOVE = 0.1  # the block may move at most this far (m) while rotated
PUSH_DX = 0.1  # push_object: x displacement (m), + = right, - = left
SLIDER_DELTA = 0.15  # move_door_rel('base__slide', ±0.15)
DRAWER_DELTA = 0.12  # move_door_rel('base__drawer', ±0.12)
LIFT_DZ = {"table": 0.05, "slider": 0.03, "drawer": 0.05}  # lift_object z threshold per start surface
LIFT_SURFACE_LINK = {"table": "base_link", "slider": "plank_link", "drawer": "drawer_link"}
STACK_MAX_VEL = 1.0  # stack/unstack: every lin/ang velocity component below this

# The 11 categories of multistep_sequences.py: no two tasks of one category in a chain.
CATEGORY_NAMES = {
    1: "rotate_push",
    2: "slider",
    3: "drawer",
    4: "lift_table",
    5: "lift_slider",
    6: "lift_drawer",
    7: "place",
    8: "lights",
    9: "push_into_drawer",
    10: "stack",
    11: "unstack",
}


def _category(task: str) -> int:
    if task.startswith(("rotate_", "push_")) and task != "push_into_drawer":
        return 1
    if task.startswith("move_slider"):
        return 2
    if task.endswith("_drawer") and task.startswith(("open", "close")):
        return 3
    if task.startswith("lift_"):
        return {"table": 4, "slider": 5, "drawer": 6}[task.rsplit("_", 1)[1]]
    if task.startswith("place_in"):
        return 7
    if task.startswith("turn_"):
        return 8
    return {"push_into_drawer": 9, "stack_block": 10, "unstack_block": 11}[task]


TASK_CATEGORIES: dict[str, int] = {t: _category(t) for t in TASK_NAMES}


def check_task_names(tasks: Iterable[str], what: str = "task") -> list[str]:
    """Return ``tasks`` as a list, raising a ValueError that lists the valid names for any unknown one."""
    tasks = list(tasks)
    unknown = [t for t in tasks if t not in TASK_CATEGORIES]
    if unknown:
        raise ValueError(f"unknown {what} name(s) {unknown}; valid CALVIN tasks are: {', '.join(TASK_NAMES)}")
    return tasks


def split_task_list(text: str) -> list[str]:
    """Task names from a comma-separated command-line value (blanks around names ignored; not validated)."""
    return [t.strip() for t in text.split(",") if t.strip()]


# ----------------------------------------------------------------------------------------------------------
# Reading the info dict


def _obj(info: Mapping, name: str) -> Mapping:
    try:
        return info["scene_info"]["movable_objects"][name]
    except KeyError as e:
        raise KeyError(f"info has no scene_info.movable_objects[{name!r}] (missing key {e})") from e


def _pairs(contacts: Iterable) -> set[tuple[str, str]]:
    return {(str(b), str(link)) for b, link in contacts}


def _bodies(contacts: Iterable) -> set[str]:
    return {str(b) for b, _ in contacts}


def _pos(obj: Mapping) -> np.ndarray:
    return np.asarray(obj["current_pos"], dtype=float)


# ----------------------------------------------------------------------------------------------------------
# The base task functions of calvin_env (one per kind of task)


def _quat_mul_xyzw(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ])  # fmt: skip


def relative_euler_xyz_deg(start_orn, end_orn) -> np.ndarray:
    """Euler angles (extrinsic xyz, degrees) of end·start⁻¹ for xyzw quaternions.

    Same as ``(Rotation.from_quat(end) * Rotation.from_quat(start).inv()).as_euler("xyz", degrees=True)``
    (what calvin_env computes) away from pitch ±90°, where the roll/yaw split is arbitrary but |pitch| ≥ 30°
    fails the rotation test either way — and ~50× faster, which matters to the annotator's many oracle calls.
    """
    s = np.asarray(start_orn, dtype=float)
    e = np.asarray(end_orn, dtype=float)
    s = s / np.linalg.norm(s)
    e = e / np.linalg.norm(e)
    x, y, z, w = _quat_mul_xyzw(e, np.array([-s[0], -s[1], -s[2], s[3]]))
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    r10 = 2 * (x * y + w * z)
    r00 = 1 - 2 * (y * y + z * z)
    return np.degrees([np.arctan2(r21, r22), np.arcsin(np.clip(-r20, -1.0, 1.0)), np.arctan2(r10, r00)])


def rotate_object(obj_name: str, z_degrees: float, start: Mapping, end: Mapping) -> bool:
    """Yaw of end·start⁻¹ beyond ``z_degrees`` (sign = direction), little roll/pitch and motion, not held only."""
    s, e = _obj(start, obj_name), _obj(end, obj_name)
    if np.linalg.norm(_pos(e) - _pos(s)) > ROTATE_MAX_MOVE:
        return False
    if not (_bodies(e["contacts"]) - {ROBOT}):  # must rest on something besides the gripper
        return False
    x, y, z = relative_euler_xyz_deg(s["current_orn"], e["current_orn"])
    small_xy = abs(x) < ROTATE_XY_MAX_DEG and abs(y) < ROTATE_XY_MAX_DEG
    if z_degrees > 0:
        return bool(z_degrees < z < ROTATE_Z_MAX_DEG and small_xy)
    return bool(z_degrees > z > -ROTATE_Z_MAX_DEG and small_xy)


def push_object(obj_name: str, x_direction: float, start: Mapping, end: Mapping) -> bool:
    """x displacement beyond ``x_direction`` while keeping (at least) the same non-robot surface contacts."""
    s, e = _obj(start, obj_name), _obj(end, obj_name)
    start_c = {c for c in _pairs(s["contacts"]) if c[0] != ROBOT}
    end_c = {c for c in _pairs(e["contacts"]) if c[0] != ROBOT}
    if not (start_c and end_c and start_c <= end_c):
        return False
    dx = float(_pos(e)[0] - _pos(s)[0])
    return dx > x_direction if x_direction > 0 else dx < x_direction


def lift_object(obj_name: str, z_direction: float, surface_link: str, start: Mapping, end: Mapping) -> bool:
    """Raised by more than ``z_direction`` from (table, surface_link), touching only the robot at the end."""
    s, e = _obj(start, obj_name), _obj(end, obj_name)
    end_bodies = _bodies(e["contacts"])
    return bool(
        _pos(e)[2] - _pos(s)[2] > z_direction
        and end_bodies == {ROBOT}
        and (TABLE, surface_link) in _pairs(s["contacts"])
    )


def place_object(dest_link: str, start: Mapping, end: Mapping) -> bool:
    """The one block held (touching only the robot) at start is released onto (table, dest_link)."""
    robot_start = _bodies(start["robot_info"]["contacts"])
    if len(robot_start) != 1:
        return False
    (obj_name,) = robot_start
    if obj_name in _bodies(end["robot_info"]["contacts"]):
        return False
    if obj_name not in start["scene_info"]["movable_objects"]:
        return False
    return bool(
        _bodies(_obj(start, obj_name)["contacts"]) == {ROBOT}
        and (TABLE, dest_link) in _pairs(_obj(end, obj_name)["contacts"])
    )


def push_object_into(
    obj_names: Iterable[str], src_link: str, dest_link: str, start: Mapping, end: Mapping, strict: bool
) -> bool:
    """Any block goes from touching only (table, src_link) to touching (table, dest_link).

    calvin_env's docstring says the robot may touch the block neither at start nor at end, but its code
    compares a body uid against a set of (uid, link) pairs, so that test never fails: in effect only the
    "exactly one start contact" rule keeps the robot out at the start. ``strict=False`` (default) is that
    effective behaviour, the one CALVIN's numbers were measured with; ``strict=True`` adds the documented
    robot rule.
    """
    for name in obj_names:
        start_c, end_c = _pairs(_obj(start, name)["contacts"]), _pairs(_obj(end, name)["contacts"])
        if strict and ROBOT in _bodies(start_c | end_c):
            continue
        if len(start_c) == 1 and (TABLE, src_link) in start_c and (TABLE, dest_link) in end_c:
            return True
    return False


def move_door_rel(joint: str, threshold: float, start: Mapping, end: Mapping) -> bool:
    """Joint ``joint`` moved by more than ``threshold`` (signed) since the start."""
    delta = float(end["scene_info"]["doors"][joint]["current_state"]) - float(
        start["scene_info"]["doors"][joint]["current_state"]
    )
    return delta > threshold if threshold > 0 else delta < threshold


def toggle_light(light: str, from_state: int, to_state: int, start: Mapping, end: Mapping) -> bool:
    """Logical light state went from ``from_state`` (at start) to ``to_state`` (now)."""
    return (
        int(start["scene_info"]["lights"][light]["logical_state"]) == from_state
        and int(end["scene_info"]["lights"][light]["logical_state"]) == to_state
    )


def _slow(obj: Mapping) -> bool:
    return bool(
        np.all(np.abs(np.asarray(obj["current_lin_vel"])) < STACK_MAX_VEL)
        and np.all(np.abs(np.asarray(obj["current_ang_vel"])) < STACK_MAX_VEL)
    )


def stack_objects(start: Mapping, end: Mapping) -> bool:
    """Some block touched no block at start and now rests on blocks only, at rest (velocities < 1)."""
    blocks = set(start["scene_info"]["movable_objects"])
    for name in blocks:
        s, e = _bodies(_obj(start, name)["contacts"]), _bodies(_obj(end, name)["contacts"])
        if not (blocks & s) and (blocks & e) and not (e - blocks) and _slow(_obj(end, name)):
            return True
    return False


def unstack_objects(start: Mapping, end: Mapping) -> bool:
    """Some block rested on blocks only at start (at rest) and now touches no block."""
    blocks = set(start["scene_info"]["movable_objects"])
    for name in blocks:
        s, e = _bodies(_obj(start, name)["contacts"]), _bodies(_obj(end, name)["contacts"])
        if (blocks & s) and not (s - blocks) and not (blocks & e) and _slow(_obj(start, name)):
            return True
    return False


# ----------------------------------------------------------------------------------------------------------
# The oracle

Check = Callable[[Mapping, Mapping], bool]


def _task_checks(strict_push_into: bool) -> dict[str, Check]:
    checks: dict[str, Check] = {}
    for c in COLORS:
        block = f"block_{c}"
        checks[f"rotate_{c}_block_right"] = lambda s, e, b=block: rotate_object(b, -ROTATE_Z_DEG, s, e)
        checks[f"rotate_{c}_block_left"] = lambda s, e, b=block: rotate_object(b, ROTATE_Z_DEG, s, e)
        checks[f"push_{c}_block_right"] = lambda s, e, b=block: push_object(b, PUSH_DX, s, e)
        checks[f"push_{c}_block_left"] = lambda s, e, b=block: push_object(b, -PUSH_DX, s, e)
        for surface, link in LIFT_SURFACE_LINK.items():
            checks[f"lift_{c}_block_{surface}"] = lambda s, e, b=block, dz=LIFT_DZ[surface], ln=link: lift_object(
                b, dz, ln, s, e
            )
    checks["move_slider_left"] = lambda s, e: move_door_rel("base__slide", SLIDER_DELTA, s, e)
    checks["move_slider_right"] = lambda s, e: move_door_rel("base__slide", -SLIDER_DELTA, s, e)
    checks["open_drawer"] = lambda s, e: move_door_rel("base__drawer", DRAWER_DELTA, s, e)
    checks["close_drawer"] = lambda s, e: move_door_rel("base__drawer", -DRAWER_DELTA, s, e)
    checks["place_in_slider"] = lambda s, e: place_object("plank_link", s, e)
    checks["place_in_drawer"] = lambda s, e: place_object("drawer_link", s, e)
    checks["stack_block"] = stack_objects
    checks["unstack_block"] = unstack_objects
    checks["turn_on_lightbulb"] = lambda s, e: toggle_light("lightbulb", 0, 1, s, e)
    checks["turn_off_lightbulb"] = lambda s, e: toggle_light("lightbulb", 1, 0, s, e)
    checks["turn_on_led"] = lambda s, e: toggle_light("led", 0, 1, s, e)
    checks["turn_off_led"] = lambda s, e: toggle_light("led", 1, 0, s, e)
    checks["push_into_drawer"] = lambda s, e: push_object_into(
        BLOCKS, "base_link", "drawer_link", s, e, strict=strict_push_into
    )
    return {t: checks[t] for t in TASK_NAMES}


class TaskOracle:
    """calvin_env's ``Tasks``: which of the 34 tasks were achieved between two ``info`` dicts.

    ``completed(start_info, current_info, {subtask})`` is CALVIN's ``get_task_info_for_set`` — the check the
    evaluation runs after every step against the ``info`` taken at the start of the subtask.
    """

    def __init__(self, strict_push_into: bool = False):
        self.strict_push_into = strict_push_into  # see push_object_into
        self._checks = _task_checks(strict_push_into)

    def completed(
        self, start_info: Mapping[str, Any], current_info: Mapping[str, Any], tasks: Iterable[str] | None = None
    ) -> set[str]:
        """Names of the tasks (of ``tasks``, default all 34) whose success condition holds."""
        names = TASK_NAMES if tasks is None else check_task_names(tasks)
        return {t for t in names if self._checks[t](start_info, current_info)}


# ----------------------------------------------------------------------------------------------------------
# Symbolic conditions and effects (multistep_sequences.py)
#
# A symbolic state has the keys of SYMBOLIC_KEYS: led, lightbulb in {0, 1}; slider in {"left", "right"};
# drawer in {"open", "closed"}; red_block/blue_block/pink_block in {"table", "slider_left", "slider_right",
# "drawer", "grasped", "stacked_top", "stacked_bottom"}; grasped in {0, 1}.

SYMBOLIC_KEYS = ("led", "lightbulb", "slider", "drawer", "red_block", "blue_block", "pink_block", "grasped")
SymbolicState = dict[str, Any]


@dataclass(frozen=True)
class Transition:
    """One symbolic rule of a task: if every ``condition`` key has one of its allowed values, apply ``effect``."""

    condition: tuple[tuple[str, tuple[Any, ...]], ...]  # (key, allowed values)
    effect: tuple[tuple[str, Any], ...]  # (key, new value)

    def applies(self, state: Mapping[str, Any]) -> bool:
        return all(state[k] in allowed for k, allowed in self.condition)

    def apply(self, state: Mapping[str, Any]) -> SymbolicState:
        return {**state, **dict(self.effect)}


def _rule(condition: Mapping[str, Any], effect: Mapping[str, Any]) -> Transition:
    cond = tuple((k, tuple(v) if isinstance(v, (list, tuple)) else (v,)) for k, v in condition.items())
    return Transition(cond, tuple(effect.items()))


def _symbolic_table() -> dict[str, tuple[Transition, ...]]:
    table: dict[str, list[Transition]] = {t: [] for t in TASK_NAMES}
    keys = [f"{c}_block" for c in COLORS]
    for c, key in zip(COLORS, keys, strict=True):
        on_table = _rule({key: "table", "grasped": 0}, {key: "table"})
        for d in ("right", "left"):
            table[f"rotate_{c}_block_{d}"].append(on_table)
            table[f"push_{c}_block_{d}"].append(on_table)
        table[f"lift_{c}_block_table"].append(_rule({key: "table", "grasped": 0}, {key: "grasped", "grasped": 1}))
        # A block on one side of the sliding cabinet can be reached when the door is on the other side.
        for side, door in (("slider_left", "right"), ("slider_right", "left")):
            table[f"lift_{c}_block_slider"].append(
                _rule({key: side, "slider": door, "grasped": 0}, {key: "grasped", "grasped": 1})
            )
        table[f"lift_{c}_block_drawer"].append(
            _rule({key: "drawer", "drawer": "open", "grasped": 0}, {key: "grasped", "grasped": 1})
        )
        # Placing in the cabinet puts the block on the open side (the side the door is at).
        for door in ("right", "left"):
            table["place_in_slider"].append(
                _rule({key: "grasped", "slider": door, "grasped": 1}, {key: f"slider_{door}", "grasped": 0})
            )
        table["place_in_drawer"].append(
            _rule({key: "grasped", "drawer": "open", "grasped": 1}, {key: "drawer", "grasped": 0})
        )
        for other in keys:
            if other == key:
                continue
            table["stack_block"].append(
                _rule(
                    {key: "grasped", other: "table", "grasped": 1},
                    {key: "stacked_top", other: "stacked_bottom", "grasped": 0},
                )
            )
            table["unstack_block"].append(
                _rule({key: "stacked_top", other: "stacked_bottom", "grasped": 0}, {key: "table", other: "table"})
            )
        others = {o: ["slider_right", "slider_left"] for o in keys if o != key}
        table["push_into_drawer"].append(
            _rule({key: "table", **others, "drawer": "open", "grasped": 0}, {key: "drawer", "grasped": 0})
        )
    table["move_slider_left"].append(_rule({"slider": "right", "grasped": 0}, {"slider": "left"}))
    table["move_slider_right"].append(_rule({"slider": "left", "grasped": 0}, {"slider": "right"}))
    table["open_drawer"].append(_rule({"drawer": "closed", "grasped": 0}, {"drawer": "open"}))
    table["close_drawer"].append(_rule({"drawer": "open", "grasped": 0}, {"drawer": "closed"}))
    for light in ("lightbulb", "led"):
        table[f"turn_on_{light}"].append(_rule({light: 0, "grasped": 0}, {light: 1}))
        table[f"turn_off_{light}"].append(_rule({light: 1, "grasped": 0}, {light: 0}))
    return {t: tuple(rules) for t, rules in table.items()}


SYMBOLIC_TABLE: dict[str, tuple[Transition, ...]] = _symbolic_table()


def next_symbolic_states(state: Mapping[str, Any], task: str) -> list[SymbolicState]:
    """The states ``task`` can lead to from ``state`` (one per applicable rule; CALVIN's ``valid_task``)."""
    check_task_names([task])
    return [rule.apply(state) for rule in SYMBOLIC_TABLE[task] if rule.applies(state)]


def symbolic_preconditions_hold(task: str, state: Mapping[str, Any]) -> bool:
    """True when exactly one rule of ``task`` applies — the test CALVIN's chain sampler uses."""
    return len(next_symbolic_states(state, task)) == 1
