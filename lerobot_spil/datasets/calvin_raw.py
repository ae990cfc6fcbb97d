"""Reading and checking a raw CALVIN split folder (``training/`` or ``validation/`` of a CALVIN task dataset).

Layout (facts: ``mees/calvin`` ``dataset/README.md`` and HULC's ``DiskDataset``):

- ``episode_XXXXXXX.npz``: one file per frame at 30 Hz, 7-digit frame id (ids do not start at 0); keys
  ``rgb_static`` uint8 (200,200,3), ``rgb_gripper`` uint8 (84,84,3), ``robot_obs`` (15,), ``scene_obs`` (24,),
  ``rel_actions`` (7,), ``actions`` (7,) (float64 in CALVIN), plus depth/tactile keys this project ignores;
- ``ep_start_end_ids.npy``: (N, 2) first and last frame id (inclusive) of each recorded segment;
- ``scene_info.npy`` (training only): ``{"calvin_scene_D": [first, last], ...}``;
- ``<lang folder>/auto_lang_ann.npy``: dict with ``language.ann`` (sentences), ``language.task`` (task ids)
  and ``info.indx`` ((start, end) frame ids, inclusive) of each annotation;
- ``statistics.yaml``: normalisation statistics of the observations.

Every check raises :class:`CalvinFormatError` naming the file or entry and what was expected.
"""

import itertools
import pickle
import re
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

FRAME_DIGITS = 7
DEFAULT_LANG_FOLDER = "lang_annotations"
LANG_FILE = "auto_lang_ann.npy"

# key -> (shape, dtype kind): "u1" = uint8 exactly, "f" = any floating dtype (CALVIN stores float64).
FRAME_KEYS: dict[str, tuple[tuple[int, ...], str]] = {
    "rgb_static": ((200, 200, 3), "u1"),
    "rgb_gripper": ((84, 84, 3), "u1"),
    "robot_obs": ((15,), "f"),
    "scene_obs": ((24,), "f"),
    "rel_actions": ((7,), "f"),
    "actions": ((7,), "f"),
}


class CalvinFormatError(ValueError):
    """A raw CALVIN file or entry is missing, unreadable, or not in the expected format."""


@dataclass(frozen=True)
class Segment:
    """A contiguous recorded stretch (one row of ``ep_start_end_ids.npy``), ids inclusive."""

    index: int
    start: int
    end: int

    @property
    def num_frames(self) -> int:
        return self.end - self.start + 1


@dataclass(frozen=True)
class Annotation:
    """One entry of ``auto_lang_ann.npy``: a sentence and task id over frames ``start..end`` (inclusive)."""

    index: int
    instruction: str
    task_id: str
    start: int
    end: int
    segment: int  # index of the segment that holds it

    @property
    def num_frames(self) -> int:
        return self.end - self.start + 1


def frame_filename(frame_id: int) -> str:
    return f"episode_{frame_id:0{FRAME_DIGITS}d}.npz"


def scene_letter(scene_key: str) -> str:
    """``"calvin_scene_D"`` → ``"D"``; other names are kept as they are."""
    match = re.fullmatch(r"calvin_scene_([A-Z])", scene_key)
    return match.group(1) if match else scene_key


def check_frame(name: str, data: dict) -> dict[str, np.ndarray]:
    """Check the keys, shapes, dtypes and finiteness of one frame's arrays; returns the six used keys."""
    out = {}
    for key, (shape, kind) in FRAME_KEYS.items():
        if key not in data:
            raise CalvinFormatError(f"{name}: key {key!r} is missing (has {sorted(data)}), expected shape {shape}")
        value = np.asarray(data[key])
        if value.shape != shape:
            raise CalvinFormatError(f"{name}: key {key!r} has shape {value.shape}, expected {shape}")
        if kind == "u1" and value.dtype != np.uint8:
            raise CalvinFormatError(f"{name}: key {key!r} has dtype {value.dtype}, expected uint8")
        if kind == "f":
            if not np.issubdtype(value.dtype, np.floating):
                raise CalvinFormatError(f"{name}: key {key!r} has dtype {value.dtype}, expected a float dtype")
            if not np.all(np.isfinite(value)):
                raise CalvinFormatError(f"{name}: key {key!r} holds non-finite values {value.tolist()}")
        out[key] = value
    return out


def check_actions(name: str, frame_id: int, data: dict[str, np.ndarray], clip: bool = False) -> bool:
    """The schema's action ranges: ``rel_actions[:6]`` in [-1, 1], the gripper of ``rel_actions`` and ``actions`` ±1.

    A value outside them would be stored as it is and skew the dataset's normalisation statistics, so it is a
    :class:`CalvinFormatError` naming the file, the frame and the value; with ``clip``, ``rel_actions[:6]`` are
    clipped to [-1, 1] and each gripper value becomes +1 (open) when > 0, else -1, in ``data``. Returns whether a
    value was clipped. Expects the finite arrays of :func:`check_frame`.
    """
    rel, grippers = data["rel_actions"], (("rel_actions", data["rel_actions"]), ("actions", data["actions"]))
    outside = np.flatnonzero(np.abs(rel[:6]) > 1.0)
    bad_gripper = [(key, value[6]) for key, value in grippers if value[6] not in (-1.0, 1.0)]
    if not clip:
        if len(outside):
            i = int(outside[0])
            raise CalvinFormatError(
                f"{name} (frame {frame_id}): rel_actions[{i}] is {float(rel[i])}, expected a value in [-1, 1]; pass "
                "--clip-actions to clip such values"
            )
        if bad_gripper:
            key, value = bad_gripper[0]
            raise CalvinFormatError(
                f"{name} (frame {frame_id}): {key}[6] (gripper) is {float(value)}, expected -1 (close) or 1 (open); "
                "pass --clip-actions to take its sign"
            )
        return False
    np.clip(rel[:6], -1.0, 1.0, out=rel[:6])
    for _, value in grippers:
        value[6] = 1.0 if value[6] > 0 else -1.0
    return bool(len(outside) or bad_gripper)


def load_frame(path: Path) -> dict[str, np.ndarray]:
    """Read and check one ``episode_XXXXXXX.npz`` (only the six used keys are decompressed)."""
    if not path.is_file():
        raise CalvinFormatError(
            f"{path.name}: file is missing in {path.parent} (a frame id listed in ep_start_end_ids.npy)"
        )
    try:
        with np.load(path, allow_pickle=False) as npz:
            names = sorted(npz.files)
            data = {key: npz[key] for key in FRAME_KEYS if key in names}
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError) as e:
        raise CalvinFormatError(f"{path.name}: cannot be read as npz (truncated or corrupt file: {e})") from e
    for key, (shape, _) in FRAME_KEYS.items():
        if key not in data:
            raise CalvinFormatError(f"{path.name}: key {key!r} is missing (has {names}), expected shape {shape}")
    return check_frame(path.name, data)


class CalvinSplit:
    """Index files of one CALVIN split folder, checked on opening; frames are read with :meth:`load_frame`.

    Args:
        raw_dir: the split folder (``…/task_D_D/training``).
        lang_folder: folder (inside ``raw_dir``, or a path) holding ``auto_lang_ann.npy``; None = no language.
    """

    def __init__(self, raw_dir: str | Path, lang_folder: str | Path | None = DEFAULT_LANG_FOLDER):
        self.raw_dir = Path(raw_dir)
        if not self.raw_dir.is_dir():
            raise CalvinFormatError(f"{self.raw_dir}: not a folder (expected a CALVIN split such as task_D_D/training)")
        self.segments = self._load_segments()
        self.scenes = self._load_scenes()
        self.statistics_path = self._check_statistics()
        self.lang_path: Path | None = None
        self.annotations: list[Annotation] = []
        if lang_folder is not None:
            folder = Path(lang_folder)
            folder = folder if folder.is_absolute() else self.raw_dir / folder
            self.lang_path = folder / LANG_FILE
            self.annotations = self._load_annotations(self.lang_path)

    @property
    def name(self) -> str:
        """``"task_D_D/training"``-style name of the split (parent folder / split folder)."""
        return f"{self.raw_dir.resolve().parent.name}/{self.raw_dir.resolve().name}"

    def frame_path(self, frame_id: int) -> Path:
        return self.raw_dir / frame_filename(frame_id)

    def load_frame(self, frame_id: int) -> dict[str, np.ndarray]:
        return load_frame(self.frame_path(frame_id))

    def scene_of(self, frame_id: int) -> str | None:
        """Scene letter of a frame from ``scene_info.npy`` (None when the split has no scene_info)."""
        if self.scenes is None:
            return None
        for scene, (first, last) in self.scenes.items():
            if first <= frame_id <= last:
                return scene
        raise CalvinFormatError(
            f"scene_info.npy: frame {frame_id} lies in no scene range {self.scenes} (expected every segment covered)"
        )

    def play_pieces(self, max_frames: int | None = None) -> list[tuple[int, int, str | None]]:
        """(start, end, scene) of each play episode: segments cut at scene boundaries (and every ``max_frames``)."""
        pieces = []
        for seg in self.segments:
            start = seg.start
            while start <= seg.end:
                scene = self.scene_of(start)
                end = seg.end
                if self.scenes is not None:
                    end = min(end, self.scenes[scene][1])
                if max_frames is not None:
                    end = min(end, start + max_frames - 1)
                pieces.append((start, end, scene))
                start = end + 1
        return pieces

    # ── index files ───────────────────────────────────────────────────────────────────────────

    def _load_npy(self, name: str, pickled: bool):
        path = self.raw_dir / name
        if not path.is_file():
            raise CalvinFormatError(f"{path}: file is missing")
        try:
            value = np.load(path, allow_pickle=pickled)
        except (ValueError, OSError, EOFError, pickle.UnpicklingError) as e:
            raise CalvinFormatError(f"{path}: cannot be read ({e})") from e
        return value

    def _load_segments(self) -> list[Segment]:
        ids = self._load_npy("ep_start_end_ids.npy", pickled=False)
        if ids.ndim != 2 or ids.shape[1] != 2 or len(ids) == 0 or not np.issubdtype(ids.dtype, np.integer):
            raise CalvinFormatError(
                f"ep_start_end_ids.npy: shape {ids.shape} dtype {ids.dtype}, expected (N>=1, 2) integer frame ids"
            )
        segments = [Segment(i, int(s), int(e)) for i, (s, e) in enumerate(ids)]
        for seg in segments:
            if seg.start > seg.end or seg.start < 0:
                raise CalvinFormatError(
                    f"ep_start_end_ids.npy: row {seg.index} is [{seg.start}, {seg.end}], expected 0 <= start <= end"
                )
        ordered = sorted(segments, key=lambda s: s.start)
        for a, b in itertools.pairwise(ordered):
            if b.start <= a.end:
                raise CalvinFormatError(
                    f"ep_start_end_ids.npy: rows {a.index} [{a.start}, {a.end}] and {b.index} "
                    f"[{b.start}, {b.end}] overlap"
                )
        return segments

    def _load_scenes(self) -> dict[str, tuple[int, int]] | None:
        if not (self.raw_dir / "scene_info.npy").exists():
            return None  # validation splits have none
        raw = self._load_npy("scene_info.npy", pickled=True)
        raw = raw.item() if raw.dtype == object and raw.shape == () else raw
        if not isinstance(raw, dict) or not raw:
            raise CalvinFormatError(
                f"scene_info.npy: holds {type(raw).__name__}, expected a dict scene -> [first, last]"
            )
        scenes = {}
        for key, rng in raw.items():
            rng = np.asarray(rng)
            if rng.shape != (2,) or not np.issubdtype(rng.dtype, np.integer) or rng[0] > rng[1]:
                raise CalvinFormatError(
                    f"scene_info.npy: entry {key!r} is {rng.tolist()}, expected [first, last] frame ids"
                )
            scenes[scene_letter(str(key))] = (int(rng[0]), int(rng[1]))
        return scenes

    def _check_statistics(self) -> Path:
        path = self.raw_dir / "statistics.yaml"
        if not path.is_file():
            raise CalvinFormatError(f"{path}: file is missing (CALVIN's normalisation statistics)")
        try:
            stats = yaml.safe_load(path.read_text(encoding="utf-8"))
        except yaml.YAMLError as e:
            raise CalvinFormatError(f"{path}: not valid YAML ({e})") from e
        if not isinstance(stats, dict) or "robot_obs" not in stats:
            raise CalvinFormatError(f"{path}: expected a mapping with a 'robot_obs' entry, got {type(stats).__name__}")
        return path

    def _load_annotations(self, path: Path) -> list[Annotation]:
        name = f"{path.parent.name}/{path.name}"
        if not path.is_file():
            raise CalvinFormatError(f"{path}: file is missing (pass --lang-folder, or --no-language for play only)")
        try:
            raw = np.load(path, allow_pickle=True).item()
            anns, tasks, indx = raw["language"]["ann"], raw["language"]["task"], raw["info"]["indx"]
        except (ValueError, OSError, EOFError, KeyError, TypeError, AttributeError, pickle.UnpicklingError) as e:
            raise CalvinFormatError(
                f"{name}: expected a dict with language.ann, language.task and info.indx ({type(e).__name__}: {e})"
            ) from e
        if not (len(anns) == len(tasks) == len(indx)):
            raise CalvinFormatError(
                f"{name}: language.ann has {len(anns)} entries, language.task {len(tasks)}, info.indx {len(indx)}; "
                "expected equal lengths"
            )
        annotations = []
        for i, (sentence, task, rng) in enumerate(zip(anns, tasks, indx, strict=True)):
            if not isinstance(sentence, str) or not sentence.strip() or not isinstance(task, str):
                raise CalvinFormatError(
                    f"{name}: entry {i} has sentence {sentence!r} and task {task!r}, expected strings"
                )
            rng = np.asarray(rng)
            if rng.shape != (2,) or not np.issubdtype(rng.dtype, np.integer):
                raise CalvinFormatError(
                    f"{name}: entry {i} ({task}) has info.indx {rng.tolist()}, expected (start, end)"
                )
            start, end = int(rng[0]), int(rng[1])
            seg = next((s for s in self.segments if s.start <= start and end <= s.end), None)
            if start > end or seg is None:
                raise CalvinFormatError(
                    f"{name}: entry {i} ({task}, {sentence!r}) covers frames {start}..{end}, outside the segments of "
                    f"ep_start_end_ids.npy {[(s.start, s.end) for s in self.segments]}"
                )
            if self.scenes is not None and self.scene_of(start) != self.scene_of(end):
                raise CalvinFormatError(f"{name}: entry {i} ({task}) frames {start}..{end} span two scenes")
            annotations.append(Annotation(i, sentence, task, start, end, seg.index))
        return annotations
