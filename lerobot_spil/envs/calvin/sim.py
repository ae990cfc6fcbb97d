"""CalvinSim: calvin_env's play-table scenes A–D re-created in MuJoCo, with CALVIN's control and observations.

One env step = 30 Hz = 8 physics substeps of 1/240 s, as in calvin_env (`bullet_time_step 240`, `control_freq 30`).
A step applies the action (target pose + IK, see controller.py), runs the substeps with PyBullet-style motors, then
the scene logic (button → LED toggle on the press's rising edge, switch → bulb level) like calvin_env's
`scene.step()`.

Observations are in calvin_env's layout and units:
- robot_obs (15): TCP position (3, world m), TCP Euler xyz (3, rad), gripper opening width (m, sum of the two
  fingers), 7 arm joints (rad), last gripper action (-1 close / 1 open);
- scene_obs (24): sliding door, drawer, button, switch joint positions (m), light bulb and LED logical states
  (0/1), then the 3 blocks × (x, y, z, Euler x, y, z) in the scene YAML's order (`block_names`).
`get_info()` is calvin_env's `info` dict (contacts as (body, link) pairs, quaternions xyzw) for the task oracle.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from lerobot_spil.envs.calvin.cameras import CameraRig, as_hw
from lerobot_spil.envs.calvin.controller import (
    GRIPPER_CLOSE,
    GRIPPER_OPEN,
    INITIAL_JOINTS,
    ControlConfig,
    TcpIK,
    as_slice,
    euler_to_quat,
    mat_to_euler,
    motor_velocity,
    quat_to_euler_tuple,
)
from lerobot_spil.envs.calvin.scene_params import SceneParams, build_scene_xml, get_scene_params, load_model_assets

PHYSICS_DT = 1.0 / 240.0
FPS = 30  # env steps per second (calvin_env control_freq); datasets are recorded at this rate
SUBSTEPS = 8  # int(240 // 30)
CONTROL_HZ = 30
ACTION_MODES = ("rel", "abs")
ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
DOOR_JOINTS = ("base__slide", "base__drawer")  # scene_obs[0], [1]
BUTTON_JOINT = "base__button"  # scene_obs[2]
SWITCH_JOINT = "base__switch"  # scene_obs[3]
ROBOT_ROOT_BODY = "panda_link0"
# body name -> (body, link) label of the contract (§A); robot bodies and the floor are added at start-up
TABLE_LINKS = ("base_link", "drawer_link", "plank_link", "slide_link", "button_link", "switch_link")
LIGHT_ON_RGBA = {"lightbulb": (1.0, 1.0, 0.0, 1.0), "led": (0.0, 1.0, 0.0, 1.0)}
LIGHT_OFF_RGBA = (1.0, 1.0, 1.0, 1.0)
ROBOT_OBS_DIM = 15
SCENE_OBS_DIM = 24
_EXTRA_STATE = 10  # target pos (3), target euler (3), gripper action, led, bulb, button pressed last step


@dataclass
class _LightLogic:
    led: int = 0
    lightbulb: int = 0
    button_pressed: bool = False  # button past its midpoint at the end of the previous step


class CalvinSim:
    """MuJoCo CALVIN scene with a Franka Panda controlled like calvin_env.

    Args:
        scene: "A", "B", "C" or "D".
        static_size: static camera image size, int (square) or (height, width); CALVIN uses 200.
        gripper_size: gripper camera image size; CALVIN uses 84.
        render: build the offscreen renderers; False skips all rendering (render() then raises).
        fast_render: no shadows, reflections, skybox or multisampling, coarse tessellation (≈1.5 ms a 200×200
            frame on one CPU core with Mesa llvmpipe, instead of ≈30 ms). Needs MUJOCO_GL=egl (or osmesa) headless.
        control: calvin_env's control constants (ControlConfig defaults).
    """

    def __init__(
        self,
        scene: str = "D",
        static_size: int | tuple[int, int] = 200,
        gripper_size: int | tuple[int, int] = 84,
        render: bool = True,
        fast_render: bool = True,
        control: ControlConfig | None = None,
    ) -> None:
        self.scene = scene
        self.scene_params: SceneParams = get_scene_params(scene)
        self.control = control if control is not None else ControlConfig()
        self.fast_motors = True  # False: the motor law in Python at every substep, always (tests compare the two)
        self.python_substeps = 0
        self._finger_force = None  # the finger actuators' force limit now set in the model (N)
        self.model = mujoco.MjModel.from_xml_string(build_scene_xml(self.scene_params), load_model_assets())
        self.model.opt.timestep = PHYSICS_DT
        self.data = mujoco.MjData(self.model)
        self.block_names: list[str] = self.scene_params.block_names
        self._lookup_names()
        self._ik = TcpIK(self.model, self._tcp_site, self._arm_jnt, INITIAL_JOINTS, self.control)
        self._state_size = mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_INTEGRATION)
        self._cameras = None
        self._shown_lights: tuple[int, int] | None = None  # (led, bulb) the geom colours show now
        if render:
            sizes = {"static": as_hw(static_size, "static"), "gripper": as_hw(gripper_size, "gripper")}
            self._cameras = CameraRig(self.model, sizes, fast=fast_render)
        self.reset()

    # ------------------------------------------------------------------------------------------------ set-up
    def _lookup_names(self) -> None:
        m = self.model

        def jid(name: str) -> int:
            return m.joint(name).id

        self._arm_jnt = [jid(n) for n in ARM_JOINTS]
        self._arm_qpos = np.array([m.jnt_qposadr[j] for j in self._arm_jnt])
        self._arm_dof = np.array([m.jnt_dofadr[j] for j in self._arm_jnt])
        finger_jnt = [jid(n) for n in FINGER_JOINTS]
        self._finger_qpos = np.array([m.jnt_qposadr[j] for j in finger_jnt])
        self._finger_dof = np.array([m.jnt_dofadr[j] for j in finger_jnt])
        self._arm_act = np.array([m.actuator(n).id for n in ARM_JOINTS])
        self._finger_act = np.array([m.actuator(n).id for n in FINGER_JOINTS])
        # motors: arm + fingers, velocity servos whose ctrlrange is the velocity limit (clamped by MuJoCo)
        c = self.control
        self._motor_act = as_slice(np.concatenate([self._arm_act, self._finger_act]))
        self._motor_qpos = as_slice(np.concatenate([self._arm_qpos, self._finger_qpos]))
        self._motor_gain = np.array([c.position_gain] * 7 + [c.gripper_position_gain] * 2)
        self._motor_target = np.zeros(9)
        m.actuator_ctrlrange[self._arm_act] = (-c.max_joint_velocity, c.max_joint_velocity)
        m.actuator_ctrlrange[self._finger_act] = (-c.gripper_max_velocity, c.gripper_max_velocity)
        m.actuator_ctrllimited[self._motor_act] = 1
        # servo gain kv = force limit / velocity limit: a blocked arm joint pushes with at most its force limit
        # (PyBullet's motor force cap) and an unblocked one tracks its commanded velocity within ~1 substep.
        kv = np.array([c.max_joint_force] * 4 + [c.max_wrist_force] * 3) / c.max_joint_velocity
        m.actuator_gainprm[self._arm_act, 0] = kv
        m.actuator_biasprm[self._arm_act, 2] = -kv
        self._prepare_motor_laws()
        self._part_qpos = np.array([m.jnt_qposadr[jid(n)] for n in (*DOOR_JOINTS, BUTTON_JOINT, SWITCH_JOINT)])
        self._button_mid = 0.5 * m.jnt_range[jid(BUTTON_JOINT), 1]
        self._switch_mid = 0.5 * m.jnt_range[jid(SWITCH_JOINT), 1]
        self._block_body = [m.body(n).id for n in self.block_names]
        self._block_qpos = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in self._block_body])
        self._block_dof = np.array([m.jnt_dofadr[m.body_jntadr[b]] for b in self._block_body])
        self._tcp_site = m.site("tcp").id
        # button spring: position servo aimed just below the rest position, so that from q = 0 on it pushes up with
        # its full force limit (4 N) like calvin_env's saturated POSITION_CONTROL motor, resting on its 0 limit
        self._button_act = m.actuator("button_spring").id
        self._button_rest_ctrl = -m.actuator_forcerange[self._button_act, 1] / m.actuator_gainprm[self._button_act, 0]
        self._light_geom = {name: m.geom(name).id for name in LIGHT_ON_RGBA}
        # (body, link) label of every geom, for contacts
        robot_root = m.body(ROBOT_ROOT_BODY).id
        labels: list[tuple[str, str]] = []
        for body_id in range(m.nbody):
            name = m.body(body_id).name
            if body_id == 0:
                labels.append(("floor", "base_link"))
            elif m.body_rootid[body_id] == robot_root:
                labels.append(("robot", "base_link"))
            elif name in TABLE_LINKS:
                labels.append(("table", name))
            else:
                labels.append((name, "base_link"))
        self._geom_label = [labels[b] for b in m.geom_bodyid]
        self._make_views()

    def _make_views(self) -> None:
        """Views into MjData read every step (its arrays are never reallocated): no look-up or fancy-index copy."""
        d = self.data
        self._tcp_xpos, self._tcp_xmat = d.site_xpos[self._tcp_site], d.site_xmat[self._tcp_site]
        self._arm_q = d.qpos[as_slice(self._arm_qpos)]
        self._finger_q = d.qpos[as_slice(self._finger_qpos)]
        self._motor_q = d.qpos[self._motor_qpos]
        self._motor_ctrl = d.ctrl[self._motor_act]
        if not all(isinstance(v, slice) for v in (self._motor_qpos, self._motor_act)) or any(
            v.base is None for v in (self._arm_q, self._finger_q)
        ):
            raise ValueError("CalvinSim: the robot's joints and actuators must be contiguous in qpos and ctrl")
        self._part_q = [d.qpos[adr : adr + 1] for adr in self._part_qpos]  # slider, drawer, button, switch
        # scene_obs: the blocks' positions (qpos -> obs indices) and quaternions, gathered in one index each
        self._block_pos_qpos = np.concatenate([np.arange(adr, adr + 3) for adr in self._block_qpos])
        self._scene_obs_pos = np.concatenate([np.arange(6 + 6 * i, 9 + 6 * i) for i in range(len(self._block_qpos))])
        self._scene_obs_euler = self._scene_obs_pos + 3
        self._block_quat_qpos = np.stack([np.arange(adr + 3, adr + 7) for adr in self._block_qpos])
        self._block_views = [
            (
                name,
                d.qpos[adr : adr + 3],  # position
                d.qpos[adr + 3 : adr + 7],  # quaternion wxyz
                d.qvel[dof : dof + 3],  # linear velocity (world)
                d.qvel[dof + 3 : dof + 6],  # angular velocity (body frame)
                d.xmat[body],
            )
            for name, body, adr, dof in zip(
                self.block_names, self._block_body, self._block_qpos, self._block_dof, strict=True
            )
        ]

    def _prepare_motor_laws(self) -> None:
        """The motors' two equivalent forms (see ``_run_substeps``), as actuator parameters to switch between.

        - "velocity" (the MJCF's): ctrl is the commanded velocity v = gain · (target − q) / dt, clamped to the
          velocity limit by ctrlrange, recomputed in Python at every substep; force = kv · (v − q̇).
        - "position": ctrl is the target itself and MuJoCo evaluates force = kv · (gain/dt · (target − q) − q̇),
          the same law while the velocity command stays inside its limit, so all substeps run in one mj_step call.
        """
        m, act = self.model, self._motor_act
        kv = m.actuator_gainprm[act, 0].copy()
        self._motor_saturation = m.actuator_ctrlrange[act, 1] * PHYSICS_DT / self._motor_gain  # |error| limit
        velocity = (m.actuator_gainprm[act].copy(), m.actuator_biasprm[act].copy(), m.actuator_ctrllimited[act].copy())
        gain, bias = velocity[0].copy(), velocity[1].copy()
        kp = kv * self._motor_gain / PHYSICS_DT
        gain[:, 0], bias[:, 1], bias[:, 2] = kp, -kp, -kv
        self._motor_laws = {"velocity": velocity, "position": (gain, bias, np.zeros_like(velocity[2]))}
        self._motor_law = "velocity"

    def _use_motor_law(self, law: str) -> None:
        if law != self._motor_law:
            gain, bias, limited = self._motor_laws[law]
            act = self._motor_act
            self.model.actuator_gainprm[act], self.model.actuator_biasprm[act] = gain, bias
            self.model.actuator_ctrllimited[act] = limited
            self._motor_law = law

    # ------------------------------------------------------------------------------------------------ reset
    def reset(self, robot_obs: np.ndarray | None = None, scene_obs: np.ndarray | None = None) -> None:
        """Put the scene (scene_obs, default: the scene's default state) and robot (robot_obs, default: CALVIN's
        initial joints, gripper open) in place, zero all velocities and reset the target pose to the TCP."""
        robot_obs = None if robot_obs is None else self._check_vector(robot_obs, ROBOT_OBS_DIM, "robot_obs")
        scene_obs = self._check_vector(
            self.scene_params.default_scene_obs if scene_obs is None else scene_obs, SCENE_OBS_DIM, "scene_obs"
        )
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        # scene: joints, then blocks
        d.qpos[self._part_qpos] = scene_obs[:4]
        for i, adr in enumerate(self._block_qpos):
            pose = scene_obs[6 + 6 * i : 12 + 6 * i]
            d.qpos[adr : adr + 3] = pose[:3]
            d.qpos[adr + 3 : adr + 7] = euler_to_quat(pose[3:])
        self._lights = _LightLogic(
            led=int(round(scene_obs[5])),
            lightbulb=int(scene_obs[3] > self._switch_mid),  # level-triggered: recomputed from the switch
            button_pressed=bool(scene_obs[2] > self._button_mid),
        )
        # robot
        if robot_obs is None:
            joints, finger, gripper = INITIAL_JOINTS, self.control.gripper_open_width, GRIPPER_OPEN
        else:
            joints, finger = robot_obs[7:14], robot_obs[6] / 2.0
            gripper = GRIPPER_OPEN if robot_obs[14] > 0 else GRIPPER_CLOSE
        d.qpos[self._arm_qpos] = joints
        d.qpos[self._finger_qpos] = finger
        self._gripper_action = float(gripper)
        # calvin_env's reset ends with one physics step (here with the motors holding still): resting blocks
        # settle into contact, so the first info already reports what they stand on.
        self._use_motor_law("velocity")  # ctrl 0: hold still
        d.ctrl[:] = 0.0
        d.ctrl[self._button_act] = self._button_rest_ctrl
        mujoco.mj_step(m, d)
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        self._target_pos = d.site_xpos[self._tcp_site].copy()
        self._target_euler = mat_to_euler(d.site_xmat[self._tcp_site].reshape(3, 3))
        self._q_target = d.qpos[self._arm_qpos].copy()
        self._apply_light_colours()

    # ------------------------------------------------------------------------------------------------ step
    def step(self, action: np.ndarray, mode: str = "rel") -> None:
        """Apply one 7-D action and advance 1/30 s (8 substeps of 1/240 s).

        mode "rel": calvin_env's relative action (dx, dy, dz, dex, dey, dez, gripper); the first six are clipped to
            [-1, 1] (calvin_env would scale anything; CALVIN data never leaves that range), scaled by 0.02 m /
            0.05 rad and added to the target pose. mode "abs": target TCP position (m) and Euler xyz (rad),
            world frame. In both, gripper > 0 opens and <= 0 closes (calvin_env requires exactly ±1).
        NaN or inf anywhere raises ValueError before anything changes.
        """
        if mode not in ACTION_MODES:
            raise ValueError(f"unknown action mode {mode!r}; expected one of {list(ACTION_MODES)}")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (7,):
            raise ValueError(f"action has shape {a.shape}, expected (7,): {action!r}")
        if not np.isfinite(a).all():
            raise ValueError(f"action {a.tolist()} contains NaN or inf; the simulation state was not changed")
        if mode == "rel":
            rel = np.minimum(np.maximum(a[:6], -1.0), 1.0)
            self._target_pos = self._target_pos + self.control.max_rel_pos * rel[:3]
            self._target_euler = self._target_euler + self.control.max_rel_orn * rel[3:]
        else:
            self._target_pos = a[:3].copy()
            self._target_euler = a[3:6].copy()
        self._gripper_action = GRIPPER_OPEN if a[6] > 0 else GRIPPER_CLOSE
        self._q_target = self._ik.solve(self._arm_q, self._target_pos, euler_to_quat(self._target_euler))
        self._run_substeps()
        self._update_scene_logic()

    def _run_substeps(self) -> None:
        m, d, c = self.model, self.data, self.control
        opening = self._gripper_action > 0
        self._motor_target[7:] = c.gripper_open_width if opening else 0.0
        self._motor_target[:7] = self._q_target
        force = c.gripper_open_force if opening else c.gripper_close_force
        if force != self._finger_force:
            m.actuator_forcerange[self._finger_act] = (-force, force)
            self._finger_force = force
        # PyBullet's motor law (motor_velocity) clamps the commanded velocity only where a joint is further than
        # `_motor_saturation` from its target. The target is fixed within the env step and the error only shrinks
        # while a joint moves toward it (a blocked joint keeps it), so once no joint is that far the clamp does not
        # act again this step, and MuJoCo runs the same law natively for the remaining substeps in one call.
        remaining = SUBSTEPS
        target, q, ctrl = self._motor_target, self._motor_q, self._motor_ctrl
        while remaining:
            if self.fast_motors and (np.abs(target - q) <= self._motor_saturation).all():
                self._use_motor_law("position")
                ctrl[:] = target
                mujoco.mj_step(m, d, remaining)
                break
            self._use_motor_law("velocity")
            ctrl[:] = motor_velocity(target, q, self._motor_gain, PHYSICS_DT)
            mujoco.mj_step(m, d)
            remaining -= 1
        self.python_substeps = SUBSTEPS - remaining  # diagnostics: substeps of the last step run in Python
        # Poses (bodies, sites, cameras) of the state reached. Contacts stay those of the last substep's collision
        # detection, as PyBullet's getContactPoints after stepSimulation; a full mj_forward would cost ~10 % more.
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_camlight(m, d)

    def _update_scene_logic(self) -> None:
        button = float(self._part_q[2][0])
        pressed = button > self._button_mid
        if pressed and not self._lights.button_pressed:  # rising edge toggles the LED
            self._lights.led = 1 - self._lights.led
        self._lights.button_pressed = pressed
        self._lights.lightbulb = int(float(self._part_q[3][0]) > self._switch_mid)
        self._apply_light_colours()

    def _apply_light_colours(self) -> None:
        shown = (self._lights.led, self._lights.lightbulb)
        if shown == self._shown_lights:
            return
        for name, geom in self._light_geom.items():
            on = getattr(self._lights, name)
            self.model.geom_rgba[geom] = LIGHT_ON_RGBA[name] if on else LIGHT_OFF_RGBA
        self._shown_lights = shown

    # ------------------------------------------------------------------------------------------------ observe
    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured TCP position (3,) and orientation quaternion wxyz (4,), world frame."""
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, self._tcp_xmat)
        return self._tcp_xpos.copy(), quat

    def gripper_width(self) -> float:
        fingers = self._finger_q
        return float(fingers[0] + fingers[1])

    def robot_obs(self) -> np.ndarray:
        obs = np.empty(ROBOT_OBS_DIM)
        obs[:3] = self._tcp_xpos
        obs[3:6] = mat_to_euler(self._tcp_xmat.reshape(3, 3))
        obs[6] = self.gripper_width()
        obs[7:14] = self._arm_q
        obs[14] = self._gripper_action
        return obs

    def scene_obs(self) -> np.ndarray:
        obs = np.empty(SCENE_OBS_DIM)
        qpos = self.data.qpos
        obs[:4] = qpos[self._part_qpos]
        obs[4] = self._lights.lightbulb
        obs[5] = self._lights.led
        obs[self._scene_obs_pos] = qpos[self._block_pos_qpos]
        angles: list[float] = []
        for quat in qpos[self._block_quat_qpos].tolist():
            angles += quat_to_euler_tuple(*quat)
        obs[self._scene_obs_euler] = angles
        return obs

    def contacts(self) -> dict[str, set[tuple[str, str]]]:
        """For the robot and each block, the (body, link) pairs of everything it touches now."""
        found: dict[str, set[tuple[str, str]]] = {"robot": set(), **{name: set() for name in self.block_names}}
        ncon = self.data.ncon
        if ncon:
            labels = self._geom_label
            for g1, g2 in self.data.contact.geom[:ncon].tolist():
                side1, side2 = labels[g1], labels[g2]
                if side1[0] in found:
                    found[side1[0]].add(side2)
                if side2[0] in found:
                    found[side2[0]].add(side1)
        return found

    def get_info(self) -> dict:
        """calvin_env's `info`: robot TCP + contacts, door/button/switch joints, lights, blocks (xyzw quats)."""
        contacts = self.contacts()
        pos, quat = self.tcp_pose()
        slider, drawer, button, switch = (float(q[0]) for q in self._part_q)
        movable = {}
        for name, block_pos, block_quat, lin_vel, ang_vel, xmat in self._block_views:
            w, x, y, z = block_quat.tolist()
            world_ang_vel = np.empty(3)
            mujoco.mju_mulMatVec3(world_ang_vel, xmat, ang_vel)  # free joint: local angular velocity -> world
            movable[name] = {
                "current_pos": block_pos.copy(),
                "current_orn": np.array([x, y, z, w]),
                "contacts": contacts[name],
                "current_lin_vel": lin_vel.copy(),
                "current_ang_vel": world_ang_vel,
            }
        return {
            "robot_info": {
                "tcp_pos": pos,
                "tcp_orn": quat[[1, 2, 3, 0]],
                "gripper_opening_width": self.gripper_width(),
                "contacts": contacts["robot"],
            },
            "scene_info": {
                "doors": {
                    DOOR_JOINTS[0]: {"current_state": slider},
                    DOOR_JOINTS[1]: {"current_state": drawer},
                },
                "buttons": {BUTTON_JOINT: {"joint_state": button}},
                "switches": {SWITCH_JOINT: {"joint_state": switch}},
                "lights": {
                    "lightbulb": {"logical_state": int(self._lights.lightbulb)},
                    "led": {"logical_state": int(self._lights.led)},
                },
                "movable_objects": movable,
            },
        }

    def render(self) -> dict[str, np.ndarray]:
        """{"static": (H, W, 3) uint8, "gripper": (h, w, 3) uint8} of the current state."""
        if self._cameras is None:
            raise RuntimeError("this CalvinSim was built with render=False; build it with render=True to render")
        return self._cameras.render(self.data)

    # ------------------------------------------------------------------------------------------------ state
    def get_state(self) -> np.ndarray:
        """Full snapshot: MuJoCo integration state (time, qpos, qvel, warm start, ctrl, ...) + controller + lights."""
        physics = np.empty(self._state_size)
        mujoco.mj_getState(self.model, self.data, physics, mujoco.mjtState.mjSTATE_INTEGRATION)
        extra = np.concatenate(
            [
                self._target_pos,
                self._target_euler,
                [self._gripper_action, self._lights.led, self._lights.lightbulb, float(self._lights.button_pressed)],
            ]
        )
        return np.concatenate([physics, extra])

    def set_state(self, state: np.ndarray) -> None:
        """Restore a get_state() snapshot of a sim of the same scene."""
        state = np.asarray(state, dtype=np.float64)
        expected = self._state_size + _EXTRA_STATE
        if state.shape != (expected,):
            raise ValueError(f"state has shape {state.shape}, expected ({expected},) for scene {self.scene}")
        physics, extra = state[: self._state_size], state[self._state_size :]
        mujoco.mj_setState(self.model, self.data, physics, mujoco.mjtState.mjSTATE_INTEGRATION)
        self._target_pos, self._target_euler = extra[:3].copy(), extra[3:6].copy()
        self._gripper_action = float(extra[6])
        self._lights = _LightLogic(led=int(extra[7]), lightbulb=int(extra[8]), button_pressed=bool(extra[9]))
        mujoco.mj_forward(self.model, self.data)
        self._q_target = self.data.qpos[self._arm_qpos].copy()
        self._apply_light_colours()

    def close(self) -> None:
        if self._cameras is not None:
            self._cameras.close()
            self._cameras = None

    # ------------------------------------------------------------------------------------------------ helpers
    @staticmethod
    def _check_vector(value: np.ndarray, dim: int, name: str) -> np.ndarray:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (dim,):
            raise ValueError(f"{name} has shape {arr.shape}, expected ({dim},)")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} {arr.tolist()} contains NaN or inf")
        return arr
