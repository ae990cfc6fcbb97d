"""Feature names shared by the ``calvin_sim`` twin and the end-effector arm.

LeRobot builds a policy's inputs from a robot's flat feature dicts (``lerobot.utils.feature_utils``):
every ``float`` feature whose key ends in ``.pos`` or ``.vel`` goes, in dict order, into
``observation.state`` (and, for actions, into ``action``), and every ``(H, W, 3)`` feature ``<cam>`` becomes
``observation.images.<cam>``. So:

- state keys are CALVIN's ``robot_obs`` names with ``.pos`` (``tcp_x.pos`` … ``gripper_action.pos``), in
  CALVIN order, which makes ``observation.state`` the 15-D ``robot_obs`` the policy was trained on;
- action keys are the 7 relative end-effector command names with ``.vel`` (``x.vel`` … ``gripper.vel``): a
  relative action is a per-step displacement command, i.e. a velocity in CALVIN's normalised units, and
  the ``.vel`` suffix keeps these keys apart from the ``.pos`` state keys that LeRobot's
  return-to-initial-position teardown sends back to the robot;
- cameras ``static`` and ``gripper`` give ``observation.images.static`` / ``observation.images.gripper``.
"""

from collections.abc import Mapping
from typing import Any

import numpy as np

from lerobot_spil.datasets.schema import ACTION_DIM, ACTION_NAMES, ROBOT_OBS_DIM, ROBOT_OBS_NAMES

STATE_KEYS: list[str] = [f"{name}.pos" for name in ROBOT_OBS_NAMES]
REL_ACTION_KEYS: list[str] = [f"{name}.vel" for name in ACTION_NAMES]
STATIC_CAMERA = "static"
GRIPPER_CAMERA = "gripper"

# Slices of CALVIN's robot_obs (schema.ROBOT_OBS_NAMES).
TCP_POS = slice(0, 3)
TCP_EULER = slice(3, 6)
GRIPPER_WIDTH = 6
JOINTS = slice(7, 14)
GRIPPER_ACTION = 14


def robot_obs_to_features(robot_obs: np.ndarray) -> dict[str, float]:
    """15-D CALVIN ``robot_obs`` -> the robot's state feature dict (``tcp_x.pos`` …)."""
    robot_obs = np.asarray(robot_obs, dtype=np.float64)
    if robot_obs.shape != (ROBOT_OBS_DIM,):
        raise ValueError(f"robot_obs has shape {robot_obs.shape}, expected ({ROBOT_OBS_DIM},)")
    return {key: float(v) for key, v in zip(STATE_KEYS, robot_obs, strict=True)}


def action_value(action: Mapping[str, Any], key: str, error: type[ValueError] = ValueError) -> float:
    """``action[key]`` as a float, or ``error`` naming the key and the value when it is not a number (a string
    such as ``"abc"``, ``None``, a vector): a plain ``float()`` would not say which key was wrong."""
    value = action[key]
    if value is not None and not isinstance(value, str | bytes):
        try:
            return float(value)
        except (TypeError, ValueError):
            pass
    raise error(f"action {key!r} is {value!r} ({type(value).__name__}), expected a number; nothing was sent")


def rel_action_from_features(action: dict[str, float]) -> np.ndarray:
    """The robot's action dict (``x.vel`` … ``gripper.vel``) -> 7-D CALVIN relative action."""
    missing = [k for k in REL_ACTION_KEYS if k not in action]
    if missing:
        raise ValueError(f"relative action is missing keys {missing}; got {sorted(action)}, expected {REL_ACTION_KEYS}")
    return np.array([action_value(action, k) for k in REL_ACTION_KEYS], dtype=np.float64)


def rel_action_to_features(action: np.ndarray) -> dict[str, float]:
    action = np.asarray(action, dtype=np.float64)
    if action.shape != (ACTION_DIM,):
        raise ValueError(f"relative action has shape {action.shape}, expected ({ACTION_DIM},)")
    return {key: float(v) for key, v in zip(REL_ACTION_KEYS, action, strict=True)}


def is_state_target(action: dict) -> bool:
    """True for an action made of state keys: LeRobot's return-to-initial-position teardown (and the
    episodic strategy's reset phase) interpolates the ``.pos`` observation keys and sends them as actions."""
    return bool(action) and set(action) <= set(STATE_KEYS) and {"tcp_x.pos", "tcp_y.pos", "tcp_z.pos"} <= set(action)


def state_target_to_rel_action(action: dict[str, float], tcp_position: np.ndarray, pos_step_m: float) -> np.ndarray:
    """Turn a state-keyed target into the relative action that moves the TCP toward its position.

    Only the position is followed (orientation is held): LeRobot interpolates each key linearly, and a
    linear blend of Euler angles near ±π (CALVIN's roll is ≈3.09 rad) passes through orientations far from
    both ends. The gripper follows the sign of ``gripper_action.pos`` (>0 open). The result goes through
    the same clipping and safety limits as a policy action.
    """
    delta = np.array([action_value(action, k) for k in ("tcp_x.pos", "tcp_y.pos", "tcp_z.pos")]) - np.asarray(
        tcp_position
    )
    gripper = 1.0 if "gripper_action.pos" not in action or action_value(action, "gripper_action.pos") > 0 else -1.0
    rel = np.zeros(ACTION_DIM)
    rel[:3] = np.clip(delta / pos_step_m, -1.0, 1.0)
    rel[6] = gripper
    return rel
