"""Builds a small raw CALVIN split on disk, in CALVIN's exact format (keys, dtypes, shapes, index files).

Every value of frame ``i`` is a function of ``i`` (:func:`expected_frame`), so a converted dataset can be
checked frame by frame against it.
"""

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

# Three segments whose ids do not start at 0 (gaps between them, like CALVIN's recording sessions).
SEGMENTS = ((358482, 358509), (358530, 358545), (361000, 361019))
# (start, end, task id, sentence); entries 0 and 1 overlap, entry 2 lies in the last segment.
ANNOTATIONS = (
    (358486, 358497, "open_drawer", "pull the handle to open the drawer"),
    (358490, 358505, "push_red_block_left", "push the red block to the left"),
    (361004, 361013, "turn_on_led", "toggle the button to turn on the green light"),
    (358532, 358540, "open_drawer", "open the cabinet drawer"),
)
SCENE_INFO = {"calvin_scene_D": [0, 611098]}


@dataclass
class RawSplit:
    path: Path
    segments: tuple = SEGMENTS
    annotations: tuple = ANNOTATIONS
    frame_ids: list[int] = field(default_factory=list)


def expected_frame(i: int) -> dict[str, np.ndarray]:
    """The arrays stored for frame ``i``: smooth images (video-friendly) that change from frame to frame."""
    yy, xx = np.mgrid[0:200, 0:200]
    phase = (i % 997) * 0.15
    static = np.stack([
        128 + 90 * np.sin(xx / 23.0 + phase + c) * np.cos(yy / 31.0 - phase / 2) for c in range(3)
    ], axis=-1)  # fmt: skip
    gy, gx = np.mgrid[0:84, 0:84]
    gripper = np.stack([128 + 100 * np.cos(gx / 11.0 - phase + 2 * c) * np.sin(gy / 17.0) for c in range(3)], -1)
    t = np.float64(i - 358000)
    rel_actions, actions = np.sin(t / 5.0 + np.arange(7)), 0.01 * t + np.arange(7) / 3.0
    rel_actions[6] = actions[6] = 1.0 if rel_actions[6] > 0 else -1.0  # CALVIN's gripper actions are ±1
    return {
        "rgb_static": static.round().astype(np.uint8),
        "rgb_gripper": gripper.round().astype(np.uint8),
        "robot_obs": 0.001 * t + np.arange(15) / 7.0,
        "scene_obs": -0.002 * t + np.arange(24) / 11.0,
        "rel_actions": rel_actions,
        "actions": actions,
    }


def write_frame(path: Path, i: int, extra_keys: bool = True, **overrides) -> None:
    """Write ``episode_XXXXXXX.npz`` like CALVIN (compressed, float64 vectors, depth/tactile keys too)."""
    data = expected_frame(i)
    if extra_keys:
        data.update(
            rgb_tactile=np.zeros((160, 120, 6), np.uint8),
            depth_static=np.full((200, 200), 1.5, np.float32),
            depth_gripper=np.full((84, 84), 0.2, np.float32),
            depth_tactile=np.zeros((160, 120, 2), np.float32),
        )
    data.update(overrides)
    data = {k: v for k, v in data.items() if v is not None}
    np.savez_compressed(path, **data)


def make_calvin_split(
    root: Path,
    segments=SEGMENTS,
    annotations=ANNOTATIONS,
    scene_info: dict | None = SCENE_INFO,
    lang_folder: str = "lang_annotations",
    extra_keys: bool = True,
) -> RawSplit:
    """A CALVIN split folder ``root`` (e.g. ``tmp/task_D_D/training``) with frames, index files and annotations."""
    root.mkdir(parents=True, exist_ok=True)
    frame_ids = [i for s, e in segments for i in range(s, e + 1)]
    for i in frame_ids:
        write_frame(root / f"episode_{i:07d}.npz", i, extra_keys)
    np.save(root / "ep_start_end_ids.npy", np.array(segments, dtype=np.int64))
    np.save(root / "ep_lens.npy", np.array([e - s + 1 for s, e in segments], dtype=np.int64))
    if scene_info is not None:
        np.save(root / "scene_info.npy", scene_info, allow_pickle=True)
    lang = {
        "language": {
            "ann": [a[3] for a in annotations],
            "task": [a[2] for a in annotations],
            "emb": np.zeros((len(annotations), 1, 384), np.float32),
        },
        "info": {"indx": [(a[0], a[1]) for a in annotations], "episodes": []},
    }
    (root / lang_folder).mkdir(exist_ok=True)
    np.save(root / lang_folder / "auto_lang_ann.npy", lang, allow_pickle=True)
    target = "calvin_models.calvin_agent.utils.transforms.NormalizeVector"
    stats = {
        "robot_obs": [{"_target_": target, "mean": [0.0] * 15, "std": [1.0] * 15}],
        "scene_obs": [{"_target_": target, "mean": [0.0] * 24, "std": [1.0] * 24}],
        "act_min_bound": [-1.0] * 7,
        "act_max_bound": [1.0] * 7,
    }
    (root / "statistics.yaml").write_text(yaml.safe_dump(stats), encoding="utf-8")
    return RawSplit(root, tuple(segments), tuple(annotations), frame_ids)
