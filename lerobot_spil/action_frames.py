"""World-frame ↔ gripper (TCP) frame conversion of CALVIN relative actions, shared by both SPIL stages.

CALVIN's ``rel_actions`` (the schema's ``action``) are world-frame deltas: translation ``a[0:3]``, Euler
rotation ``a[3:6]`` (added component-wise to the TCP's Euler angles by the robot), gripper ``a[6]``. The
original SPIL/HULC code learns skills and imitates in the TCP frame given by the raw ``robot_obs``
(``robot_obs[0:3]`` TCP position, ``robot_obs[3:6]`` TCP Euler angles, world frame):

- translation: ``t_tcp = R(e)ᵀ t_world`` with ``e = robot_obs[3:6]``;
- rotation: the original code's small-angle trick. The world-frame Euler delta is scaled down by
  ``ORIENTATION_DOWNSCALE`` (0.01) so it is a pseudo-infinitesimal rotation, the resulting rotation is
  expressed in the TCP frame and read back as Euler angles, and those are scaled up again by 1/0.01.
  Scaling keeps the result a *linear-ish* map of the action (a delta of 1 stays of order 1) instead of a
  large finite rotation whose Euler angles would wrap;
- gripper: unchanged.

Two deliberate differences from the original ``world_to_tcp_frame``/``tcp_to_world_frame`` (HULC
``utils.py``), both about what "the TCP frame" is:

- Euler convention. ``robot_obs[3:6]`` are *extrinsic* xyz angles (PyBullet ``getEulerFromQuaternion``,
  scipy ``"xyz"``: ``R = Rz·Ry·Rx``), and so are this project's MuJoCo observations. The original code
  builds ``R`` with pytorch3d's ``"XYZ"`` (intrinsic, ``R = Rx·Ry·Rz``), which is not the TCP orientation.
  ``convention="xyz"`` (default) uses the true gripper frame; ``convention="XYZ"`` reproduces the original.
- Rotation sign. The original stores the Euler angles of ``R_newᵀ·R_old`` (the inverse of the gripper's
  own rotation); here the TCP delta is ``R_oldᵀ·R_new``, so with an identity orientation TCP and world
  actions coincide. Both directions use the same choice, so the pair stays an exact inverse.

Exactness: ``tcp_to_world(world_to_tcp(a, o), o) == a`` up to float rounding (the computation runs in
float64) as long as the new orientation's pitch ``e_y + 0.01·a[4]`` stays inside (−π/2, π/2), where Euler
angles are unique — always the case for CALVIN's gripper-down poses.
"""

import torch
from torch import Tensor

ACTION_FRAMES = ("tcp", "world")
EULER_CONVENTIONS = ("xyz", "XYZ")
# Scale of the pseudo-infinitesimal rotation in the original code ("downscaling is necessary here").
ORIENTATION_DOWNSCALE = 0.01
ACTION_DIM = 7
_TCP_EULER = slice(3, 6)


def _axis_rotations(angles: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Rx, Ry, Rz (…,3,3) for angles (…,3)."""
    c, s = torch.cos(angles), torch.sin(angles)
    one, zero = torch.ones_like(c[..., 0]), torch.zeros_like(c[..., 0])

    def mat(*rows: Tensor) -> Tensor:
        return torch.stack(rows, dim=-1).reshape(*angles.shape[:-1], 3, 3)

    cx, cy, cz = c.unbind(-1)
    sx, sy, sz = s.unbind(-1)
    rx = mat(one, zero, zero, zero, cx, -sx, zero, sx, cx)
    ry = mat(cy, zero, sy, zero, one, zero, -sy, zero, cy)
    rz = mat(cz, -sz, zero, sz, cz, zero, zero, zero, one)
    return rx, ry, rz


def euler_to_matrix(euler: Tensor, convention: str = "xyz") -> Tensor:
    """Rotation matrices (…,3,3) of Euler angles (…,3).

    ``"xyz"``: extrinsic (Rz·Ry·Rx); ``"XYZ"``: intrinsic (Rx·Ry·Rz).
    """
    _check_convention(convention)
    rx, ry, rz = _axis_rotations(euler)
    return rz @ ry @ rx if convention == "xyz" else rx @ ry @ rz


def matrix_to_euler(matrix: Tensor, convention: str = "xyz") -> Tensor:
    """Euler angles (…,3) of rotation matrices (…,3,3); the inverse of :func:`euler_to_matrix` for |pitch| < π/2."""
    _check_convention(convention)
    if convention == "XYZ":
        # Rx(a)·Ry(b)·Rz(c) transposed is Rz(-c)·Ry(-b)·Rx(-a): extrinsic xyz with angles (-a, -b, -c).
        return -matrix_to_euler(matrix.transpose(-1, -2), "xyz")
    r = matrix
    ex = torch.atan2(r[..., 2, 1], r[..., 2, 2])
    ey = torch.atan2(-r[..., 2, 0], torch.sqrt(r[..., 0, 0] ** 2 + r[..., 1, 0] ** 2))
    ez = torch.atan2(r[..., 1, 0], r[..., 0, 0])
    return torch.stack([ex, ey, ez], dim=-1)


def _wrap_angle(angle: Tensor) -> Tensor:
    """Angles wrapped into [-π, π)."""
    return torch.remainder(angle + torch.pi, 2 * torch.pi) - torch.pi


def _check_convention(convention: str) -> None:
    if convention not in EULER_CONVENTIONS:
        raise ValueError(f"Euler convention must be one of {EULER_CONVENTIONS}, got {convention!r}")


def _prepare(actions: Tensor, robot_obs: Tensor) -> tuple[Tensor, Tensor]:
    """Checks shapes and returns float64 actions and TCP Euler angles, broadcast to one leading shape."""
    if actions.shape[-1] != ACTION_DIM:
        raise ValueError(
            f"actions must have a last dimension of {ACTION_DIM} (translation 3, rotation 3, gripper 1), "
            f"got shape {tuple(actions.shape)}"
        )
    if robot_obs.shape[-1] < _TCP_EULER.stop:
        raise ValueError(
            "robot_obs must hold at least the TCP position and Euler angles (CALVIN robot_obs, 15 values), "
            f"got shape {tuple(robot_obs.shape)}"
        )
    try:
        lead = torch.broadcast_shapes(actions.shape[:-1], robot_obs.shape[:-1])
    except RuntimeError as e:
        raise ValueError(
            f"actions {tuple(actions.shape)} and robot_obs {tuple(robot_obs.shape)} have leading shapes that "
            "do not broadcast (give one robot_obs per action, or one per window as (B, 1, 15))"
        ) from e
    actions64 = actions.to(torch.float64).expand(*lead, ACTION_DIM)
    euler64 = robot_obs[..., _TCP_EULER].to(torch.float64).expand(*lead, 3)
    return actions64, euler64


def world_to_tcp(actions: Tensor, robot_obs: Tensor, convention: str = "xyz") -> Tensor:
    """World-frame rel actions (…,7) → TCP-frame rel actions (…,7), using the raw robot_obs (…,15).

    ``robot_obs`` broadcasts against ``actions`` over the leading dims (e.g. (B,1,15) converts a whole window
    with its first frame's pose). Returns the dtype of ``actions``.
    """
    a, euler = _prepare(actions, robot_obs)
    r_old = euler_to_matrix(euler, convention)
    pos_tcp = (r_old.transpose(-1, -2) @ a[..., 0:3].unsqueeze(-1)).squeeze(-1)
    # Small-angle trick: the new orientation after a downscaled world-frame Euler delta, seen from the TCP.
    r_new = euler_to_matrix(euler + ORIENTATION_DOWNSCALE * a[..., 3:6], convention)
    orn_tcp = _wrap_angle(matrix_to_euler(r_old.transpose(-1, -2) @ r_new, convention)) / ORIENTATION_DOWNSCALE
    return torch.cat([pos_tcp, orn_tcp, a[..., 6:7]], dim=-1).to(actions.dtype)


def tcp_to_world(actions: Tensor, robot_obs: Tensor, convention: str = "xyz") -> Tensor:
    """TCP-frame rel actions (…,7) → world-frame rel actions (…,7); the exact inverse of :func:`world_to_tcp`."""
    a, euler = _prepare(actions, robot_obs)
    r_old = euler_to_matrix(euler, convention)
    pos_world = (r_old @ a[..., 0:3].unsqueeze(-1)).squeeze(-1)
    r_new = r_old @ euler_to_matrix(ORIENTATION_DOWNSCALE * a[..., 3:6], convention)
    orn_world = _wrap_angle(matrix_to_euler(r_new, convention) - euler) / ORIENTATION_DOWNSCALE
    return torch.cat([pos_world, orn_world, a[..., 6:7]], dim=-1).to(actions.dtype)


def _check_frame(frame: str) -> None:
    if frame not in ACTION_FRAMES:
        raise ValueError(f"action frame must be one of {ACTION_FRAMES}, got {frame!r}")


def world_to_frame(actions: Tensor, robot_obs: Tensor, frame: str, convention: str = "xyz") -> Tensor:
    """World-frame rel actions expressed in ``frame`` ("tcp": :func:`world_to_tcp`; "world": unchanged)."""
    _check_frame(frame)
    return world_to_tcp(actions, robot_obs, convention) if frame == "tcp" else actions


def frame_to_world(actions: Tensor, robot_obs: Tensor, frame: str, convention: str = "xyz") -> Tensor:
    """Rel actions given in ``frame`` back to the world frame the robot/env expects."""
    _check_frame(frame)
    return tcp_to_world(actions, robot_obs, convention) if frame == "tcp" else actions
