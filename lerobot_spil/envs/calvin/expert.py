"""A scripted expert for the 34 CALVIN tasks, acting through the env's own 7-D relative action interface.

Every task is a short plan of TCP waypoints (position, yaw, gripper), grasps and releases, computed from
the *current* state of the scene: block poses from ``sim.scene_obs()``, the articulated parts from the
model's named bodies at their current joint values, sizes from ``sim.scene_params`` and the block geoms.
Nothing is written per scene beyond what the scene parameters say, so the same plan works in A–D.

Plans are generators: each ``next()`` yields one 7-D rel action (CALVIN semantics: ``xyz · 0.02 m``,
``euler · 0.05 rad`` added to the target pose, gripper ``+1`` open / ``-1`` close) computed from the
observation at that moment, so they react to what actually happened (a block that slid, a drawer that
stuck). A waypoint is reached when the TCP is within tolerance, or abandoned after a step budget.

Variation, so that demonstrations are not all alike (``ExpertConfig``): a per-plan speed (fraction of the
maximal step), temporally correlated action noise, and path variation (random approach heights, via points
and grasp offsets drawn per plan).

The expert steers the controller's *target* pose (calvin_env's ``use_target_pose``), mirroring the sim's
``target += clip(a)·(0.02 m, 0.05 rad)`` exactly, so waypoints are reached without overshoot and a motion
blocked by contact (a closed drawer, a pressed button) never winds up. What the plans respect, and why:
the hand box (0.2 m along the finger axis) and wrist must stay clear of the cabinet roof, its sloped sides
and the sliding door on the shelf; the switch sits at the edge of the reach of an upright hand (the fingers
lean forward to work it); and the blocks' rotational inertia (calvin_env's unphysical 1 kg·m²) needs ramped
in-hand turns a few millimetres above the desk (slow by default: ``ExpertConfig.block_turn_speed``).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from lerobot_spil.envs.calvin.controller import GRIPPER_CLOSE, GRIPPER_OPEN, MAX_REL_ORN, MAX_REL_POS
from lerobot_spil.envs.calvin.scene_geometry import SceneGeometry
from lerobot_spil.envs.calvin.tasks import check_task_names

# The TCP sits 0.14 m from the hand, the longer fingertips reach ~0.155 m: fingertips are this far below it.
FINGERTIP_BELOW_TCP = 0.015
# The closed finger pair is a 2.1 cm × 5.4 cm column: half thickness across the fingers, half length along them.
FINGER_HALF_THICKNESS = 0.0105
FINGER_HALF_LENGTH = 0.027
# Open fingers (0.04 m each): their inner pad faces are this far from the TCP along the closing direction.
OPEN_FINGER_INNER = 0.0439
GRASP_PAD_CLEARANCE = 0.003  # m an open finger must keep from the block's face as it comes down beside it
HAND_ABOVE_TCP_TOP = 0.14  # top of the hand box above the TCP (its bottom is 0.08 above it)
BUTTON_PRESS_DEPTH = 0.016
SHELF_STAGING_DY = 0.08  # m in front of the shelf grasp's approach point where the hand stops before going in
SHELF_APPROACH_SPEED = 0.4  # fraction of the maximal step from there to above a shelf block
SHELF_MAX_GRASP_TILT = 0.3  # rad the hand's yaw may differ from the x-aligned one for a grasp on the shelf
ROTATE_LIFT = 0.003  # m a block is raised before it is turned in the hand
SWITCH_PITCH = 0.3  # rad the fingers lean forward while working the switch (it is at the edge of the reach)
SWITCH_OVERSHOOT = 0.02  # m past the switch midpoint (where the bulb changes) the knob is moved


# Tasks that start with (or may start with) a block in the hand; all others need an empty hand.
HELD_BLOCK_TASKS = ("place_in_slider", "place_in_drawer", "stack_block")


class TaskNotFeasible(RuntimeError):
    """The expert cannot carry out the task from the current state (e.g. no block where the task needs one)."""


@dataclass
class ExpertConfig:
    """Options of the scripted expert.

    Args:
        speed: fraction of the maximal step (0.02 m, 0.05 rad) used for free motions, in (0, 1].
        speed_range: when set, each plan draws its speed uniformly from this range instead (collection).
        contact_speed: fraction of the maximal step for motions in contact (pushing, pulling, pressing).
        action_noise: std of the noise added to the translation/rotation action components (action units,
            i.e. ×0.02 m / ×0.05 rad); noise is an Ornstein–Uhlenbeck process so it drifts smoothly.
        noise_correlation: OU coefficient in [0, 1): 0 = white noise, 0.9 = strongly correlated.
        path_variation: scale (m) of the random offsets of approach heights, via points and grasp points.
        pos_tol: a waypoint counts as reached within this TCP distance (m).
        yaw_tol: ... and this yaw error (rad).
        waypoint_steps: step budget of one free-motion waypoint before the plan moves on.
        block_turn_speed: peak yaw rate of the in-hand turn of the rotate tasks, as a fraction of 0.05 rad a step.
            At 0.3 a turn takes ~70 steps to reach CALVIN's 60°, more than the 33–48 frames in which CALVIN's
            annotator needs a task done (64-frame window minus its 16–31-frame cut), so block turns are rarely
            labelled. 1.0 (with ``block_turn_ramp`` 8) reaches 60° in ~20 steps and labels them (1,133 of Table
            I's 5,138 language episodes), but SPIL trained on that data scored 0.11 against 0.45 (README, Table I).
        block_turn_ramp: steps of the linear ramp up (and down) of that yaw rate, which keeps the torque on the
            block (calvin_env's 1 kg·m² inertia) small.
    """

    speed: float = 1.0
    speed_range: tuple[float, float] | None = None
    contact_speed: float = 0.5
    action_noise: float = 0.0
    noise_correlation: float = 0.7
    path_variation: float = 0.0
    pos_tol: float = 0.006
    yaw_tol: float = 0.05
    waypoint_steps: int = 80
    block_turn_speed: float = 0.3
    block_turn_ramp: int = 15

    def __post_init__(self):
        for name in ("speed", "contact_speed", "block_turn_speed"):
            v = getattr(self, name)
            if not 0.0 < v <= 1.0:
                raise ValueError(f"ExpertConfig.{name} must be in (0, 1], got {v}")
        if self.speed_range is not None:
            lo, hi = self.speed_range
            if not 0.0 < lo <= hi <= 1.0:
                raise ValueError(f"ExpertConfig.speed_range must satisfy 0 < low <= high <= 1, got {self.speed_range}")
        if self.action_noise < 0 or self.path_variation < 0:
            raise ValueError(
                "ExpertConfig.action_noise and path_variation must be >= 0, "
                f"got {self.action_noise}, {self.path_variation}"
            )
        if not 0.0 <= self.noise_correlation < 1.0:
            raise ValueError(f"ExpertConfig.noise_correlation must be in [0, 1), got {self.noise_correlation}")
        if self.pos_tol <= 0 or self.yaw_tol <= 0 or self.waypoint_steps < 1:
            raise ValueError(
                f"ExpertConfig tolerances must be > 0 and waypoint_steps >= 1, got pos_tol={self.pos_tol}, "
                f"yaw_tol={self.yaw_tol}, waypoint_steps={self.waypoint_steps}"
            )
        if self.block_turn_ramp < 1:
            raise ValueError(f"ExpertConfig.block_turn_ramp must be >= 1, got {self.block_turn_ramp}")


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) wrapped to [-π, π)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def block_grasp_yaw(block_yaw: float, near: float) -> float:
    """TCP yaw that closes the fingers across a block's short (local y) side, the candidate (mod π) nearest
    ``near`` (so the wrist turns little and joint 7 stays inside its range)."""
    k = np.round((near - block_yaw) / np.pi)
    return float(block_yaw + k * np.pi)


class ScriptedExpert:
    """Scripted controller of the 34 CALVIN tasks for one :class:`CalvinSim`.

    ``plan(task)`` returns a generator of 7-D rel actions that the caller feeds to ``sim.step(a, "rel")``
    one by one (it reads the sim's state before each action); ``run(task)`` does that loop itself and
    reports success with the task oracle. Raises :class:`TaskNotFeasible` when the current state offers
    no way to do the task (e.g. ``lift_red_block_drawer`` with the red block on the table).
    """

    def __init__(self, sim, config: ExpertConfig | None = None, seed: int | None = None):
        self.sim = sim
        self.config = config or ExpertConfig()
        self.rng = np.random.default_rng(seed)
        self.geometry = SceneGeometry(sim)
        self._noise = np.zeros(6)
        self._speed = self.config.speed
        self._var = self.config.path_variation
        self._pitch = 0.0  # tilt of the fingers towards +y (rad, as CALVIN euler y with a negative sign)
        self._sync_target()

    # ── observation helpers ──────────────────────────────────────────────────────────────────

    def tcp(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured TCP position (3,) and CALVIN euler xyz (3,)."""
        obs = self.sim.robot_obs()
        return obs[:3].copy(), obs[3:6].copy()

    def gripper_width(self) -> float:
        return float(self.sim.robot_obs()[6])

    def _jitter(self, scale: float = 1.0) -> np.ndarray:
        """A path-variation offset (3,) of std ``path_variation · scale`` (zero without variation)."""
        if self._var <= 0:
            return np.zeros(3)
        return self.rng.normal(0.0, self._var * scale, size=3)

    # ── action primitives (generators of rel actions) ────────────────────────────────────────

    def reset(self) -> None:
        """Re-read the controller's target pose: call after ``sim.reset()`` or after actions not from this expert.

        calvin_env adds rel actions to a stored *target* pose that runs ahead of the measured TCP (the
        joints follow at their speed limit). Steering the target (not the measured TCP) to a waypoint gives
        no overshoot and no wind-up in contact. The expert mirrors the sim's update
        ``target += clip(a) · (0.02 m, 0.05 rad)`` exactly; ``sim.reset()`` sets the target to the measured
        TCP, which is where this mirror starts (or the sim's ``target_pose()``, when it offers one).
        """
        self._sync_target()

    def target_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The controller's target TCP position and CALVIN euler after the last action (CALVIN's absolute
        ``actions``)."""
        return self._target[0].copy(), self._target[1].copy()

    def _sync_target(self) -> None:
        target = getattr(self.sim, "target_pose", None)
        if callable(target):
            target = target()
        if target is not None:
            pos, eul = np.asarray(target[0], dtype=float), np.asarray(target[1], dtype=float)
            if eul.shape == (4,):  # a quaternion (wxyz, MuJoCo's order) instead of CALVIN euler
                eul = Rotation.from_quat(np.roll(eul, -1)).as_euler("xyz")
            self._target = (pos.copy(), eul.copy())
        else:
            self._target = self.tcp()

    def _action(self, pos: np.ndarray, yaw: float | None, gripper: float, speed: float, free: bool) -> np.ndarray:
        t_pos, t_eul = self._target
        cur_pos, _ = self.tcp()
        d = (np.asarray(pos) - t_pos) / MAX_REL_POS
        n = np.abs(d).max()
        if n > speed:
            d *= speed / n
        target_eul = np.array([np.pi, self._pitch, t_eul[2] if yaw is None else yaw])
        e = np.clip(wrap_angle(target_eul - t_eul) / MAX_REL_ORN, -speed, speed)
        a = np.concatenate([d, e, [gripper]])
        if free and self.config.action_noise > 0:
            rho = self.config.noise_correlation
            self._noise = rho * self._noise + np.sqrt(1 - rho**2) * self.rng.normal(0, self.config.action_noise, 6)
            # noise fades near the waypoint, so demonstrations vary in their paths but still reach their goals
            fade = min(1.0, float(np.linalg.norm(np.asarray(pos) - cur_pos)) / 0.05)
            a[:6] += fade * self._noise
        a[:6] = np.clip(a[:6], -1.0, 1.0)
        self._target = (t_pos + a[:3] * MAX_REL_POS, t_eul + a[3:6] * MAX_REL_ORN)
        return a

    def move(
        self,
        pos,
        yaw: float | None = None,
        gripper: float | None = None,
        speed: float | None = None,
        tol: float | None = None,
        max_steps: int | None = None,
        free: bool = True,
    ) -> Iterator[np.ndarray]:
        """Drive the TCP to ``pos`` (and ``yaw``) with the gripper held at ``gripper`` (default: as it is)."""
        gripper = self._gripper_cmd() if gripper is None else gripper
        speed = self._speed if speed is None else speed
        tol = self.config.pos_tol if tol is None else tol
        max_steps = self.config.waypoint_steps if max_steps is None else max_steps
        pos = np.asarray(pos, dtype=float)
        for _ in range(max_steps):
            cur_pos, cur_eul = self.tcp()
            yaw_ok = yaw is None or abs(wrap_angle(yaw - cur_eul[2])) < self.config.yaw_tol
            if np.linalg.norm(pos - cur_pos) < tol and yaw_ok:
                return
            yield self._action(pos, yaw, gripper, speed, free)

    def push(self, pos, yaw: float | None = None, gripper: float = GRIPPER_CLOSE, steps: int = 60, tol: float = 0.004):
        """A motion in contact (pushing, pulling, pressing): slow, noise-free, ends on arrival or budget."""
        yield from self.move(pos, yaw, gripper, speed=self.config.contact_speed, tol=tol, max_steps=steps, free=False)

    def set_gripper(self, gripper: float, steps: int = 12) -> Iterator[np.ndarray]:
        """Open or close the gripper in place, waiting until the fingers stop (or ``steps``)."""
        hold_pos = self._target[0].copy()
        last = self.gripper_width()
        for i in range(steps):
            yield self._action(hold_pos, None, gripper, self.config.contact_speed, free=False)
            w = self.gripper_width()
            if i >= 3 and abs(w - last) < 2e-4:
                return
            last = w

    def turn(self, delta_yaw: float, gripper: float, max_speed: float = 0.4, ramp: int = 8) -> Iterator[np.ndarray]:
        """Turn the wrist by ``delta_yaw`` in place with a trapezoidal speed profile.

        The blocks' rotational inertia is calvin_env's unphysical 1 kg·m², so a sudden turn would twist a
        block out of the fingers; ramping the yaw rate up and down keeps the torque small.
        """
        hold = self._target[0].copy()
        yaw = float(self._target[1][2])
        steps_at_max = max(0.0, abs(delta_yaw) / (max_speed * MAX_REL_ORN) - ramp)
        profile = [min(1.0, (i + 1) / ramp) for i in range(ramp)]
        profile = profile + [1.0] * int(np.ceil(steps_at_max)) + profile[::-1]
        total = sum(profile) * max_speed * MAX_REL_ORN
        sign = np.sign(delta_yaw)
        for v in profile:
            yaw += sign * v * max_speed * MAX_REL_ORN * abs(delta_yaw) / total
            yield self._action(hold, yaw, gripper, 1.0, free=False)
        yield from self.wait(3)

    def wait(self, steps: int) -> Iterator[np.ndarray]:
        """Stay in place (a pause of play)."""
        hold_pos = self._target[0].copy()
        for _ in range(steps):
            yield self._action(hold_pos, None, self._gripper_cmd(), self.config.contact_speed, free=False)

    def _gripper_cmd(self) -> float:
        return GRIPPER_OPEN if self.sim.robot_obs()[14] > 0 else GRIPPER_CLOSE

    def retreat(self, dz: float = 0.08, gripper: float | None = None) -> Iterator[np.ndarray]:
        """Straight up by ``dz`` from where the TCP is."""
        pos, _ = self.tcp()
        yield from self.move(pos + np.array([0.0, 0.0, dz]), gripper=gripper, max_steps=40, tol=0.01)

    def put_down(self) -> Iterator[np.ndarray]:
        """Put a held block down on a free spot of the table (play between tasks; not a CALVIN task)."""
        block = self._held_block()
        spot = self.geometry.free_spot("table", block, self.rng)
        if spot is None:
            raise TaskNotFeasible("put_down: no free spot on the table")
        yield from self._place_at(block, spot)

    def free_motion(self, steps: int | None = None) -> Iterator[np.ndarray]:
        """A random move through the free space above the desk (play between tasks)."""
        lo, hi = self.geometry.free_space()
        target = self.rng.uniform(lo, hi)
        yaw = float(self.rng.uniform(0.6, 2.4))
        yield from self.move(target, yaw=yaw, max_steps=steps or 60, tol=0.02)

    def return_to(self, pos, yaw: float, max_steps: int = 80) -> Iterator[np.ndarray]:
        """Back to a rest pose (e.g. CALVIN's evaluation start pose) with the gripper open, as a player returns
        the arm between tasks; the goal is shifted by the path variation."""
        goal = np.asarray(pos, dtype=float) + self._jitter()
        yield from self.move(goal, yaw=yaw, gripper=GRIPPER_OPEN, max_steps=max_steps, tol=0.01)

    # ── tasks ─────────────────────────────────────────────────────────────────────────────────

    def plan(self, task: str) -> Iterator[np.ndarray]:
        """Rel actions that carry out ``task`` from the state at the first ``next()`` (a generator).

        Feasibility is checked before the first action: an infeasible task raises :class:`TaskNotFeasible`
        from that first ``next()``, with nothing done.
        """
        check_task_names([task])
        self._speed = (
            float(self.rng.uniform(*self.config.speed_range)) if self.config.speed_range else self.config.speed
        )
        self._noise = np.zeros(6)
        yield from self._task_plan(task)

    def _task_plan(self, task: str) -> Iterator[np.ndarray]:
        if task not in HELD_BLOCK_TASKS and self.geometry.held_block() is not None:
            raise TaskNotFeasible(f"{task}: the robot holds {self.geometry.held_block()} (CALVIN's 'grasped: 0')")
        parts = task.split("_")
        if task.startswith(("rotate_", "push_")) and task != "push_into_drawer":
            kind, color, direction = parts[0], parts[1], parts[3]
            block = f"block_{color}"
            if kind == "rotate":
                return self._rotate(block, +1 if direction == "left" else -1)
            return self._push_block(block, +1 if direction == "right" else -1)
        if task.startswith("lift_"):
            return self._lift(f"block_{parts[1]}", parts[3])
        method = {
            "move_slider_left": lambda: self._slider(+1),
            "move_slider_right": lambda: self._slider(-1),
            "open_drawer": lambda: self._drawer(+1),
            "close_drawer": lambda: self._drawer(-1),
            "place_in_slider": lambda: self._place("slider"),
            "place_in_drawer": lambda: self._place("drawer"),
            "stack_block": self._stack,
            "unstack_block": self._unstack,
            "turn_on_lightbulb": lambda: self._switch(+1),
            "turn_off_lightbulb": lambda: self._switch(-1),
            "turn_on_led": self._button,
            "turn_off_led": self._button,
            "push_into_drawer": self._push_into_drawer,
        }[task]
        return method()

    def run(self, task: str, max_steps: int = 360, oracle=None, stop_on_success: bool = True) -> bool:
        """Carry out ``task`` in the sim (at most ``max_steps`` steps); True when the oracle saw it done."""
        return self.frames_to_success(task, max_steps, oracle, stop_on_success) is not None

    def frames_to_success(
        self, task: str, max_steps: int = 360, oracle=None, stop_on_success: bool = True
    ) -> int | None:
        """Carry out ``task`` like :meth:`run`; the number of steps after which the oracle first saw it done
        (None: not within ``max_steps``). CALVIN labels a task only within 64 frames of its end, so this says how
        much of a demonstration an annotation window can hold."""
        from lerobot_spil.envs.calvin.tasks import TaskOracle

        oracle = oracle or TaskOracle()
        start = self.sim.get_info()
        first = None
        for i, action in enumerate(self.plan(task)):
            if i >= max_steps:
                break
            self.sim.step(action, mode="rel")
            if first is None and task in oracle.completed(start, self.sim.get_info(), [task]):
                first = i + 1
                if stop_on_success:
                    break
        return first

    # ── blocks ───────────────────────────────────────────────────────────────────────────────

    def _grasp(self, block: str, yaw_near: float | None = None) -> Iterator[np.ndarray]:
        """Open, come over ``block``, descend around it, close: ends with the block between the fingers.

        On the shelf the hand must stay under the cabinet roof and inside the free part of the opening: it
        descends in front of the roof and slides in at grasp height (see ``SceneGeometry.shelf_tcp_x``).
        """
        g = self.geometry
        pos, close_dir, half = g.block_grasp(block)
        on_shelf = g.block_support(block) == "slider"
        _, eul = self.tcp()
        if yaw_near is None:  # on the shelf the hand's long side must run along x
            yaw_near = g.neutral_yaw if on_shelf else eul[2]
        candidates = [close_dir]
        if abs(half[0] - half[1]) < 1e-3:  # square footprint: either side will do
            candidates.append(np.array([-close_dir[1], close_dir[0], 0.0]))
        yaws = [g.clamp_yaw(block_grasp_yaw(float(np.arctan2(d[0], -d[1])), yaw_near)) for d in candidates]
        best = int(np.argmin([abs(wrap_angle(y - yaw_near)) for y in yaws]))
        yaw, close_dir = yaws[best], candidates[best]
        if on_shelf and abs(wrap_angle(yaw - g.neutral_yaw)) > SHELF_MAX_GRASP_TILT:
            # a hand turned far from x needs the TCP so far forward (roof) and left (wall) that an open finger
            # would come down on the block: grasp a little skewed, the closing pads turn the block square
            yaw = g.neutral_yaw + np.sign(wrap_angle(yaw - g.neutral_yaw)) * SHELF_MAX_GRASP_TILT
        grasp = pos + np.array([0.0, 0.0, 0.004])  # fingertips 1 cm above the support
        descend = grasp.copy()
        if on_shelf:
            grasp[0] = g.shelf_tcp_x(grasp[0], yaw, close_dir)
            # grasp off-centre along the pads (towards the robot) when the wrist would touch the roof
            y_roof = min(grasp[1], g.under_roof_y(yaw, low=True))
            grasp[1] = max(y_roof, grasp[1] - (half[1] - 0.007) * abs(close_dir[0]))
            # both shifts move the TCP along the closing direction too (the pads need not run along y): keep that
            # offset small enough that the open finger on the far side comes down beside the block, not on it
            grasp[1] = self._pad_clear_y(grasp, pos, close_dir, half, y_lo=pos[1] - (half[1] - 0.007), y_hi=y_roof)
            descend = grasp.copy()
            descend[1] = min(grasp[1], g.under_roof_y(yaw))  # the hand box passes the roof on the way down
        above = descend + np.array([0.0, 0.0, 0.09]) + self._jitter() * np.array([1, 1, 0.5])
        above[2] = max(above[2], grasp[2] + 0.05)
        if on_shelf:
            above[:2] = descend[:2]
            # stop in front of the shelf first, then go in slowly: a fast reach into the far shelf corner lets the
            # arm lag the target by >10 cm along a path that dips to grasp height and sweeps the block off
            staging = above + np.array([0.0, -SHELF_STAGING_DY, 0.0])
            yield from self.move(self._via(staging), gripper=GRIPPER_OPEN, tol=0.03)
            yield from self.move(staging, yaw=yaw, gripper=GRIPPER_OPEN, tol=0.01)
            yield from self.move(
                above, yaw=yaw, gripper=GRIPPER_OPEN, speed=min(self._speed, SHELF_APPROACH_SPEED), tol=0.01
            )
        else:
            yield from self.move(self._via(above), gripper=GRIPPER_OPEN, tol=0.03)
            yield from self.move(above, yaw=yaw, gripper=GRIPPER_OPEN, tol=0.01)
        slow = min(self._speed, 0.6)
        yield from self.move(descend, yaw=yaw, gripper=GRIPPER_OPEN, speed=slow, tol=0.005, max_steps=50)
        if np.linalg.norm(descend - grasp) > 1e-6:
            yield from self.move(grasp, yaw=yaw, gripper=GRIPPER_OPEN, speed=0.4, tol=0.004, max_steps=30, free=False)
        yield from self.set_gripper(GRIPPER_CLOSE, steps=15)

    @staticmethod
    def _pad_clear_y(
        grasp: np.ndarray, centre: np.ndarray, close_dir: np.ndarray, half: np.ndarray, y_lo: float, y_hi: float
    ) -> float:
        """TCP y (within [y_lo, y_hi]) nearest ``grasp[1]`` whose offset from the block ``centre`` along the
        closing direction leaves the open fingers ``GRASP_PAD_CLEARANCE`` clear of the block's faces."""
        limit = OPEN_FINGER_INNER - half[0] - GRASP_PAD_CLEARANCE
        dx, dy = grasp[0] - centre[0], grasp[1] - centre[1]
        offset = dx * close_dir[0] + dy * close_dir[1]
        if abs(offset) <= limit or abs(close_dir[1]) < 1e-3:
            return float(grasp[1])
        y = centre[1] + (np.sign(offset) * limit - dx * close_dir[0]) / close_dir[1]
        return float(np.clip(y, y_lo, max(y_lo, y_hi)))

    def _out_of_cabinet(self) -> Iterator[np.ndarray]:
        """With the hand under the cabinet roof: slide out in front of the roof before going up."""
        pos, eul = self.tcp()
        y_safe = self.geometry.under_roof_y(eul[2])
        if pos[1] > y_safe and pos[2] < self.geometry.roof_bottom_z() - HAND_ABOVE_TCP_TOP:
            yield from self.move(
                [pos[0], y_safe - 0.005, pos[2] + 0.005], speed=0.4, tol=0.006, max_steps=30, free=False
            )

    def _via(self, goal: np.ndarray) -> np.ndarray:
        """A via point on the way to ``goal``: above the midpoint, shifted by the path variation."""
        cur, _ = self.tcp()
        mid = 0.5 * (cur + goal)
        mid[2] = max(cur[2], goal[2]) + 0.02
        return mid + self._jitter(1.5) * np.array([1, 1, 0.3])

    def _lift(self, block: str, surface: str) -> Iterator[np.ndarray]:
        where = self.geometry.block_support(block)
        if where != surface:
            raise TaskNotFeasible(f"lift_{block[6:]}_block_{surface}: {block} is on {where!r}, not on {surface!r}")
        yield from self._grasp(block)
        yield from self._out_of_cabinet()
        pos, _ = self.tcp()
        yield from self.move(
            pos + np.array([0.0, 0.0, 0.10]) + self._jitter(0.5) * np.array([1, 1, 0]),
            gripper=GRIPPER_CLOSE,
            speed=min(self._speed, 0.6),
            tol=0.01,
            max_steps=40,
        )
        yield from self.wait(4)

    def _rotate(self, block: str, sign: int) -> Iterator[np.ndarray]:
        if self.geometry.block_support(block) != "table":
            raise TaskNotFeasible(f"rotate: {block} is not on the table")
        _, eul = self.tcp()
        turn = sign * (np.pi / 2 + self.rng.uniform(-0.1, 0.25) * (self._var > 0))
        # grasp at the yaw candidate that leaves room to turn the wrist by `turn`
        yield from self._grasp(block, yaw_near=self.geometry.neutral_yaw - 0.5 * turn)
        pos, eul = self.tcp()
        # the block turns barely lifted (3 mm): clear of the desk's friction, yet too low for its weight to
        # slip it out of the soft grasp; the ramped turn keeps the torque of its 1 kg·m² inertia small
        # (ExpertConfig.block_turn_speed: how fast, and what that does to the annotation)
        p0, _ = self.tcp()
        yield from self.move(p0 + np.array([0.0, 0.0, ROTATE_LIFT]), speed=0.3, tol=0.002, max_steps=20, free=False)
        cfg = self.config
        yield from self.turn(turn, gripper=GRIPPER_CLOSE, max_speed=cfg.block_turn_speed, ramp=cfg.block_turn_ramp)
        yield from self.move(
            pos + np.array([0.0, 0.0, 0.004]), gripper=GRIPPER_CLOSE, speed=0.4, tol=0.004, max_steps=30, free=False
        )
        yield from self.set_gripper(GRIPPER_OPEN, steps=12)
        yield from self.retreat(0.08, gripper=GRIPPER_OPEN)

    def _push_block(self, block: str, sign: int) -> Iterator[np.ndarray]:
        """Push a block on the desk 12.5 cm (+ variation) to the right (``sign`` +1) or left (-1)."""
        if self.geometry.block_support(block) != "table":
            raise TaskNotFeasible(f"push: {block} is not on the table")
        distance = 0.125 + 0.015 * self.rng.random() * (self._var > 0)
        yield from self._push_along(block, np.array([float(sign), 0.0, 0.0]), distance)

    def _place_at(self, block: str, spot: np.ndarray, shelf: bool = False) -> Iterator[np.ndarray]:
        """With ``block`` in hand: carry it above ``spot`` (its resting centre), lower, release, leave.

        For the shelf the block comes in from above the sliding door's top, and the wrist first turns (slowly,
        the block in hand) so the hand's long side runs along x, the way it fits the free part of the opening.
        """
        yield from self._out_of_cabinet()
        g = self.geometry
        offset = self._tcp_offset(block)
        above = spot + offset + np.array([0.0, 0.0, 0.08])
        cur, eul = self.tcp()
        above[2] = max(above[2], cur[2])
        if shelf:
            above[2] = max(above[2], g.roof_bottom_z() + 0.06)
        yield from self.move(self._via(above), gripper=GRIPPER_CLOSE, tol=0.03)
        yield from self.move(above, gripper=GRIPPER_CLOSE, tol=0.01)
        if shelf:
            _, eul = self.tcp()
            yield from self.turn(
                float(wrap_angle(g.clamp_yaw(block_grasp_yaw(g.neutral_yaw, eul[2])) - eul[2])),
                gripper=GRIPPER_CLOSE,
                max_speed=0.3,
                ramp=10,
            )
            offset = self._tcp_offset(block)
            yield from self.move(
                spot + offset + np.array([0.0, 0.0, above[2] - spot[2] - offset[2]]),
                gripper=GRIPPER_CLOSE,
                speed=0.4,
                tol=0.006,
                max_steps=30,
                free=False,
            )
        yield from self.move(
            spot + offset + np.array([0.0, 0.0, 0.008]),
            gripper=GRIPPER_CLOSE,
            speed=0.4,
            tol=0.005,
            max_steps=60,
            free=False,
        )
        yield from self.set_gripper(GRIPPER_OPEN, steps=12)
        if shelf:
            yield from self._out_of_cabinet()
        yield from self.retreat(0.08, gripper=GRIPPER_OPEN)

    def _held_block(self) -> str:
        block = self.geometry.held_block()
        if block is None:
            raise TaskNotFeasible("the robot holds no block")
        return block

    def _place(self, where: str) -> Iterator[np.ndarray]:
        block = self._held_block()
        g = self.geometry
        spot = g.free_spot(where, block, self.rng)
        if spot is None:
            raise TaskNotFeasible(f"place_in_{where}: no free spot")
        yield from self._place_at(block, spot, shelf=where == "slider")

    def _tcp_offset(self, block: str) -> np.ndarray:
        """TCP minus block centre while it is held (so the block, not the TCP, lands on the spot)."""
        tcp, _ = self.tcp()
        return tcp - self.geometry.block_pose(block)[0]

    def _stack(self) -> Iterator[np.ndarray]:
        g = self.geometry
        held = g.held_block()
        on_table = [b for b in g.block_names if b != held and g.block_support(b) == "table"]
        if held is None:
            if len(on_table) < 2:
                raise TaskNotFeasible("stack_block: fewer than two blocks on the table")
            top = on_table[int(self.rng.integers(len(on_table)))]
            yield from self._grasp(top)
            pos, _ = self.tcp()
            yield from self.move(pos + [0, 0, 0.08], gripper=GRIPPER_CLOSE, tol=0.01, max_steps=40)
            held = top
            on_table = [b for b in on_table if b != top]
        if not on_table:
            raise TaskNotFeasible("stack_block: no block on the table to stack on")
        base = on_table[int(self.rng.integers(len(on_table)))]
        bpos, _, bhalf = g.block_grasp(base)
        _, _, hhalf = g.block_grasp(held)
        spot = bpos + np.array([0.0, 0.0, bhalf[2] + hhalf[2]])
        yield from self._place_at(held, spot)

    def _unstack(self) -> Iterator[np.ndarray]:
        g = self.geometry
        top = g.stacked_block()
        if top is None:
            raise TaskNotFeasible("unstack_block: no block lies on another")
        yield from self._grasp(top)
        pos, _ = self.tcp()
        yield from self.move(pos + [0, 0, 0.06], gripper=GRIPPER_CLOSE, speed=0.5, tol=0.01, max_steps=40, free=False)
        spot = g.free_spot("table", top, self.rng)
        if spot is None:
            raise TaskNotFeasible("unstack_block: no free spot on the table")
        yield from self._place_at(top, spot)

    def _push_into_drawer(self) -> Iterator[np.ndarray]:
        """Push a block on the desk over the front edge into the open drawer.

        A block beside the drawer (scene B's desk area lies left of its drawer) is first pushed sideways until
        it is in front of the drawer, then towards the robot.
        """
        g = self.geometry
        if g.drawer_state() < 0.12:
            raise TaskNotFeasible("push_into_drawer: the drawer is not open")
        lo, hi = g.drawer_x_range()
        blocks = [b for b in g.block_names if g.block_support(b) == "table"]
        if not blocks:
            raise TaskNotFeasible("push_into_drawer: no block on the desk")
        # the block needing the shortest sideways push, ties broken at random
        need = [max(0.0, lo + 0.05 - g.block_pose(b)[0][0], g.block_pose(b)[0][0] - (hi - 0.05)) for b in blocks]
        best = [b for b, n in zip(blocks, need, strict=True) if n <= min(need) + 1e-6]
        block = best[int(self.rng.integers(len(best)))]
        x = g.block_pose(block)[0][0]
        if x < lo + 0.05 or x > hi - 0.05:
            target = float(np.clip(x, lo + 0.07, hi - 0.07))
            yield from self._push_along(block, np.array([np.sign(target - x), 0.0, 0.0]), abs(target - x))
        pos = g.block_pose(block)[0]
        yield from self._push_along(block, np.array([0.0, -1.0, 0.0]), pos[1] - (g.table_front_y - 0.06))
        yield from self.wait(10)

    def _push_along(self, block: str, direction: np.ndarray, distance: float) -> Iterator[np.ndarray]:
        """Push ``block`` along a horizontal world ``direction`` by ``distance`` with the closed finger pair,
        coming down behind it, then lift away."""
        g = self.geometry
        pos = g.block_pose(block)[0]
        r = g.block_extent_along(block, direction)
        z = g.table_height + FINGERTIP_BELOW_TCP + 0.012
        lateral = np.array([-direction[1], direction[0], 0.0]) * self._jitter(0.1)[0]
        start = np.array([pos[0], pos[1], z]) - direction * (r + 0.03) + lateral
        # the finger pair's front face (FINGER_HALF_THICKNESS ahead of the TCP) moves the block by `distance`
        end = start + direction * (distance + 0.03 - FINGER_HALF_THICKNESS)
        # the finger pair's broad side (5.4 cm, along the closing direction) faces the push
        yaw = g.clamp_yaw(float(np.arctan2(direction[0], -direction[1])) + np.pi / 2)
        yield from self.move(self._via(start + [0, 0, 0.08]), gripper=GRIPPER_CLOSE, tol=0.03)
        yield from self.move(start + [0, 0, 0.08], yaw=yaw, gripper=GRIPPER_CLOSE, tol=0.01)
        yield from self.move(start, yaw=yaw, gripper=GRIPPER_CLOSE, speed=0.6, tol=0.005, max_steps=40)
        yield from self.push(end, yaw=yaw, steps=90, tol=0.006)
        yield from self.retreat(0.08, gripper=GRIPPER_CLOSE)

    # ── articulated parts ────────────────────────────────────────────────────────────────────

    def _drawer(self, sign: int) -> Iterator[np.ndarray]:
        """Hook the closed finger pair between the handle bar and the drawer front and pull (open), or push
        the bar from the robot's side (close).

        The finger pair is turned so its long side runs along the bar (fingers closing along x), which keeps
        the hand's narrow side towards the desk's front edge.
        """
        g = self.geometry
        state, (lo, hi) = g.drawer_state(), g.drawer_range()
        if sign > 0 and state > hi - 0.12 - 0.005:
            raise TaskNotFeasible(f"open_drawer: the drawer is already at {state:.3f} of {hi:.3f}")
        if sign < 0 and state < lo + 0.12 + 0.005:
            raise TaskNotFeasible(f"close_drawer: the drawer is only at {state:.3f}")
        bar, r = g.drawer_handle(), g.drawer_handle_radius()
        front = g.drawer_front()
        yaw = g.neutral_yaw
        # fingertips just below the bar's axis, hand bottom (0.08 m above the TCP) clear of the desk top
        z = max(bar[2] - 0.004 + FINGERTIP_BELOW_TCP, g.table_height - 0.08 + 0.003 if state < 0.04 else 0.0)
        x = bar[0] + self._jitter(0.5)[0]
        if sign > 0:
            hook = np.array([x, 0.5 * (bar[1] + r + front[1]), z])  # in the gap between bar and front
            goal = hook + np.array([0.0, -(min(hi - state, 0.17 + 0.03 * self.rng.random() * (self._var > 0))), 0.0])
        else:
            hook = np.array([x, bar[1] - r - FINGER_HALF_THICKNESS - 0.012, z])  # in front of the bar
            goal = hook + np.array([0.0, state - lo + 0.01, 0.0])
        above = hook + np.array([0.0, 0.0, 0.07])
        yield from self.move(self._via(above), gripper=GRIPPER_CLOSE, tol=0.03)
        yield from self.move(above, yaw=yaw, gripper=GRIPPER_CLOSE, tol=0.006)
        yield from self.move(hook, yaw=yaw, gripper=GRIPPER_CLOSE, speed=0.5, tol=0.004, max_steps=40, free=False)
        yield from self.push(goal, yaw=yaw, steps=80, tol=0.006)
        back = goal + np.array([0.0, 0.012 if sign > 0 else -0.02, 0.0])
        yield from self.move(back, speed=0.5, tol=0.006, max_steps=15, free=False)
        yield from self.move(back + [0, 0, 0.08], speed=0.7, tol=0.01, max_steps=30, free=False)

    def _slider(self, sign: int) -> Iterator[np.ndarray]:
        """Push the sliding door's handle sideways with the closed finger pair.

        ``sign`` +1 = "move_slider_left" (the joint grows, the door goes to -x), -1 = right. The fingers stand
        beside the handle's upper half, where the handle stands farthest out of the slope.
        """
        g = self.geometry
        state, (lo, hi) = g.slider_state(), g.slider_range()
        if sign > 0 and state > hi - 0.15 - 0.005 or sign < 0 and state < lo + 0.15 + 0.005:
            raise TaskNotFeasible(f"move_slider: the door at {state:.3f} cannot move 0.15 that way in [{lo}, {hi}]")
        handle = g.slider_handle()
        travel = (hi - state) if sign > 0 else (state - lo)
        direction = np.array([-1.0, 0.0, 0.0]) * sign  # joint + = world -x
        yaw = g.neutral_yaw  # finger pair long along x: pushes with its end
        side = handle + np.array([0.0, 0.004, -0.010]) - direction * (0.01 + FINGER_HALF_LENGTH + 0.012)
        side[1] += self._jitter(0.1)[1]
        goal = side + direction * min(travel + 0.005, 0.2 + 0.04 * self.rng.random() * (self._var > 0))
        above = side + np.array([0.0, -0.01, 0.07])
        yield from self.move(self._via(above), gripper=GRIPPER_CLOSE, tol=0.03)
        yield from self.move(above, yaw=yaw, gripper=GRIPPER_CLOSE, tol=0.006)
        yield from self.move(side, yaw=yaw, gripper=GRIPPER_CLOSE, speed=0.5, tol=0.004, max_steps=40, free=False)
        yield from self.push(goal, yaw=yaw, steps=90, tol=0.006)
        back = goal - direction * 0.02
        yield from self.move(back, speed=0.5, tol=0.006, max_steps=15, free=False)
        yield from self.move(back + [0, -0.03, 0.07], speed=0.7, tol=0.01, max_steps=30, free=False)

    def _button(self) -> Iterator[np.ndarray]:
        """Press the button down with the closed fingers (the LED toggles on the press), then come back up."""
        g = self.geometry
        top = g.button_top() + self._jitter(0.1) * np.array([1, 1, 0])
        above = top + np.array([0.0, 0.0, 0.06])
        yield from self.move(self._via(above), gripper=GRIPPER_CLOSE, tol=0.03)
        yield from self.move(above, gripper=GRIPPER_CLOSE, tol=0.008)
        press = top + np.array([0.0, 0.0, FINGERTIP_BELOW_TCP - BUTTON_PRESS_DEPTH])
        yield from self.push(press, steps=40, tol=0.003)
        yield from self.wait(2)
        yield from self.move(above, gripper=GRIPPER_CLOSE, speed=0.6, tol=0.01, max_steps=30, free=False)

    def _switch(self, sign: int) -> Iterator[np.ndarray]:
        """Slide the switch along its slot: up the slope to light the bulb, down to put it out.

        Up: the finger pair's side catches the knob's lower outer edge from in front and moves along the slot.
        Down: the fingertips press on the knob's upper face and move down the slot. The switch sits at the
        edge of the arm's reach for a vertical hand, so the fingers lean forward (towards +y) by
        ``SWITCH_PITCH``, which brings the wrist 7 cm closer to the robot; and the knob only goes
        ``SWITCH_OVERSHOOT`` past the midpoint where the bulb changes, not to the end of the slot.
        """
        g = self.geometry
        state, (lo, hi) = g.switch_state(), g.switch_range()
        mid = 0.5 * (lo + hi)
        if sign > 0 and state > mid or sign < 0 and state < mid:
            raise TaskNotFeasible(f"turn_{'on' if sign > 0 else 'off'}_lightbulb: the switch is already at {state:.3f}")
        centre, half, rot = g.switch_knob_frame()
        axis = g.switch_axis()
        outward = rot[:, 2]  # the knob's outward normal (out of the slope)
        goal_state = mid + sign * (SWITCH_OVERSHOOT + 0.01 * self.rng.random() * (self._var > 0))
        goal_state = float(np.clip(goal_state, lo, hi))
        travel = abs(goal_state - state)
        yaw = g.neutral_yaw  # finger pair long along x, like the knob
        x = centre[0] + self._jitter(0.3)[0]
        lean = np.array([0.0, np.sin(SWITCH_PITCH), -np.cos(SWITCH_PITCH)])  # finger direction
        tip_to_tcp = -lean * FINGERTIP_BELOW_TCP
        if sign > 0:
            edge = centre - axis * half[1] + outward * half[2]  # lower outer edge of the knob
            tip = np.array([x, edge[1] - FINGER_HALF_THICKNESS / np.cos(SWITCH_PITCH) - 0.004, edge[2] - 0.012])
        else:
            face = centre + axis * half[1]  # middle of the knob's upper face
            tip = np.array([x, face[1], face[2] + 0.004])
        start = tip + tip_to_tcp
        goal = start + sign * axis * (travel + 0.025)  # the contact slips a little: go past
        approach = start + np.array([0.0, -0.04, 0.05]) if sign > 0 else start + np.array([0.0, -0.01, 0.06])
        self._pitch = -SWITCH_PITCH
        try:
            yield from self.move(self._via(approach), gripper=GRIPPER_CLOSE, tol=0.03)
            yield from self.move(approach, yaw=yaw, gripper=GRIPPER_CLOSE, tol=0.006)
            yield from self.move(start, yaw=yaw, gripper=GRIPPER_CLOSE, speed=0.5, tol=0.004, max_steps=40, free=False)
            yield from self.push(goal, yaw=yaw, steps=60, tol=0.006)
            pos, _ = self.tcp()
            away = np.array([0.0, -0.035, 0.0]) if sign > 0 else np.array([0.0, 0.0, 0.03])
            yield from self.move(pos + away, speed=0.4, tol=0.008, max_steps=20, free=False)
            self._pitch = 0.0
            yield from self.move(
                pos + away + np.array([0.0, -0.03, 0.05]), speed=0.6, tol=0.01, max_steps=25, free=False
            )
        finally:
            self._pitch = 0.0
