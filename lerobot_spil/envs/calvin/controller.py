"""calvin_env's robot control in MuJoCo: target-pose accumulation, TCP inverse kinematics, PyBullet-style motors.

calvin_env (`calvin_env/robot/robot.py`) turns a relative action into motion like this, and so does this module:
1. the 7-D action in [-1, 1] is scaled by 0.02 m / 0.05 rad and ADDED to a stored target pose (position + Euler
   xyz angles, component-wise, no wrapping); the target is reset to the measured TCP pose on reset;
2. inverse kinematics of the TCP for that target (damped least squares with a null space pulled toward the
   initial joints; here `TcpIK`), clipped to the joint limits: by default one that converges in a few iterations,
   or, with the "pybullet" preset, PyBullet's calculateInverseKinematics as calvin_env calls it (λ = 0.6, up to 20
   iterations);
3. joint position control with PyBullet's POSITION_CONTROL motor law, evaluated at every physics substep:
   commanded joint velocity = position_gain * (q_target - q) / dt, clipped to the maximum joint velocity (2 rad/s
   for the arm, 1 m/s for the fingers), with a force limit (200 N·m for the arm; 200 N to close the gripper, 2 N
   to open it). `motor_velocity()` is that law; the MJCF's velocity servos realise it (arm servo gain = force
   limit / velocity limit, so a blocked joint pushes with at most 200 N·m, 40 N·m at the wrist by default; the
   finger servo squeezes a held block with ~20 N, see panda_longer_finger.xml for why not 200).

Euler angles are extrinsic xyz (= scipy "xyz" = PyBullet getEulerFromQuaternion), quaternions are MuJoCo's wxyz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

# calvin_env conf/robot/panda.yaml (panda_longer_finger): initial arm joints, identical in all scenes.
INITIAL_JOINTS = np.array([-1.21779206, 1.03987646, 2.11978261, -2.34205014, -0.87015947, 1.64119353, 0.55344866])
# CALVIN's evaluation start robot_obs (calvin_agent/evaluation/utils.py), measured after reset's one physics step.
EVAL_START_ROBOT_OBS = np.array(
    [
        0.02586889,
        -0.2313129,
        0.5712808,
        3.09045411,
        -0.02908596,
        1.50013585,
        0.07999963,
        -1.21779124,
        1.03987629,
        2.11978254,
        -2.34205014,
        -0.87015899,
        1.64119093,
        0.55344928,
        1.0,
    ]
)
# CALVIN's relative action interface: |a| = 1 moves the target this far per step (calvin_env robot.py
# max_rel_pos / max_rel_orn); the gripper entry is +1 to open and -1 to close.
MAX_REL_POS = 0.02  # m
MAX_REL_ORN = 0.05  # rad
GRIPPER_OPEN = 1.0
GRIPPER_CLOSE = -1.0


IK_METHODS = ("converged", "pybullet")
# Named controllers: overrides of the ControlConfig defaults. "pybullet" is PyBullet's IK as calvin_env calls it
# (bullet3 PhysicsServerCommandProcessor / IKTrajectoryHelper / BussIK defaults) with calvin_env's joint forces.
CONTROLLERS: dict[str, dict] = {
    "converged": {},
    "pybullet": {
        "ik_method": "pybullet",
        "ik_iterations": 20,
        "ik_damping": 0.6,
        "ik_max_step": math.pi / 4,
        "ik_null_space_gain": 0.001,
        "position_gain": 0.095,
        "max_wrist_force": 200.0,
    },
}


@dataclass
class ControlConfig:
    """calvin_env's control constants (conf/robot/panda.yaml, robot.py, PyBullet motor defaults).

    Two presets (``CONTROLLERS``; ``ControlConfig.preset(name)``, ``--env.controller``):
    - ``"converged"`` (the defaults): an IK that converges in a few iterations and a gain fitted to calvin_env's
      single-axis step responses (README: profile table). The scripted expert, the collected datasets and every
      measured result of this project use it.
    - ``"pybullet"``: PyBullet's own IK as calvin_env calls it (``ik_method="pybullet"``: λ = 0.6, 20 iterations,
      stop on the position error only) and calvin_env's 200 N·m at every joint. Along the recorded PyBullet
      paths (``python -m lerobot_spil.envs.calvin.pybullet_replay``) it follows free motion to ~1 mm where
      ``"converged"`` drifts by centimetres; the scripted expert is not tuned to it yet (README).

    Args:
        max_rel_pos: metres of TCP target motion per unit of relative action (calvin_env max_rel_pos, 0.02).
        max_rel_orn: radians of target Euler change per unit of relative action (max_rel_orn, 0.05).
        position_gain: arm motor gain (dimensionless): the fraction of the joint position error the motor removes
            in one physics substep, as PyBullet's POSITION_CONTROL positionGain (PyBullet's default 0.1). Fitted to
            calvin_env's measured step responses (10, 15, 17.5, 18.5, 19 mm for +x; 0.022, 0.042, 0.047, 0.049 rad
            for +yaw): 0.082 with the converged IK, 0.095 with PyBullet's (0.1 overshoots the second +yaw step
            by 17%).
        gripper_position_gain: finger motor gain; PyBullet's 0.1 reproduces the measured 0.080 -> 0.006 m close in
            3 steps and open in ~6.
        max_joint_velocity: arm joint velocity limit in rad/s (calvin_env maxVelocity 2).
        max_joint_force: motor force limit of arm joints 1–4 in N·m (calvin_env max_joint_force 200).
        max_wrist_force: motor force limit of the wrist joints 5–7 in N·m. calvin_env uses 200 for all joints
            (the "pybullet" preset; a weaker wrist lets the hand tilt when a finger presses on the desk, and the
            recorded paths then drift twice as far); 40 keeps the light wrist and fingers from pressing 2–3 cm into
            whatever they are driven against under the converged IK, and changes no measured profile.
        gripper_open_width: per-finger target when open, metres (0.04; the reported width is the sum, 0.08).
        gripper_open_force: finger force when opening, N (calvin_env max_joint_force / 100 = 2).
        gripper_close_force: finger force limit when closing, N (200). The finger servo (kv 50 in the MJCF) makes
            the actual squeeze on a held block ~20 N: firm, without the finger sinking into the block.
        gripper_max_velocity: finger velocity limit in m/s (1).
        ik_method: ``"converged"``: damped least squares that stops once the 6-D pose error (m, rad) is below
            ``ik_tolerance``, the null-space pull projected with the undamped pseudo-inverse. ``"pybullet"``:
            PyBullet's calculateInverseKinematics (see ``TcpIK``).
        ik_iterations: at most this many IK iterations per env step (PyBullet's maxNumIterations default: 20).
        ik_tolerance: the error below which the IK stops: the 6-D pose error (converged), or the position error
            in m at the start of an iteration, which then still runs (pybullet; its residualThreshold, 1e-4).
        ik_damping: damping λ of the least squares (J Jᵀ + λ² I). 0.05 keeps steps bounded near singularities
            at a small cost in convergence speed. PyBullet's BussIK uses 0.6: one iteration then goes only part of
            the way, so a pure rotation (which never trips the position check) turns by one damped iteration per
            step, which is calvin_env's sluggish +yaw profile.
        ik_max_step: largest joint change (rad, max over joints) of one IK iteration; 0.3 stops a target far from
            the TCP (it runs ahead when the robot is blocked) from flipping the arm to another IK branch.
            PyBullet: 45° (BussIK's MaxAngleDLS).
        ik_null_space_gain: fraction of the distance to the initial joints removed per iteration in J's null
            space (PyBullet: 0.001, IKTrajectoryHelper's stayCloseToZeroGain; calvin_env's ±7 joint limits never
            add its joint-limit term).
    """

    max_rel_pos: float = MAX_REL_POS
    max_rel_orn: float = MAX_REL_ORN
    position_gain: float = 0.082
    gripper_position_gain: float = 0.1
    max_joint_velocity: float = 2.0
    max_joint_force: float = 200.0
    max_wrist_force: float = 40.0
    gripper_open_width: float = 0.04
    gripper_open_force: float = 2.0
    gripper_close_force: float = 200.0
    gripper_max_velocity: float = 1.0
    ik_method: str = "converged"
    ik_iterations: int = 3
    ik_tolerance: float = 1e-4
    ik_damping: float = 0.05
    ik_max_step: float = 0.3
    ik_null_space_gain: float = 0.05

    def __post_init__(self) -> None:
        for name in (
            "max_rel_pos",
            "max_rel_orn",
            "max_joint_velocity",
            "max_joint_force",
            "max_wrist_force",
            "gripper_open_width",
            "gripper_open_force",
            "gripper_close_force",
            "gripper_max_velocity",
            "ik_tolerance",
            "ik_damping",
            "ik_max_step",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"ControlConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("position_gain", "gripper_position_gain"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"ControlConfig.{name} must be in (0, 1], got {getattr(self, name)!r}")
        if self.ik_iterations < 1:
            raise ValueError(f"ControlConfig.ik_iterations must be >= 1, got {self.ik_iterations!r}")
        if self.ik_method not in IK_METHODS:
            raise ValueError(f"ControlConfig.ik_method must be one of {IK_METHODS}, got {self.ik_method!r}")

    @classmethod
    def preset(cls, name: str) -> ControlConfig:
        """The named controller (``CONTROLLERS``): "converged" (the defaults) or "pybullet"."""
        return cls(**CONTROLLERS[check_controller(name)])


def check_controller(name: str) -> str:
    """A controller preset name (``CONTROLLERS``), else a ValueError naming the choices."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown CALVIN controller {name!r}; expected one of {list(CONTROLLERS)}")
    return name


def euler_to_mat(euler: np.ndarray) -> np.ndarray:
    """Rotation matrix of extrinsic xyz Euler angles: R = Rz(ez) Ry(ey) Rx(ex)."""
    cx, cy, cz = np.cos(euler)
    sx, sy, sz = np.sin(euler)
    return np.array(
        [
            [cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx],
            [sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx],
            [-sy, cy * sx, cy * cx],
        ]
    )


def mat_to_euler(mat: np.ndarray) -> np.ndarray:
    """Extrinsic xyz Euler angles of a rotation matrix (ey in [-π/2, π/2], ex and ez in (-π, π])."""
    ey = math.asin(max(-1.0, min(1.0, -float(mat[2, 0]))))
    ex = math.atan2(float(mat[2, 1]), float(mat[2, 2]))
    ez = math.atan2(float(mat[1, 0]), float(mat[0, 0]))
    return np.array([ex, ey, ez])


def euler_to_quat(euler: np.ndarray) -> np.ndarray:
    """Quaternion (wxyz, w >= 0) of extrinsic xyz Euler angles: qz ⊗ qy ⊗ qx, in closed form (once per env step)."""
    ex, ey, ez = np.asarray(euler, dtype=np.float64).tolist()
    hx, hy, hz = 0.5 * ex, 0.5 * ey, 0.5 * ez
    cx, sx, cy, sy, cz, sz = math.cos(hx), math.sin(hx), math.cos(hy), math.sin(hy), math.cos(hz), math.sin(hz)
    quat = np.array(
        [
            cz * cy * cx + sz * sy * sx,
            cz * cy * sx - sz * sy * cx,
            cz * sy * cx + sz * cy * sx,
            sz * cy * cx - cz * sy * sx,
        ]
    )
    return -quat if quat[0] < 0 else quat


def quat_to_euler(quat: np.ndarray) -> np.ndarray:
    """Extrinsic xyz Euler angles of a unit quaternion (wxyz), as mat_to_euler of its rotation matrix."""
    return np.array(quat_to_euler_tuple(*np.asarray(quat, dtype=np.float64).tolist()))


def quat_to_euler_tuple(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """quat_to_euler on plain floats (the scene observation converts three blocks a step)."""
    sin_ey = 2.0 * (w * y - x * z)
    return (
        math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)),
        math.asin(max(-1.0, min(1.0, sin_ey))),
        math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
    )


def motor_velocity(target: np.ndarray, current: np.ndarray, gain: float | np.ndarray, dt: float) -> np.ndarray:
    """PyBullet POSITION_CONTROL: the joint velocity that removes `gain` of the position error in one step.

    The velocity limit is the actuators' ctrlrange, which MuJoCo clamps to (CalvinSim writes it from ControlConfig).
    """
    return gain * (target - current) / dt


def as_slice(index: np.ndarray) -> slice | np.ndarray:
    """A contiguous ascending index array as a slice (cheaper to index with every substep), else unchanged."""
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return index


class TcpIK:
    """Damped-least-squares IK of a site's pose over a set of hinge joints, with a null-space pull to a rest pose.

    Works on its own MjData so that solving never touches the simulation state. Like PyBullet's
    calculateInverseKinematics with rest poses, it starts from the current joints and iterates; the result lies
    within the joint limits. Two methods (``ControlConfig.ik_method``):
    - ``"converged"``: iterate until the 6-D pose error is below the tolerance, clipping to the joint limits at
      every iteration; the null-space pull is projected with the (nearly) undamped pseudo-inverse so that it does
      not leak into the task.
    - ``"pybullet"``: PyBullet's method for calvin_env's call (limits ±7, ranges 7, rest pose = initial joints:
      bullet3 IKTrajectoryHelper, BussIK ``Jacobian::CalcDeltaThetasDLSwithNullspace``). One iteration is
      dθ = J⁺e + (I − J⁺J)·g·(rest − θ) with the damped J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹, scaled so that no joint moves more
      than ``ik_max_step``; it stops after the iteration that starts within the tolerance of the target POSITION
      (the orientation never stops it), and the joint limits clip only the result.
    """

    def __init__(
        self, model: mujoco.MjModel, site_id: int, joint_ids: list[int], rest: np.ndarray, config: ControlConfig
    ) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.site_id = site_id
        self.qpos_adr = np.array([model.jnt_qposadr[j] for j in joint_ids])
        self.dof_adr = np.array([model.jnt_dofadr[j] for j in joint_ids])
        self.lower = model.jnt_range[joint_ids, 0].copy()
        self.upper = model.jnt_range[joint_ids, 1].copy()
        self.rest = np.asarray(rest, dtype=np.float64).copy()
        self.config = config
        jac = np.zeros((6, model.nv))  # rows: translation (3), rotation (3); mj_jacSite fills the two halves
        self._jacp, self._jacr = jac[:3], jac[3:]
        self._err = np.zeros(6)
        self._sol = np.zeros(6)
        self._damp = config.ik_damping**2 * np.eye(6)
        self._eps = 1e-8 * np.eye(6)
        self._quat = np.zeros(4)
        self._quat_err = np.zeros(3)
        self._err_pos, self._err_rot = self._err[:3], self._err[3:]  # views: the two halves of the error
        self._pull = np.zeros(len(joint_ids))
        self._dq = np.zeros(len(joint_ids))
        self._damped = np.zeros((6, 6))  # J Jᵀ + λ² I, factorised in place
        self._undamped = np.zeros((6, 6))  # J Jᵀ + ε I
        self._task_sol = np.zeros(6)
        self._null_rhs = np.zeros(6)
        self._null_sol = np.zeros(6)
        # contiguous joint addresses (the arm comes first) index as slices: no fancy-index copies per iteration
        self._qpos = as_slice(self.qpos_adr)
        self._dof = as_slice(self.dof_adr)
        if not isinstance(self._qpos, slice) or not isinstance(self._dof, slice):
            raise ValueError(f"TcpIK: the IK joints {joint_ids} must be contiguous in qpos and qvel")
        # views into this MjData (its arrays are never reallocated): no attribute look-up or copy per iteration
        self._jac = jac[:, self._dof]  # 6 × n over the IK joints (a view where the joints are contiguous)
        self._arm_qpos = self.data.qpos[self._qpos]
        self._site_xpos = self.data.site_xpos[site_id]
        self._site_xmat = self.data.site_xmat[site_id]
        self.iterations = 0  # iterations the last solve ran (diagnostics)

    def _pose_error(self, q: np.ndarray, target_pos: np.ndarray, target_quat: np.ndarray) -> np.ndarray:
        """The 6-D error (world frame: position, rotation vector) of the site at joints q (sets the kinematics)."""
        m, d, err, xmat = self.model, self.data, self._err, self._site_xmat
        self._arm_qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        np.subtract(target_pos, self._site_xpos, out=self._err_pos)
        mujoco.mju_mat2Quat(self._quat, xmat)
        # rotation (in the site frame) taking the current orientation to the target; rotate it to world
        mujoco.mju_subQuat(self._quat_err, target_quat, self._quat)
        mujoco.mju_mulMatVec3(self._err_rot, xmat, self._quat_err)
        return err

    def _jacobian(self) -> np.ndarray:
        """The site's 6×n Jacobian over the IK joints at the joints of the last ``_pose_error``."""
        mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self.site_id)
        return self._jac

    def solve(self, q_start: np.ndarray, target_pos: np.ndarray, target_quat: np.ndarray) -> np.ndarray:
        """Joint positions that put the site at (target_pos, target_quat wxyz), within the joint limits."""
        if self.config.ik_method == "pybullet":
            return self._solve_pybullet(q_start, target_pos, target_quat)
        cfg = self.config
        lower, upper, pull, dq = self.lower, self.upper, self._pull, self._dq
        q = np.minimum(np.maximum(np.asarray(q_start, dtype=np.float64), lower), upper)
        tol2, gain, max_step = cfg.ik_tolerance**2, cfg.ik_null_space_gain, cfg.ik_max_step
        self.iterations = 0
        for _ in range(cfg.ik_iterations):
            self.iterations += 1
            err = self._pose_error(q, target_pos, target_quat)
            if err @ err < tol2:
                break
            jac = self._jacobian()
            jjt = jac @ jac.T
            # dq = Jᵀ(JJᵀ + λ²I)⁻¹ e (damped least squares) + (I − J⁺J) pull, J⁺ undamped: one Jᵀ product for both
            np.add(jjt, self._damp, out=self._damped)
            mujoco.mju_cholFactor(self._damped, 1e-12)
            mujoco.mju_cholSolve(self._task_sol, self._damped, err)
            np.subtract(self.rest, q, out=pull)
            pull *= gain
            np.add(jjt, self._eps, out=self._undamped)
            mujoco.mju_cholFactor(self._undamped, 1e-12)
            np.dot(jac, pull, out=self._null_rhs)
            mujoco.mju_cholSolve(self._null_sol, self._undamped, self._null_rhs)
            np.subtract(self._task_sol, self._null_sol, out=self._task_sol)
            np.dot(jac.T, self._task_sol, out=dq)
            dq += pull
            largest = max(map(abs, dq.tolist()))
            if largest > max_step:
                dq *= max_step / largest
            q += dq
            np.maximum(q, lower, out=q)
            np.minimum(q, upper, out=q)
        return q

    def _solve_pybullet(self, q_start: np.ndarray, target_pos: np.ndarray, target_quat: np.ndarray) -> np.ndarray:
        cfg, sol = self.config, self._sol
        q = np.asarray(q_start, dtype=np.float64).copy()
        tol2 = cfg.ik_tolerance**2
        self.iterations = 0
        for _ in range(cfg.ik_iterations):
            self.iterations += 1
            err = self._pose_error(q, target_pos, target_quat)
            converged = err[:3] @ err[:3] <= tol2  # PyBullet checks the position only, then runs this iteration
            jac = self._jacobian()
            damped = jac @ jac.T + self._damp
            mujoco.mju_cholFactor(damped, 0.0)  # U = JJᵀ + λ²I, symmetric positive definite
            # J⁺e + (I - J⁺J) pull = pull + J⁺(e - J pull), with the damped J⁺ = JᵀU⁻¹ as PyBullet
            pull = cfg.ik_null_space_gain * (self.rest - q)
            mujoco.mju_cholSolve(sol, damped, err - jac @ pull)
            dq = pull + jac.T @ sol
            largest = np.abs(dq).max()
            if largest > cfg.ik_max_step:
                dq *= cfg.ik_max_step / largest
            q += dq
            if converged:
                break
        return np.minimum(np.maximum(q, self.lower), self.upper)
