"""The project's one dataset schema (LeRobotDataset v3, 30 fps).

Written by the play collector (``lerobot-spil-collect``) and the CALVIN converter
(``lerobot-spil-convert-calvin``), read by both SPIL stages. One dataset holds two kinds of episodes:

- *play episodes*: long continuous streams whose every frame carries ``task = NO_INSTRUCTION``;
- *language episodes*: each language-annotated window copied as its own short episode whose frames carry
  the instruction as ``task``, so a language window never leaves its annotation. Under ``lerobot-train`` SPIL
  draws a fixed number of windows of each kind per batch (Algorithm 2, ``sampler.py``); a uniform draw over
  window starts would give far fewer language windows (~31% on CALVIN D).

Which source frames a language episode copies, and its task id, are recorded one JSON line per episode in
``meta/spil_language_episodes.jsonl`` (see :class:`LanguageEpisodeRecord`); where each play episode comes
from (and in which scene it was recorded) in ``meta/spil_play_episodes.jsonl`` (see :class:`PlayEpisodeRecord`).
Both files are written by :class:`lerobot_spil.datasets.writer.SpilDatasetWriter`.
"""

import json
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from lerobot_spil.envs.calvin.sim import FPS  # noqa: F401  (datasets are recorded at the sim's control rate)

STATIC_IMAGE = "observation.images.static"
GRIPPER_IMAGE = "observation.images.gripper"
STATE = "observation.state"  # CALVIN robot_obs (15)
ENV_STATE = "observation.environment_state"  # CALVIN scene_obs (24)
ACTION = "action"  # CALVIN rel_actions (7): world-frame deltas in [-1, 1], gripper ±1
ABS_ACTION = "action.absolute"  # CALVIN actions (7): TCP position, TCP euler xyz, gripper ±1 (world frame)

STATIC_SHAPE = (200, 200, 3)
GRIPPER_SHAPE = (84, 84, 3)
ROBOT_OBS_DIM = 15
SCENE_OBS_DIM = 24
ACTION_DIM = 7

# The task value of every play frame: "no instruction". Policies treat a frame whose task equals this
# sentinel as unannotated play (visual goal); any other task string is a language instruction.
NO_INSTRUCTION = "<play: no instruction>"

LANGUAGE_RECORDS_FILE = "meta/spil_language_episodes.jsonl"
PLAY_RECORDS_FILE = "meta/spil_play_episodes.jsonl"

ROBOT_OBS_NAMES = [
    "tcp_x", "tcp_y", "tcp_z", "tcp_ex", "tcp_ey", "tcp_ez", "gripper_width",
    "joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6", "joint_7", "gripper_action",
]  # fmt: skip
SCENE_OBS_NAMES = [
    "slider",
    "drawer",
    "button",
    "switch",
    "lightbulb",
    "green_led",
    *[f"{block}_{k}" for block in ("block_0", "block_1", "block_2") for k in ("x", "y", "z", "ex", "ey", "ez")],
]
ACTION_NAMES = ["x", "y", "z", "ex", "ey", "ez", "gripper"]


CAMERA_KEYS = (STATIC_IMAGE, GRIPPER_IMAGE)


def dataset_features(
    use_videos: bool = True, static_shape=STATIC_SHAPE, gripper_shape=GRIPPER_SHAPE, cameras: bool = True
) -> dict:
    """LeRobot feature spec of the schema. ``use_videos=False`` stores the cameras as PNG in parquet;
    ``cameras=False`` leaves them out (CALVIN's state-observation setting: robot_obs + scene_obs only)."""
    image_dtype = "video" if use_videos else "image"
    camera_names = ["height", "width", "channels"]
    images = {
        STATIC_IMAGE: {"dtype": image_dtype, "shape": tuple(static_shape), "names": camera_names},
        GRIPPER_IMAGE: {"dtype": image_dtype, "shape": tuple(gripper_shape), "names": camera_names},
    }
    return {
        **(images if cameras else {}),
        STATE: {"dtype": "float32", "shape": (ROBOT_OBS_DIM,), "names": ROBOT_OBS_NAMES},
        ENV_STATE: {"dtype": "float32", "shape": (SCENE_OBS_DIM,), "names": SCENE_OBS_NAMES},
        ACTION: {"dtype": "float32", "shape": (ACTION_DIM,), "names": ACTION_NAMES},
        ABS_ACTION: {"dtype": "float32", "shape": (ACTION_DIM,), "names": ACTION_NAMES},
    }


def make_frame(
    rgb_static: np.ndarray | None,
    rgb_gripper: np.ndarray | None,
    robot_obs: np.ndarray,
    scene_obs: np.ndarray,
    rel_action: np.ndarray,
    abs_action: np.ndarray,
    task: str,
) -> dict:
    """One frame for ``LeRobotDataset.add_frame`` in the schema's keys and dtypes; ``None`` images (both) make a
    frame of a dataset without cameras."""
    if (rgb_static is None) != (rgb_gripper is None):
        raise ValueError("make_frame: give both camera images or neither (a dataset without cameras)")
    frame = {}
    if rgb_static is not None:
        frame[STATIC_IMAGE] = np.asarray(rgb_static, dtype=np.uint8)
        frame[GRIPPER_IMAGE] = np.asarray(rgb_gripper, dtype=np.uint8)
    frame.update(
        {
            STATE: np.asarray(robot_obs, dtype=np.float32),
            ENV_STATE: np.asarray(scene_obs, dtype=np.float32),
            ACTION: np.asarray(rel_action, dtype=np.float32),
            ABS_ACTION: np.asarray(abs_action, dtype=np.float32),
            "task": task,
        }
    )
    return frame


def is_language_task(task: str) -> bool:
    """True when a frame's task is an instruction, False for unannotated play."""
    return task != NO_INSTRUCTION


@dataclass
class LanguageEpisodeRecord:
    """Provenance of one language episode: which source frames it copies and which CALVIN task it shows."""

    episode_index: int  # index of the language episode in this dataset
    task_id: str  # CALVIN task name, e.g. "open_drawer"
    instruction: str  # the sentence stored as the episode's task
    source: str  # where the frames come from, e.g. "play_episode:3" (collector) or "calvin:training" (converter)
    source_start: int  # first copied source frame (play-episode frame index, or CALVIN frame id)
    source_end: int  # last copied source frame, inclusive
    scene: str | None = None  # scene the frames were recorded in ("A".."D"), None when unknown
    annotation_index: int | None = None  # index of the entry in CALVIN's auto_lang_ann (converter only)


@dataclass
class PlayEpisodeRecord:
    """Provenance of one play episode: the source stream it copies and the scene it was recorded in."""

    episode_index: int  # index of the play episode in this dataset
    source: str  # e.g. "calvin:training" (converter) or "mujoco:D:seed=3" (collector)
    source_start: int  # first source frame (CALVIN frame id, or collector step)
    source_end: int  # last source frame, inclusive
    scene: str | None = None  # "A".."D", None when unknown
    # collector: how often the scripted play started each task in this episode (the play's running task balance,
    # restored by --resume); None for converted data
    tasks_started: dict[str, int] | None = None

    @property
    def num_frames(self) -> int:
        return self.source_end - self.source_start + 1


def _append_record(path: Path, record) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(asdict(record)) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _load_records(path: Path, cls, num_episodes: int | None) -> list:
    if not path.exists():
        return []
    lines = path.read_text(encoding="utf-8").splitlines()
    records = []
    for line_no, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = cls(**json.loads(line))
        except (json.JSONDecodeError, TypeError) as e:
            # A line cut by an interruption is the only expected damage; anything else is reported.
            if line_no == len(lines):
                continue
            raise ValueError(f"{path}: line {line_no} is not a {cls.__name__}: {e}") from e
        if num_episodes is None or record.episode_index < num_episodes:
            records.append(record)
    return records


def _truncate_records(path: Path, cls, num_episodes: int) -> None:
    if not path.exists():
        return
    records = _load_records(path, cls, num_episodes)
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(asdict(r)) + "\n" for r in records), encoding="utf-8")
    os.replace(tmp, path)


def language_records_path(root: str | Path) -> Path:
    return Path(root) / LANGUAGE_RECORDS_FILE


def append_language_record(root: str | Path, record: LanguageEpisodeRecord) -> None:
    """Append one record durably (flushed and fsynced), after its episode was saved."""
    _append_record(language_records_path(root), record)


def load_language_records(root: str | Path, num_episodes: int | None = None) -> list[LanguageEpisodeRecord]:
    """Records of a dataset; with ``num_episodes``, records of episodes that were never saved are dropped."""
    return _load_records(language_records_path(root), LanguageEpisodeRecord, num_episodes)


def truncate_language_records(root: str | Path, num_episodes: int) -> None:
    """Keep only records of saved episodes (used on --resume after an interruption)."""
    _truncate_records(language_records_path(root), LanguageEpisodeRecord, num_episodes)


def count_demonstrations(records: list[LanguageEpisodeRecord]) -> dict[str, int]:
    """Distinct demonstrations per task behind a dataset's language episodes.

    Annotation labels window starts, so one task done once in the play is often labelled several times, by
    windows a few frames apart. Windows of one task from one source whose frame ranges overlap count as one
    demonstration: this, not the number of language episodes, is how many different ways of doing a task the
    policy sees.
    """
    spans: dict[tuple[str, str], list[tuple[int, int]]] = {}
    for r in records:
        spans.setdefault((r.task_id, r.source), []).append((r.source_start, r.source_end))
    counts: dict[str, int] = {}
    for (task, _), windows in spans.items():
        end = None
        for start, stop in sorted(windows):
            if end is None or start > end:
                counts[task] = counts.get(task, 0) + 1
                end = stop
            else:
                end = max(end, stop)
    return dict(sorted(counts.items()))


def play_records_path(root: str | Path) -> Path:
    return Path(root) / PLAY_RECORDS_FILE


def append_play_record(root: str | Path, record: PlayEpisodeRecord) -> None:
    """Append one play-episode record durably, after its episode was saved."""
    _append_record(play_records_path(root), record)


def load_play_records(root: str | Path, num_episodes: int | None = None) -> list[PlayEpisodeRecord]:
    """Play-episode records; with ``num_episodes``, records of episodes never saved are dropped."""
    return _load_records(play_records_path(root), PlayEpisodeRecord, num_episodes)


def truncate_play_records(root: str | Path, num_episodes: int) -> None:
    """Keep only play records of saved episodes."""
    _truncate_records(play_records_path(root), PlayEpisodeRecord, num_episodes)


def load_episode_records(root: str | Path) -> dict[int, PlayEpisodeRecord | LanguageEpisodeRecord]:
    """Every record of a dataset (play and language), by episode index."""
    records: dict[int, PlayEpisodeRecord | LanguageEpisodeRecord] = {
        r.episode_index: r for r in load_play_records(root)
    }
    records.update({r.episode_index: r for r in load_language_records(root)})
    return records


def check_resumed_records(
    root: str | Path,
    expected: Callable[[int, PlayEpisodeRecord | LanguageEpisodeRecord | None], str | None],
    num_episodes: int | None = None,
    hint: str = "resume with the options of the first run, or use another --root",
) -> None:
    """Refuse to continue a dataset that another run, with other options or another command, wrote.

    Both writing commands regenerate episode ``i`` from their inputs and options alone, so a resumed run must
    find in ``root`` exactly the episodes it would have written itself. ``expected(i, record)`` returns None
    when the stored record of episode ``i`` (None if there is none) is what this run writes as episode ``i``,
    else a description of what this run would write there. The first ``num_episodes`` episodes are compared
    (default: every episode that has a record).
    """
    records = load_episode_records(root)
    if num_episodes is None:
        num_episodes = max(records, default=-1) + 1
    for index in range(num_episodes):
        record = records.get(index)
        want = expected(index, record)
        if want is not None:
            raise ValueError(
                f"{root}: cannot resume: episode {index} is {record}, but this run's episode {index} would be "
                f"{want}; {hint}"
            )
