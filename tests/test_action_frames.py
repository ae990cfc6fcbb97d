"""World ↔ TCP frame conversion of rel actions: exact inverses, hand-computed cases, the original's convention."""

import math

import pytest
import torch
from scipy.spatial.transform import Rotation

from lerobot_spil.action_frames import (
    euler_to_matrix,
    frame_to_world,
    matrix_to_euler,
    tcp_to_world,
    world_to_frame,
    world_to_tcp,
)


def robot_obs(euler: tuple[float, float, float], batch: tuple[int, ...] = ()) -> torch.Tensor:
    obs = torch.zeros(*batch, 15, dtype=torch.float64)
    obs[..., 0:3] = torch.tensor([0.1, -0.2, 0.5], dtype=torch.float64)
    obs[..., 3:6] = torch.tensor(euler, dtype=torch.float64)
    return obs


@pytest.mark.parametrize("convention", ["xyz", "XYZ"])
def test_euler_matrices_match_scipy(convention):
    euler = torch.tensor([[0.3, -0.4, 1.2], [3.09, -0.03, 1.55], [-2.0, 1.2, -3.0]], dtype=torch.float64)
    expected = Rotation.from_euler(convention, euler.numpy()).as_matrix()
    torch.testing.assert_close(euler_to_matrix(euler, convention), torch.from_numpy(expected))
    torch.testing.assert_close(matrix_to_euler(euler_to_matrix(euler, convention), convention), euler)


@pytest.mark.parametrize("convention", ["xyz", "XYZ"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_round_trip_is_exact(convention, dtype):
    gen = torch.Generator().manual_seed(0)
    actions = (torch.rand(16, 5, 7, generator=gen) * 2 - 1).to(dtype)
    obs = torch.zeros(16, 1, 15)
    obs[..., 3:6] = torch.rand(16, 1, 3, generator=gen) * 2 - 1
    obs[:8, :, 3] = 3.1  # CALVIN's gripper-down roll, next to ±π
    obs = obs.to(dtype)
    tol = 1e-5 if dtype == torch.float32 else 1e-10
    tcp = world_to_tcp(actions, obs, convention)
    assert tcp.dtype == dtype and tcp.shape == actions.shape
    torch.testing.assert_close(tcp_to_world(tcp, obs, convention), actions, atol=tol, rtol=0)
    torch.testing.assert_close(
        world_to_tcp(tcp_to_world(actions, obs, convention), obs, convention), actions, atol=tol, rtol=0
    )
    assert not torch.allclose(tcp[..., :6], actions[..., :6], atol=1e-3)  # it really changed frame


def test_gripper_down_pose_by_hand():
    # Gripper pointing down: R = Rx(π). World +x stays +x, +y → −y, +z → −z; a world yaw is a TCP yaw of −1.
    obs = robot_obs((math.pi, 0.0, 0.0))
    actions = torch.tensor(
        [[1.0, 0, 0, 0, 0, 0, 1], [0, 1.0, 0, 0, 0, 0, -1], [0, 0, 1.0, 0, 0, 0, 1], [0, 0, 0, 0, 0, 1.0, 1]],
        dtype=torch.float64,
    )
    expected = torch.tensor(
        [[1.0, 0, 0, 0, 0, 0, 1], [0, -1.0, 0, 0, 0, 0, -1], [0, 0, -1.0, 0, 0, 0, 1], [0, 0, 0, 0, 0, -1.0, 1]],
        dtype=torch.float64,
    )
    torch.testing.assert_close(world_to_tcp(actions, obs), expected, atol=1e-9, rtol=0)


def test_yawed_pose_by_hand():
    # TCP yawed by +90°: world +x is the TCP's −y axis; a world yaw of 1 stays a TCP yaw of 1 (same axis).
    obs = robot_obs((0.0, 0.0, math.pi / 2))
    actions = torch.tensor([[0.5, 0, 0, 0, 0, 1.0, -1]], dtype=torch.float64)
    torch.testing.assert_close(
        world_to_tcp(actions, obs), torch.tensor([[0, -0.5, 0, 0, 0, 1.0, -1]], dtype=torch.float64), atol=1e-9, rtol=0
    )


def test_identity_orientation_leaves_actions_unchanged():
    actions = torch.rand(3, 7, dtype=torch.float64) * 2 - 1
    torch.testing.assert_close(world_to_tcp(actions, robot_obs((0.0, 0.0, 0.0))), actions, atol=1e-9, rtol=0)


def test_one_robot_obs_per_window_broadcasts():
    gen = torch.Generator().manual_seed(1)
    actions = torch.rand(4, 5, 7, generator=gen, dtype=torch.float64) * 2 - 1
    obs = robot_obs((3.0, 0.1, 1.5), (4, 1))
    batched = world_to_tcp(actions, obs)
    for b in range(4):
        for t in range(5):
            torch.testing.assert_close(batched[b, t], world_to_tcp(actions[b, t], obs[b, 0]))


def test_frame_dispatch():
    actions = torch.rand(2, 5, 7, dtype=torch.float64)
    obs = robot_obs((math.pi, 0.0, 0.0), (2, 1))
    assert world_to_frame(actions, obs, "world") is actions
    assert frame_to_world(actions, obs, "world") is actions
    torch.testing.assert_close(world_to_frame(actions, obs, "tcp"), world_to_tcp(actions, obs))
    torch.testing.assert_close(frame_to_world(actions, obs, "tcp"), tcp_to_world(actions, obs))
    with pytest.raises(ValueError, match="action frame must be one of"):
        world_to_frame(actions, obs, "gripper")


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match=r"last dimension of 7.*\(2, 6\)"):
        world_to_tcp(torch.zeros(2, 6), torch.zeros(2, 15))
    with pytest.raises(ValueError, match="robot_obs must hold"):
        world_to_tcp(torch.zeros(2, 7), torch.zeros(2, 4))
    with pytest.raises(ValueError, match="do not broadcast"):
        world_to_tcp(torch.zeros(3, 5, 7), torch.zeros(2, 1, 15))
    with pytest.raises(ValueError, match="Euler convention"):
        world_to_tcp(torch.zeros(2, 7), torch.zeros(2, 15), convention="zyx")
