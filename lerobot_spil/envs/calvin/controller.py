"""calvin_env's robot control in MuJoCo: target-pose accumulation, TCP inverse kinematics, PyBullet-style motors.

calvin_env (`calvin_env/robot/robot.py`) turns a relative action into motion like this, and so does this module:
1. the 7-D action in [-1, 1] is scaled by 0.02 m / 0.05 rad and ADDED to a stored target pose (position + Euler
   xyz angles, component-wise, no wrapping); the target is reset to the measured TCP pose on reset;
2. inverse kinematics of the TCP for that target (PyBullet's damped least squares with the null space pulled
   toward the initial joints; here `TcpIK`), clipped to the joint limits;
3. joint position control with PyBullet's POSITION_CONTROL motor law, evaluated at every physics substep:
   commanded joint velocity = position_gain * (q_target - q) / dt, clipped to the maximum joint velocity (2 rad/s
   for the arm, 1 m/s for the fingers), with a force limit (200 N·m for the arm; 200 N to close the gripper, 2 N
   to open it). `motor_velocity()` is that law; the MJCF's velocity servos realise it (arm servo gain = force
   limit / velocity limit, so a blocked joint pushes with at most 200 N·m, 40 N·m at the wrist; the finger servo
   squeezes a held block with ~20 N, see panda_longer_finger.xml for why not 200).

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


@dataclass
class ControlConfig:
    """calvin_env's control constants (conf/robot/panda.yaml, robot.py, PyBullet motor defaults).

    Args:
        max_rel_pos: metres of TCP target motion per unit of relative action (calvin_env max_rel_pos, 0.02).
        max_rel_orn: radians of target Euler change per unit of relative action (max_rel_orn, 0.05).
        position_gain: arm motor gain (dimensionless): the fraction of the joint position error the motor removes
            in one physics substep, as PyBullet's POSITION_CONTROL positionGain. PyBullet's nominal 0.1 makes the
            first +x step 11.4 mm; 0.082 reproduces calvin_env's MEASURED step responses (10, 15, 17.5, 18.5,
            19 mm for +x; 0.022, 0.042, 0.047, 0.049 rad for +yaw), which PyBullet's IK and solver slow down.
        gripper_position_gain: finger motor gain; PyBullet's 0.1 reproduces the measured 0.080 -> 0.006 m close in
            3 steps and open in ~6.
        max_joint_velocity: arm joint velocity limit in rad/s (calvin_env maxVelocity 2).
        max_joint_force: motor force limit of arm joints 1–4 in N·m (calvin_env max_joint_force 200).
        max_wrist_force: motor force limit of the wrist joints 5–7 in N·m. calvin_env uses 200 for all joints;
            40 keeps the light wrist and fingers from pressing 2–3 cm into whatever they are driven against (MuJoCo's
            contacts are soft in proportion to the effective mass behind them), and changes no measured profile.
        gripper_open_width: per-finger target when open, metres (0.04; the reported width is the sum, 0.08).
        gripper_open_force: finger force when opening, N (calvin_env max_joint_force / 100 = 2).
        gripper_close_force: finger force limit when closing, N (200). The finger servo (kv 50 in the MJCF) makes
            the actual squeeze on a held block ~20 N: firm, without the finger sinking into the block.
        gripper_max_velocity: finger velocity limit in m/s (1).
        ik_iterations: at most this many damped-least-squares iterations per env step.
        ik_tolerance: stop iterating when the 6-D pose error (m, rad) is below this.
        ik_damping: damping λ of the least squares (J Jᵀ + λ² I): keeps steps bounded near singularities
            (a stretched arm, an unreachable target) at a small cost in convergence speed elsewhere.
        ik_max_step: largest joint change (rad, max over joints) of one IK iteration, so that a target far from the
            TCP (the target runs ahead when the robot is blocked) cannot flip the arm to another IK branch.
        ik_null_space_gain: fraction of the distance to the initial joints removed per iteration in J's null space.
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
    """Quaternion (wxyz) of extrinsic xyz Euler angles."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, euler_to_mat(np.asarray(euler, dtype=np.float64)).ravel())
    return quat


def quat_to_euler(quat: np.ndarray) -> np.ndarray:
    """Extrinsic xyz Euler angles of a quaternion (wxyz)."""
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=np.float64))
    return mat_to_euler(mat.reshape(3, 3))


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
    calculateInverseKinematics with rest poses, it starts from the current joints and iterates a few times.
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
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._err = np.zeros(6)
        self._jac = np.zeros((6, len(joint_ids)))
        self._sol = np.zeros(6)
        self._damp = config.ik_damping**2 * np.eye(6)
        self._eps = 1e-8 * np.eye(6)
        self._quat = np.zeros(4)
        self._quat_err = np.zeros(3)
        # contiguous joint addresses (the arm comes first) index as slices: no fancy-index copies per iteration
        self._qpos = as_slice(self.qpos_adr)
        self._dof = as_slice(self.dof_adr)

    def _chol_solve(self, mat: np.ndarray, vec: np.ndarray) -> np.ndarray:
        """x with mat @ x = vec for a symmetric positive definite 6×6 mat (MuJoCo's Cholesky: no numpy overhead)."""
        mujoco.mju_cholFactor(mat, 1e-12)
        mujoco.mju_cholSolve(self._sol, mat, vec)
        return self._sol.copy()

    def solve(self, q_start: np.ndarray, target_pos: np.ndarray, target_quat: np.ndarray) -> np.ndarray:
        """Joint positions that put the site at (target_pos, target_quat wxyz), within the joint limits."""
        m, d, cfg, site = self.model, self.data, self.config, self.site_id
        lower, upper = self.lower, self.upper
        q = np.minimum(np.maximum(np.asarray(q_start, dtype=np.float64), lower), upper)
        err, jac, jacp, jacr = self._err, self._jac, self._jacp, self._jacr
        tol2 = cfg.ik_tolerance**2
        for _ in range(cfg.ik_iterations):
            d.qpos[self._qpos] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            xmat = d.site_xmat[site]
            np.subtract(target_pos, d.site_xpos[site], out=err[:3])
            mujoco.mju_mat2Quat(self._quat, xmat)
            # rotation (in the site frame) taking the current orientation to the target; rotate it to world
            mujoco.mju_subQuat(self._quat_err, target_quat, self._quat)
            err[3:] = xmat.reshape(3, 3) @ self._quat_err
            if err @ err < tol2:
                break
            mujoco.mj_jacSite(m, d, jacp, jacr, site)
            jac[:3] = jacp[:, self._dof]
            jac[3:] = jacr[:, self._dof]
            jjt = jac @ jac.T
            dq = jac.T @ self._chol_solve(jjt + self._damp, err)  # damped least squares
            # null-space pull toward the rest pose, projected with the (nearly) undamped pseudo-inverse so that it
            # does not leak into the task
            pull = cfg.ik_null_space_gain * (self.rest - q)
            dq += pull - jac.T @ self._chol_solve(jjt + self._eps, jac @ pull)
            largest = np.abs(dq).max()
            if largest > cfg.ik_max_step:
                dq *= cfg.ik_max_step / largest
            q = np.minimum(np.maximum(q + dq, lower), upper)
        return q
