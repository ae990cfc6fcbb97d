"""A small LeRobotDataset in the project schema with structured synthetic actions, for the tests.

Every episode is a chain of *segments* of ``segment_len`` frames; each segment is one pure base skill:

- ``translation``: a constant world-frame translation (along a world axis or any direction, × magnitude U[0.5, 1]);
- ``rotation``: a constant world-frame Euler rotation delta (same directions and magnitudes);
- ``grasp``: no motion; the open gripper closes and opens again inside the segment (grasp and release).
  Outside grasp segments the gripper stays open, so the gripper state carries no within-skill variance.

The robot state integrates the actions like CALVIN's robot (``pos += 0.02·a[0:3]``, ``euler += 0.05·a[3:6]``,
gripper width follows the gripper action one frame later), starting from a gripper-down pose near CALVIN's
neutral pose; directions are reflected to stay inside a box and away from pitch ±π/2. So ``observation.state``
is a consistent raw robot_obs for the frame conversion.

The cameras carry a learnable signal for stage-2 tests: the static image's colour encodes the current
translation (channels 0–2) and the gripper image's colour the current rotation and gripper action.

Language episodes (``language_fraction`` of the episodes, at the end) repeat one base skill and carry an
instruction as ``task`` (see ``SKILL_INSTRUCTIONS``), with a ``LanguageEpisodeRecord`` each; play episodes
carry ``NO_INSTRUCTION``. The per-episode segment plan is written to ``meta/spil_synthetic_segments.json``
(``load_synthetic_segments``) so that tests know the ground-truth skill of every segment.
"""

import json
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_spil.datasets.schema import (
    FPS,
    NO_INSTRUCTION,
    LanguageEpisodeRecord,
    append_language_record,
    dataset_features,
    make_frame,
)
from lerobot_spil.envs.calvin.controller import MAX_REL_ORN, MAX_REL_POS
from lerobot_spil.skills import BASE_SKILLS

SEGMENTS_FILE = "meta/spil_synthetic_segments.json"
# Instruction and CALVIN task id of a language episode showing each base skill.
SKILL_INSTRUCTIONS = {
    "translation": ("push_red_block_right", "go push the red block right"),
    "rotation": ("rotate_red_block_right", "take the red block and rotate it to the right"),
    "grasp": ("lift_red_block_table", "grasp and lift the red block"),
}
# CALVIN-like start pose: TCP position (m), extrinsic xyz Euler angles (gripper pointing down), joints.
_START_POS = np.array([0.02, -0.23, 0.56])
_START_EULER = np.array([3.09, -0.03, 1.55])
_JOINTS = np.array([-1.21779206, 1.03987646, 2.11978261, -2.34205014, -0.87015947, 1.64119353, 0.55344866])
_POS_BOX = 0.2  # max |pos − start| per axis (m)
_PITCH_LIMIT = 0.6  # max |pitch| (rad)
_GRIPPER_OPEN_WIDTH = 0.08  # m


def _as_hw(size: int | tuple[int, int]) -> tuple[int, int]:
    return (size, size) if isinstance(size, int) else (int(size[0]), int(size[1]))


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


DIRECTIONS = ("axes", "positive_axes", "any")


def _direction(rng: np.random.Generator, directions: str) -> np.ndarray:
    """A motion of magnitude U[0.5, 1] along a random world axis (±, or + only), or along any direction."""
    if directions == "any":
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
    else:
        v = np.zeros(3)
        v[rng.integers(3)] = 1.0 if directions == "positive_axes" else rng.choice([-1.0, 1.0])
    return v * rng.uniform(0.5, 1.0)


def synthetic_episode(
    rng: np.random.Generator,
    skills: list[str],
    segment_len: int,
    directions: str = "axes",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World-frame rel actions (N,7), raw robot_obs (N,15) and absolute actions (N,7) for a segment plan."""
    if segment_len < 3:
        raise ValueError(f"segment_len must be >= 3 (a grasp closes and reopens the gripper), got {segment_len}")
    gripper = last_gripper = 1.0
    pos, euler, width = _START_POS.copy(), _START_EULER.copy(), _GRIPPER_OPEN_WIDTH
    actions, robot_obs, abs_actions = [], [], []
    for skill in skills:
        if skill not in BASE_SKILLS:
            raise ValueError(f"unknown base skill {skill!r}; expected one of {BASE_SKILLS}")
        move = _direction(rng, directions)
        # A grasp closes the open gripper and opens it again (the first window of the segment sees the close).
        close_at = int(rng.integers(1, min(segment_len - 2, 4) + 1))
        open_at = int(rng.integers(close_at + 1, segment_len))
        for step in range(segment_len):
            a = np.zeros(7)
            if skill == "translation":
                # Reflect so the TCP stays inside the box around the start position.
                out = np.abs(pos + MAX_REL_POS * move - _START_POS) > _POS_BOX
                move[out] *= -1
                a[0:3] = move
            elif skill == "rotation":
                if abs(euler[1] + MAX_REL_ORN * move[1]) > _PITCH_LIMIT:
                    move[1] *= -1
                a[3:6] = move
            else:
                gripper = -1.0 if close_at <= step < open_at else 1.0
            a[6] = gripper
            robot_obs.append(np.concatenate([pos, euler, [width], _JOINTS, [last_gripper]]))
            actions.append(a)
            last_gripper = a[6]
            pos = pos + MAX_REL_POS * a[0:3]
            euler = _wrap(euler + MAX_REL_ORN * a[3:6])
            width = _GRIPPER_OPEN_WIDTH if a[6] > 0 else 0.0
            abs_actions.append(np.concatenate([pos, euler, [a[6]]]))
    return np.asarray(actions), np.asarray(robot_obs), np.asarray(abs_actions)


def _images(action: np.ndarray, static_hw: tuple[int, int], gripper_hw: tuple[int, int]):
    static_rgb = np.clip(127.5 + 120 * action[0:3], 0, 255).astype(np.uint8)
    gripper_rgb = np.clip(127.5 + 120 * np.array([action[3], action[4], action[6]]), 0, 255).astype(np.uint8)
    return (np.broadcast_to(static_rgb, (*static_hw, 3)).copy(), np.broadcast_to(gripper_rgb, (*gripper_hw, 3)).copy())


def make_synthetic_play_dataset(
    root: str | Path,
    repo_id: str = "local/spil_synthetic",
    *,
    num_episodes: int = 6,
    episode_len: int = 60,
    static_size: int | tuple[int, int] = 16,
    gripper_size: int | tuple[int, int] = 8,
    language_fraction: float = 0.0,
    segment_len: int = 5,
    directions: str = "axes",
    seed: int = 0,
) -> LeRobotDataset:
    """Create (with ``LeRobotDataset.create``) and finalize a synthetic play dataset at ``root``.

    Args:
        root: dataset directory; must not exist yet (LeRobot refuses to overwrite).
        repo_id: any name, e.g. ``local/spil_synthetic``; nothing is pushed.
        num_episodes: total episodes (play + language).
        episode_len: frames per episode; a multiple of ``segment_len`` keeps every segment whole.
        static_size, gripper_size: camera sizes (H, W) or one int for square images (stored as PNG).
        language_fraction: share of the episodes that are language episodes (one skill, an instruction).
        segment_len: frames per pure-skill segment (the skill horizon N_h = 5 aligns windows with segments).
        directions: "axes" (motions along ± world axes), "positive_axes" (+ only, except where the workspace
            box reflects a motion: each base skill then has its own mean action, so even a short training run
            separates the three skills in latent space) or "any" (uniformly random directions).
        seed: seed of the segment plan, directions and flip positions.

    Returns:
        The finalized, readable dataset (all episodes saved, ``meta/spil_synthetic_segments.json`` written).
    """
    if num_episodes < 1 or episode_len < 1 or segment_len < 1:
        raise ValueError(
            f"num_episodes, episode_len and segment_len must be >= 1, got {num_episodes}, {episode_len}, {segment_len}"
        )
    if directions not in DIRECTIONS:
        raise ValueError(f"directions must be one of {DIRECTIONS}, got {directions!r}")
    if not 0.0 <= language_fraction <= 1.0:
        raise ValueError(f"language_fraction must be in [0, 1], got {language_fraction}")
    root = Path(root)
    static_hw, gripper_hw = _as_hw(static_size), _as_hw(gripper_size)
    rng = np.random.default_rng(seed)
    num_language = int(round(num_episodes * language_fraction))
    num_segments = -(-episode_len // segment_len)
    dataset = LeRobotDataset.create(
        repo_id,
        FPS,
        dataset_features(use_videos=False, static_shape=(*static_hw, 3), gripper_shape=(*gripper_hw, 3)),
        root=root,
        robot_type="synthetic",
        use_videos=False,
    )
    plans = []
    for episode in range(num_episodes):
        language = episode >= num_episodes - num_language
        if language:
            skill = BASE_SKILLS[episode % len(BASE_SKILLS)]
            plan = [skill] * num_segments
            task_id, task = SKILL_INSTRUCTIONS[skill]
        else:
            # Cycle through the three skills in a shuffled order so every play episode shows all of them.
            plan = [BASE_SKILLS[i] for i in np.concatenate([rng.permutation(3) for _ in range(num_segments // 3 + 1)])]
            plan = plan[:num_segments]
            task = NO_INSTRUCTION
        actions, robot_obs, abs_actions = synthetic_episode(rng, plan, segment_len, directions=directions)
        for t in range(episode_len):
            static, grip = _images(actions[t], static_hw, gripper_hw)
            dataset.add_frame(make_frame(static, grip, robot_obs[t], np.zeros(24), actions[t], abs_actions[t], task))
        dataset.save_episode()
        if language:
            append_language_record(
                root,
                LanguageEpisodeRecord(
                    episode_index=episode, task_id=task_id, instruction=task,
                    source="synthetic", source_start=0, source_end=episode_len - 1,
                ),
            )  # fmt: skip
        plans.append({"episode_index": episode, "segment_len": segment_len, "skills": plan, "language": language})
    dataset.finalize()
    (root / SEGMENTS_FILE).write_text(json.dumps(plans, indent=1), encoding="utf-8")
    return dataset


def load_synthetic_segments(root: str | Path) -> list[dict]:
    """The segment plan of a synthetic dataset (``SEGMENTS_FILE``).

    One dict per episode: ``{"episode_index", "segment_len", "skills", "language"}``.
    """
    path = Path(root) / SEGMENTS_FILE
    if not path.exists():
        raise FileNotFoundError(f"{path}: not a dataset made by make_synthetic_play_dataset (no segment plan)")
    return json.loads(path.read_text(encoding="utf-8"))
