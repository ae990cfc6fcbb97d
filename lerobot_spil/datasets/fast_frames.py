"""Fast window reads for this project's datasets without videos: CALVIN's state setting, and cameras stored as PNG.

LeRobot 0.6.1 reads every training item through ``datasets``' custom-transform formatting: one window of 32
frames of ``observation.state``, ``observation.environment_state`` and ``action`` costs 30–100 ms on this CPU
(measured: ``hf_dataset["action"][indices]`` 37 ms for 32 rows, the Arrow ``take`` of the same rows 0.7 ms), so
data loading, not the update, bounds a state-setting training step by 10× and more. With PNG cameras every frame
of a window is also decoded again each time it is read: the single-task sanity check (16-frame windows of 64 and
48 px images) spent 1.1–1.6 s a step loading and 0.4 s updating.

:func:`install` wraps ``DatasetReader.get_item`` once, at plugin import. For a dataset written by this project's
collector or converter (it holds ``meta/spil_play_episodes.jsonl``) without video features, whose decoded images
fit in ``MAX_DECODED_IMAGE_BYTES``, the item is built from NumPy copies of its columns made once per process (a
100k-frame state dataset: ~25 MB; PNG cameras decoded once to uint8), with exactly LeRobot's semantics: the same
keys, dtypes and values (images as float32 C×H×W in [0, 1], as ``ToTensor``), windows clamped to the episode with
``*_is_pad`` flags, and the ``task`` string. Every other dataset (videos, depth, image transforms, an episode
subset, another schema, images too large to hold) goes through LeRobot's own ``get_item`` unchanged.
``tests/test_fast_frames.py`` compares both paths item by item.
"""

from __future__ import annotations

import functools
import logging

import numpy as np
import torch
from lerobot.datasets.dataset_reader import DatasetReader

from lerobot_spil.datasets.schema import PLAY_RECORDS_FILE

logger = logging.getLogger(__name__)

_CACHE_ATTR = "_spil_fast_frames"
MAX_DECODED_IMAGE_BYTES = 4 << 30  # decoded uint8 frames held in memory at most (larger: LeRobot's own reads)


def _image_keys(meta) -> list[str]:
    return [k for k, ft in meta.features.items() if ft["dtype"] == "image"]


def _to_chw_float(frames: np.ndarray) -> torch.Tensor:
    """uint8 (..., H, W, C) -> float32 (..., C, H, W) in [0, 1], the values ``transforms.ToTensor`` gives."""
    t = torch.from_numpy(frames)
    return t.permute(*range(t.ndim - 3), -1, -3, -2).contiguous().to(torch.float32).div(255)


class _Columns:
    """NumPy copies of a reader's columns and its episode bounds, tied to the ``hf_dataset`` they came from."""

    def __init__(self, reader: DatasetReader):
        hf = reader.hf_dataset
        self.source = hf
        self.image_keys = set(_image_keys(reader._meta))
        # One batched Arrow -> NumPy conversion of every row (iterating a column would format row by row); PNG
        # frames are decoded here once, to uint8 H×W×C
        self.columns = {name: np.asarray(col) for name, col in hf.with_format("numpy")[:].items()}
        for key in self.image_keys:
            frames = self.columns[key]
            frames = np.stack(list(frames)) if frames.dtype == object else frames
            self.columns[key] = np.ascontiguousarray(frames, dtype=np.uint8)
        episodes = reader._meta.episodes
        self.ep_from = np.asarray(episodes["dataset_from_index"], dtype=np.int64)
        self.ep_to = np.asarray(episodes["dataset_to_index"], dtype=np.int64)
        self.tasks = list(reader._meta.tasks.index)
        index = self.columns["index"]
        # Absolute frame index == row: true for a whole dataset (no episode subset), checked, not assumed.
        self.usable = bool(len(index) and index[0] == 0 and np.array_equal(index, np.arange(len(index))))

    def item(self, reader: DatasetReader, idx: int) -> dict:
        row = {name: self._tensor(name, col[idx]) for name, col in self.columns.items()}
        if reader.delta_indices is not None:
            ep = int(row["episode_index"])
            start, end, abs_idx = int(self.ep_from[ep]), int(self.ep_to[ep]), int(row["index"])
            for key, deltas in reader.delta_indices.items():
                wanted = abs_idx + np.asarray(deltas, dtype=np.int64)
                rows = np.clip(wanted, start, end - 1)
                row[key] = self._tensor(key, self.columns[key][rows])
                row[f"{key}_is_pad"] = torch.from_numpy((wanted < start) | (wanted >= end))
        row["task"] = self.tasks[int(row["task_index"])]
        return row

    def _tensor(self, key: str, values: np.ndarray) -> torch.Tensor:
        return _to_chw_float(values) if key in self.image_keys else torch.from_numpy(np.array(values))


def _qualifies(reader: DatasetReader) -> bool:
    meta = reader._meta
    return (
        reader.hf_dataset is not None
        and reader._absolute_to_relative_idx is None
        and not meta.video_keys
        and not meta.depth_keys
        and reader._image_transforms is None
        and (meta.root / PLAY_RECORDS_FILE).is_file()
        and _decoded_image_bytes(meta) <= MAX_DECODED_IMAGE_BYTES
    )


def _decoded_image_bytes(meta) -> int:
    return meta.total_frames * sum(int(np.prod(meta.features[k]["shape"])) for k in _image_keys(meta))


def _columns(reader: DatasetReader) -> _Columns | None:
    cached = reader.__dict__.get(_CACHE_ATTR)
    if cached is not None and cached.source is reader.hf_dataset:
        return cached if cached.usable else None
    if not _qualifies(reader):
        return None
    cached = _Columns(reader)
    setattr(reader, _CACHE_ATTR, cached)
    if cached.usable:
        logger.info("lerobot_spil: fast in-memory frame reads for %s (%d frames)", reader.root, len(cached.source))
    return cached if cached.usable else None


def install() -> None:
    """Route ``DatasetReader.get_item`` of qualifying datasets through the in-memory path (idempotent)."""
    original = DatasetReader.get_item
    if getattr(original, "_spil_fast_frames", False):
        return

    @functools.wraps(original)
    def get_item(self: DatasetReader, idx):
        columns = _columns(self)
        if columns is None:
            return original(self, idx)
        return columns.item(self, int(idx))

    get_item._spil_fast_frames = True
    get_item._lerobot_get_item = original
    DatasetReader.get_item = get_item
