"""The one writer of datasets in the project schema, shared by the play collector and the CALVIN converter.

:class:`SpilDatasetWriter` wraps :class:`lerobot.datasets.lerobot_dataset.LeRobotDataset` (``create`` /
``resume`` / ``add_frame`` / ``save_episode`` / ``finalize`` / ``push_to_hub``) and adds what both commands
need and LeRobot leaves to the caller:

- the schema (features of :func:`schema.dataset_features`, ``task`` of every frame set from the episode
  kind: :data:`schema.NO_INSTRUCTION` for play, the instruction for language episodes);
- one provenance record per episode (:class:`schema.PlayEpisodeRecord`,
  :class:`schema.LanguageEpisodeRecord`), appended right after the episode is saved;
- survival of interruptions, see below;

Why checkpoints: LeRobot v3 keeps one ``pyarrow.ParquetWriter`` open per data file and per
``meta/episodes`` file (and appends episodes to the open MP4 of each camera); a parquet file gets its
footer only in ``finalize()``. A process that dies without ``finalize()`` therefore leaves footer-less
parquet files next to an ``info.json`` that already counts the lost episodes: the dataset no longer
loads. The writer therefore *checkpoints* every ``checkpoint_every`` episodes (or ``checkpoint_every_s``
seconds): it finalizes the dataset, which then loads as is, snapshots ``info.json``/``stats.json``/
``tasks.parquet`` and the list of committed files under ``meta/spil_checkpoint/<episodes>/``, and reopens
it with ``LeRobotDataset.resume`` (which always starts new data/episode/video files, so committed files
are never touched again).

Interruptions:

- SIGINT / SIGTERM (``handle_signals=True``, main thread only): the signal is deferred while an episode is
  being saved; otherwise :class:`DatasetWriteInterrupted` (a ``KeyboardInterrupt``) is raised in the
  caller's loop. Leaving the ``with`` block then drops the open episode (or, with ``on_interrupt="save"``,
  saves an open *play* episode as far as it got), finalizes, and checkpoints: the dataset loads and holds
  every finished episode. The command exits with ``128 + signum`` (see :attr:`DatasetWriteInterrupted.exit_code`).
- Any other exception inside the ``with`` block (e.g. a corrupt input file): the same, the open episode is
  dropped and everything saved before is kept.
- A hard kill (SIGKILL, power loss): on ``resume=True`` the writer rolls back to the last checkpoint
  (deletes files written after it, restores the metadata snapshot, drops records of unsaved episodes).

Episode groups (:meth:`SpilDatasetWriter.episode_group`): episodes that belong together, such as a play episode
and the language episodes copied from it. Automatic checkpoints then fall only between groups, and
``checkpoint_every`` counts groups. A run stopped inside a group (signal or error) keeps what it saved and
records where the unfinished group starts (:attr:`ResumeReport.open_group_start`), so that ``--resume`` can
finish that group before it writes new ones.

Usage (the collector's loop)::

    from lerobot_spil.datasets.hub_card import DatasetCardFacts, push_dataset_to_hub
    from lerobot_spil.datasets.schema import NO_INSTRUCTION, make_frame
    from lerobot_spil.datasets.writer import SpilDatasetWriter

    with SpilDatasetWriter("local/calvin_d", root="data/calvin_d", use_videos=True, resume=args.resume) as w:
        print(w.resume_report)                      # how far an earlier run got (zeros for a new dataset)
        w.start_play_episode(source="mujoco:D:seed=0", source_start=0, scene="D")
        for t in range(n_steps):
            w.add_frame(make_frame(rgb_static, rgb_gripper, robot_obs, scene_obs, rel_action, abs_action,
                                   task=NO_INSTRUCTION))   # or omit "task": the writer fills it in
        play_index = w.end_episode()
        # an annotated window of that play episode, copied as a language episode
        w.start_language_episode(task_id="open_drawer", instruction="pull the handle to open the drawer",
                                 source=f"play_episode:{play_index}", source_start=120, source_end=183, scene="D")
        for frame in frames[120:184]:
            w.add_frame(frame)                      # task is set to the instruction
        w.end_episode()                             # saves it and appends its LanguageEpisodeRecord
    # leaving the block finalizes; then, optionally:
    push_dataset_to_hub("user/calvin_d", "data/calvin_d", DatasetCardFacts(source="MuJoCo CALVIN scene D play"))
"""

import contextlib
import json
import logging
import os
import shutil
import signal
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from datasets import arrow_dataset
from datasets.features.features import require_storage_embed
from datasets.fingerprint import generate_random_fingerprint
from lerobot.configs.video import RGBEncoderConfig
from lerobot.datasets import dataset_writer as lerobot_dataset_writer
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_spil.datasets import schema
from lerobot_spil.datasets.schema import (
    FPS,
    GRIPPER_SHAPE,
    NO_INSTRUCTION,
    STATIC_SHAPE,
    LanguageEpisodeRecord,
    PlayEpisodeRecord,
)

logger = logging.getLogger(__name__)

CHECKPOINT_DIR = "meta/spil_checkpoint"  # one sub-folder per checkpoint, named by its episode count
CHECKPOINT_STATE = "state.json"
# Folders whose files LeRobot writes episode by episode (never modified once finalized and resumed).
COMMITTED_DIRS = ("data", "videos", "meta/episodes")
# Metadata files LeRobot rewrites after every episode: snapshotted at each checkpoint.
SNAPSHOT_FILES = ("meta/info.json", "meta/stats.json", "meta/tasks.parquet")
TEMP_IMAGES_DIR = "images"  # LeRobot's staging folder of the open episode's frames
PARALLEL_ENCODING_MIN_FRAMES = 300  # 10 s at 30 fps: below, encoding both cameras in-process is faster


@contextlib.contextmanager
def _lean_episode_tables() -> Iterator[None]:
    """Two costs of LeRobot's ``save_episode`` that buy nothing for the episode table it builds, left out.

    ``save_episode`` turns the episode into a temporary ``datasets.Dataset`` and (1) hashes all of it with dill
    for a fingerprint (used only to cache transforms of that throwaway table), then (2) maps
    ``embed_table_storage`` over it row by row (``embed_images``; ~7 ms a frame here), which leaves a table
    without image columns unchanged. For MP4 cameras (not in parquet) or no cameras that is most of what a
    frame or a short language episode costs. Here the fingerprint is random and ``embed_images`` is skipped
    when no column holds images; PNG-image datasets still embed their images. The rows written are the same.
    """
    original_embed = lerobot_dataset_writer.embed_images
    original_fingerprint = arrow_dataset.generate_fingerprint

    def embed_images(dataset):
        if not any(require_storage_embed(feature) for feature in dataset.features.values()):
            return dataset
        return original_embed(dataset)

    lerobot_dataset_writer.embed_images = embed_images
    arrow_dataset.generate_fingerprint = lambda dataset: generate_random_fingerprint()
    try:
        yield
    finally:
        lerobot_dataset_writer.embed_images = original_embed
        arrow_dataset.generate_fingerprint = original_fingerprint


def default_rgb_encoder() -> RGBEncoderConfig:
    """The cameras' video encoding (collector and converter): H.264 with full-resolution chroma (4:4:4) at CRF 10,
    LeRobot's GOP of 2 frames. Training frames then stay close to the raw renders evaluation feeds the policy
    (mean PSNR ~44 dB static, ~43 dB gripper). LeRobot's default (AV1, 4:2:0, CRF 30) gives ~33 and ~30 dB: 4:2:0
    halves the colour resolution, which caps both cameras near 33 dB at any quality. Measured, with the disk and
    speed cost, by benchmarks/bench_frame_fidelity.py."""
    return RGBEncoderConfig(vcodec="h264", pix_fmt="yuv444p", crf=10)


class DatasetWriteInterrupted(KeyboardInterrupt):
    """Raised in the writing loop when SIGINT or SIGTERM arrives (after the episode being saved, if any)."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(f"interrupted by {signal.Signals(signum).name}")

    @property
    def exit_code(self) -> int:
        """Shell convention for a process ended by a signal (130 for SIGINT, 143 for SIGTERM)."""
        return 128 + self.signum


@dataclass
class ResumeReport:
    """How far an earlier run got, as found when the writer opened the dataset."""

    num_episodes: int = 0  # episodes kept (all finished and finalized)
    num_frames: int = 0
    num_play_episodes: int = 0
    num_language_episodes: int = 0
    rolled_back_episodes: int = 0  # episodes written after the last checkpoint by a run that was killed hard
    dropped_records: int = 0  # records of episodes that were not kept
    # episode index where a group stopped part-way begins (its episodes from there on are kept); None: no group
    # was left unfinished
    open_group_start: int | None = None

    def __str__(self) -> str:
        text = (
            f"{self.num_episodes} episodes ({self.num_play_episodes} play, {self.num_language_episodes} "
            f"language), {self.num_frames} frames"
        )
        if self.rolled_back_episodes or self.dropped_records:
            text += (
                f"; rolled back {self.rolled_back_episodes} episodes of a killed run to the last checkpoint, "
                f"dropped {self.dropped_records} records"
            )
        if self.open_group_start is not None:
            text += f"; the episode group from episode {self.open_group_start} on is unfinished"
        return text


@dataclass
class _OpenEpisode:
    kind: Literal["play", "language"]
    task: str
    source: str
    source_start: int
    source_end: int | None = None  # language episodes: given; play: derived from the frame count
    task_id: str | None = None
    scene: str | None = None
    annotation_index: int | None = None
    tasks_started: dict[str, int] | None = None
    num_frames: int = 0


def _list_committed_files(root: Path) -> dict[str, int]:
    files = {}
    for sub in COMMITTED_DIRS:
        folder = root / sub
        if folder.is_dir():
            for path in sorted(folder.rglob("*")):
                if path.is_file():
                    files[path.relative_to(root).as_posix()] = path.stat().st_size
    return files


def _latest_checkpoint(root: Path) -> Path | None:
    folder = root / CHECKPOINT_DIR
    if not folder.is_dir():
        return None
    done = [p for p in folder.iterdir() if p.is_dir() and p.name.isdigit() and (p / CHECKPOINT_STATE).exists()]
    return max(done, key=lambda p: int(p.name)) if done else None


def _has_parquet_footer(path: Path) -> bool:
    """A parquet file ends with its footer and the magic bytes ``PAR1``, written when its writer is closed."""
    if path.stat().st_size < 12:  # header magic + footer length + footer magic
        return False
    with open(path, "rb") as f:
        f.seek(-4, os.SEEK_END)
        return f.read(4) == b"PAR1"


def interrupted_write(root: str | Path) -> str | None:
    """What to tell a user whose dataset was left by a run that stopped without finalizing it; None if it was.

    LeRobot writes the footer of a parquet file only when it finalizes the dataset (see the module doc), so a run
    killed hard (or one still writing) leaves files LeRobot cannot open ("Parquet magic bytes not found"). A
    dataset of this writer is repaired by ``--resume``, which rolls it back to its last checkpoint. Cheap: reads
    the last 4 bytes of each data and episode-metadata file.
    """
    root = Path(root)
    unfinished = [
        path.relative_to(root).as_posix()
        for sub in ("data", "meta/episodes")
        for path in sorted((root / sub).rglob("*.parquet"))
        if not _has_parquet_footer(path)
    ]
    if not unfinished:
        return None
    checkpoint = _latest_checkpoint(root)
    if checkpoint is None:
        return (
            f"{root}: {unfinished[0]} has no parquet footer: the run that wrote this dataset stopped before "
            f"finalizing it, and it has no {CHECKPOINT_DIR} to roll back to; write it again"
        )
    return (
        f"{root} was left by an interrupted run ({unfinished[0]} has no parquet footer: the run was killed, or is "
        f"still writing); rerun the command that wrote it with --resume: it rolls the dataset back to its last "
        f"checkpoint ({checkpoint.name} episodes) and continues"
    )


def write_json_atomic(path: Path, obj) -> None:
    """``obj`` as JSON at ``path``, whole or not at all (a crash leaves the previous file)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(obj, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _stored_rgb_encoder(root: Path) -> RGBEncoderConfig | None:
    """The video encoding recorded in ``root``'s meta/info.json (None: no dataset or no video yet)."""
    info_file = root / "meta" / "info.json"
    if not info_file.is_file():
        return None
    feature = json.loads(info_file.read_text(encoding="utf-8"))["features"].get(schema.STATIC_IMAGE, {})
    video = feature.get("info")
    return RGBEncoderConfig.from_video_info(video) if feature.get("dtype") == "video" and video else None


class SpilDatasetWriter:
    """Creates or resumes a dataset in the project schema and writes play and language episodes to it.

    Args:
        repo_id: dataset id, e.g. ``"local/calvin_dd"`` or ``"user/calvin_dd"`` (for the Hub).
        root: local folder of the dataset. Must not exist unless ``resume=True``.
        use_videos: cameras as MP4 (``rgb_encoder``) when True, as PNG inside parquet when False.
        cameras: False writes no camera features at all (CALVIN's state-observation setting); frames then carry
            no images, and resuming checks that the dataset was written with the same choice.
        resume: reopen an existing dataset (rolled back to its last checkpoint if a run was killed hard);
            a missing ``root`` is created.
        robot_type: stored in ``meta/info.json``.
        static_shape / gripper_shape: camera shapes (H, W, 3); CALVIN's 200×200 and 84×84 by default.
        checkpoint_every: finalize + snapshot after this many saved episodes, where a whole
            :meth:`episode_group` counts as one (bounds the loss on a hard kill); None: only :meth:`checkpoint`
            calls. A checkpoint reloads LeRobot's episode table, so its cost grows with the dataset.
        checkpoint_every_s: … or once this many seconds have passed since the last checkpoint, whichever comes
            first (checked when an episode outside a group, or a group, ends).
        handle_signals: turn SIGINT/SIGTERM into :class:`DatasetWriteInterrupted` between saves.
        on_interrupt: ``"drop"`` discards the open episode on an interruption; ``"save"`` keeps an open
            play episode's frames so far (a language episode is always dropped: it must match its source range).
        image_writer_threads: LeRobot's asynchronous image writer threads (0 = write in the caller's thread).
        rgb_encoder: the cameras' video encoding; None: :func:`default_rgb_encoder`, or on resume the encoding
            the dataset's videos were written with.
        video_backend, batch_encoding_size, data_files_size_in_mb, video_files_size_in_mb:
            passed to ``LeRobotDataset.create``/``resume``.
        parallel_encoding: encode the two cameras of an episode in two processes (LeRobot's process pool).
            None (default): only for episodes of at least ``PARALLEL_ENCODING_MIN_FRAMES`` frames: the pool
            costs ~0.7 s per episode to start (measured: a 12-frame episode takes 1.0 s with it, 0.32 s without).
    """

    def __init__(
        self,
        repo_id: str,
        root: str | Path,
        *,
        use_videos: bool = True,
        cameras: bool = True,
        resume: bool = False,
        robot_type: str | None = "franka_panda",
        static_shape: tuple[int, int, int] = STATIC_SHAPE,
        gripper_shape: tuple[int, int, int] = GRIPPER_SHAPE,
        checkpoint_every: int | None = 100,
        checkpoint_every_s: float = 600.0,
        handle_signals: bool = True,
        on_interrupt: Literal["drop", "save"] = "drop",
        image_writer_threads: int = 0,
        video_backend: str | None = None,
        batch_encoding_size: int = 1,
        rgb_encoder=None,
        data_files_size_in_mb: int | None = None,
        video_files_size_in_mb: int | None = None,
        parallel_encoding: bool | None = None,
    ):
        if checkpoint_every is not None and checkpoint_every < 1:
            raise ValueError(f"checkpoint_every must be >= 1, got {checkpoint_every}")
        if checkpoint_every_s <= 0:
            raise ValueError(f"checkpoint_every_s must be > 0, got {checkpoint_every_s}")
        if on_interrupt not in ("drop", "save"):
            raise ValueError(f"on_interrupt must be 'drop' or 'save', got {on_interrupt!r}")
        self.repo_id = repo_id
        self.root = Path(root)
        self.cameras = cameras
        self.checkpoint_every = checkpoint_every
        self.checkpoint_every_s = checkpoint_every_s
        self.on_interrupt = on_interrupt
        self.parallel_encoding = parallel_encoding
        if use_videos and rgb_encoder is None:
            # A resumed dataset keeps the encoding its videos were written with (episodes are appended to them).
            rgb_encoder = _stored_rgb_encoder(self.root) if resume else None
            rgb_encoder = default_rgb_encoder() if rgb_encoder is None else rgb_encoder
        self._open_kwargs = dict(
            video_backend=video_backend,
            batch_encoding_size=batch_encoding_size,
            rgb_encoder=rgb_encoder,
            image_writer_threads=image_writer_threads,
        )
        self._open: _OpenEpisode | None = None
        self._closed = True  # until the dataset is open
        self._broken = False  # a save_episode failed half-way: roll back instead of finalizing
        self._critical = 0
        self._pending_signal: int | None = None
        self._pid = os.getpid()
        self._old_handlers: dict[int, object] = {}
        self._num_play = self._num_language = 0
        self._group_start: int | None = None  # episode index where the open episode group began
        self._unfinished_group: int | None = None  # start of a group left unfinished (by an earlier run or a stop)

        if resume and (self.root / "meta" / "info.json").exists():
            self.resume_report = self._recover()
            self._check_schema(use_videos, static_shape, gripper_shape, cameras)
            self.dataset = LeRobotDataset.resume(repo_id, root=self.root, **self._open_kwargs)
        else:
            if resume and self.root.exists() and any(self.root.iterdir()):
                raise FileNotFoundError(f"{self.root}: cannot resume, it is not a dataset (no meta/info.json)")
            if self.root.exists() and any(self.root.iterdir()):
                raise FileExistsError(
                    interrupted_write(self.root)
                    or f"{self.root} exists and is not an empty dataset folder; pass resume=True (--resume) to "
                    "continue it, or choose another root"
                )
            if self.root.exists():
                self.root.rmdir()  # LeRobotDataset.create insists on making the folder itself
            self.dataset = LeRobotDataset.create(
                repo_id,
                FPS,
                schema.dataset_features(use_videos, static_shape, gripper_shape, cameras=cameras),
                root=self.root,
                robot_type=robot_type,
                use_videos=use_videos,
                data_files_size_in_mb=data_files_size_in_mb,
                video_files_size_in_mb=video_files_size_in_mb,
                **self._open_kwargs,
            )
            self.resume_report = ResumeReport()
            self._snapshot()  # the empty dataset is checkpoint 0
        self._num_play = self.resume_report.num_play_episodes
        self._num_language = self.resume_report.num_language_episodes
        # an unfinished group of an earlier run stays unfinished until the caller writes a group again
        self._unfinished_group = self.resume_report.open_group_start
        self._since_checkpoint = 0
        self._last_checkpoint_time = time.monotonic()
        self._closed = False
        if handle_signals:
            self._install_signal_handlers()

    # ── Properties ────────────────────────────────────────────────────────────────────────────

    @property
    def num_episodes(self) -> int:
        """Episodes saved so far (including those of earlier runs)."""
        return self.dataset.meta.total_episodes

    @property
    def num_frames(self) -> int:
        return self.dataset.meta.total_frames

    @property
    def num_play_episodes(self) -> int:
        return self._num_play

    @property
    def num_language_episodes(self) -> int:
        return self._num_language

    @property
    def open_episode_frames(self) -> int:
        """Frames added to the episode being written (0 when none is open)."""
        return 0 if self._open is None else self._open.num_frames

    # ── Writing episodes ──────────────────────────────────────────────────────────────────────

    def start_play_episode(
        self, source: str, source_start: int = 0, scene: str | None = None, tasks_started: dict[str, int] | None = None
    ) -> None:
        """Open a play episode; its frames get ``task = NO_INSTRUCTION``. ``tasks_started`` goes to its record."""
        self._require_no_open_episode()
        self._open = _OpenEpisode(
            "play", NO_INSTRUCTION, source, int(source_start), scene=scene, tasks_started=tasks_started
        )

    def start_language_episode(
        self,
        task_id: str,
        instruction: str,
        source: str,
        source_start: int,
        source_end: int,
        scene: str | None = None,
        annotation_index: int | None = None,
    ) -> None:
        """Open a language episode copying source frames ``source_start..source_end`` (inclusive)."""
        self._require_no_open_episode()
        if not schema.is_language_task(instruction) or not instruction.strip():
            raise ValueError(f"language episode of task {task_id!r}: instruction {instruction!r} is not a sentence")
        if source_end < source_start:
            raise ValueError(
                f"language episode of task {task_id!r}: source_end {source_end} < source_start {source_start}"
            )
        self._open = _OpenEpisode(
            "language",
            instruction,
            source,
            int(source_start),
            source_end=int(source_end),
            task_id=task_id,
            scene=scene,
            annotation_index=annotation_index,
        )

    def add_frame(self, frame: dict) -> None:
        """Add one frame (as made by :func:`schema.make_frame`) to the open episode.

        ``task`` may be omitted or be :data:`NO_INSTRUCTION`; the writer sets it to the episode's task (the
        instruction of a language episode). Any other task string that differs is an error.
        """
        if self._open is None:
            raise RuntimeError(
                "add_frame() called with no open episode: call start_play_episode() or start_language_episode()"
            )
        task = frame.get("task", self._open.task)
        # A copied play frame (task NO_INSTRUCTION) may go into a language episode: it takes the instruction.
        if task not in (self._open.task, NO_INSTRUCTION):
            raise ValueError(
                f"frame {self._open.num_frames} of the open {self._open.kind} episode has task {task!r}, "
                f"expected {self._open.task!r}"
            )
        if (schema.STATIC_IMAGE in frame) != self.cameras:
            raise ValueError(
                f"frame {self._open.num_frames} of the open {self._open.kind} episode "
                + (
                    "has no camera images, but this dataset has cameras"
                    if self.cameras
                    else "has camera images, but this dataset was created without cameras (cameras=False)"
                )
            )
        frame = {**frame, "task": self._open.task}
        with self._critical_section():  # an interruption never leaves LeRobot's buffer half-appended
            self.dataset.add_frame(frame)
            self._open.num_frames += 1

    def end_episode(self) -> int:
        """Save the open episode and append its record; returns its episode index."""
        if self._open is None:
            raise RuntimeError("end_episode() called with no open episode")
        ep = self._open
        if ep.num_frames == 0:
            raise ValueError(f"the open {ep.kind} episode (source {ep.source}:{ep.source_start}) has no frames")
        if ep.kind == "language" and ep.num_frames != ep.source_end - ep.source_start + 1:
            raise ValueError(
                f"language episode of task {ep.task_id!r} ({ep.source} {ep.source_start}..{ep.source_end}) "
                f"has {ep.num_frames} frames, expected {ep.source_end - ep.source_start + 1}"
            )
        with self._critical_section():
            index = self._save_open_episode()
            if self._group_start is None:
                self._since_checkpoint += 1
                self._maybe_checkpoint()
        return index

    @contextlib.contextmanager
    def episode_group(self) -> Iterator[None]:
        """Write episodes that belong together (the collector: a play episode and its language episodes).

        Checkpoints fall only between groups, so a hard kill rolls back to the end of a group. Leaving the block
        with an exception (an interruption included) keeps the episodes saved so far and records where the group
        starts: :attr:`ResumeReport.open_group_start` of the next ``resume=True`` writer. A group that saved
        nothing leaves no trace. On a resumed dataset whose last group is unfinished, the first group written
        continues it: the caller writes the episodes that group still lacks.
        """
        self._require_no_open_episode()
        if self._group_start is not None:
            raise RuntimeError("episode_group() blocks do not nest")
        self._group_start = self.num_episodes if self._unfinished_group is None else self._unfinished_group
        try:
            yield
        except BaseException:
            if self.num_episodes > self._group_start:
                self._unfinished_group = self._group_start
            self._group_start = None
            raise
        self._group_start = None
        self._unfinished_group = None
        with self._critical_section():
            self._since_checkpoint += 1
            self._maybe_checkpoint()

    def discard_episode(self) -> None:
        """Drop the open episode (its staged images are deleted)."""
        if self._open is None:
            return
        with self._critical_section():
            self.dataset.clear_episode_buffer(delete_images=True)
            self._open = None

    def write_language_episode(
        self,
        frames: Iterable[dict],
        task_id: str,
        instruction: str,
        source: str,
        source_start: int,
        source_end: int,
        scene: str | None = None,
        annotation_index: int | None = None,
    ) -> int:
        """Convenience: start, add every frame, end. Returns the episode index."""
        self.start_language_episode(task_id, instruction, source, source_start, source_end, scene, annotation_index)
        for frame in frames:
            self.add_frame(frame)
        return self.end_episode()

    def checkpoint(self) -> None:
        """Finalize now (the dataset loads as it is) and continue writing into new files."""
        self._require_no_open_episode()
        with self._critical_section():
            self._checkpoint(reopen=True)

    # ── Closing ──────────────────────────────────────────────────────────────────────────────

    def close(self, interrupted: bool = False) -> None:
        """Finish: drop (or, on an interruption with ``on_interrupt="save"``, save) the open episode and finalize."""
        if self._closed:
            return
        try:
            with self._critical_section(raise_pending=False):
                if self._open is not None and not self._broken:
                    keep = interrupted and self.on_interrupt == "save" and self._open.kind == "play"
                    if keep and self._open.num_frames > 0:
                        logger.warning("interrupted: saving the open play episode (%d frames)", self._open.num_frames)
                        self._save_open_episode()
                    else:
                        logger.warning(
                            "dropping the open %s episode (%d frames, source %s:%d)",
                            self._open.kind, self._open.num_frames, self._open.source, self._open.source_start,
                        )  # fmt: skip
                        self.dataset.clear_episode_buffer(delete_images=True)
                        self._open = None
                if self._broken:
                    self._abandon_and_roll_back()
                else:
                    self._checkpoint(reopen=False)
        finally:
            self._closed = True
            self._restore_signal_handlers()
        if self._pending_signal is not None and not interrupted:  # arrived during the final save: honour it
            signum, self._pending_signal = self._pending_signal, None
            raise DatasetWriteInterrupted(signum)

    def __del__(self):
        """Safety net (like LeRobot's writers): a writer dropped without close() still finalizes and snapshots."""
        if not getattr(self, "_closed", True):
            with contextlib.suppress(Exception):
                self.close()

    def __enter__(self) -> "SpilDatasetWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.close(interrupted=exc_type is not None and issubclass(exc_type, KeyboardInterrupt))
        return False

    # ── Internals ────────────────────────────────────────────────────────────────────────────

    def _require_no_open_episode(self) -> None:
        if self._closed:
            raise RuntimeError(f"the writer of {self.root} is closed")
        if self._open is not None:
            raise RuntimeError(
                f"a {self._open.kind} episode (source {self._open.source}:{self._open.source_start}) is still open: "
                "call end_episode() or discard_episode() first"
            )

    def _save_open_episode(self) -> int:
        ep = self._open
        index = self.num_episodes
        try:
            parallel = self.parallel_encoding
            if parallel is None:
                parallel = ep.num_frames >= PARALLEL_ENCODING_MIN_FRAMES
            with _lean_episode_tables():
                self.dataset.save_episode(parallel_encoding=parallel)
        except BaseException:
            self._broken = True  # LeRobot may have written the parquet rows but not the metadata
            raise
        if ep.kind == "play":
            source_end = ep.source_start + ep.num_frames - 1
            schema.append_play_record(
                self.root, PlayEpisodeRecord(index, ep.source, ep.source_start, source_end, ep.scene, ep.tasks_started)
            )
            self._num_play += 1
        else:
            schema.append_language_record(
                self.root,
                LanguageEpisodeRecord(
                    index, ep.task_id, ep.task, ep.source, ep.source_start, ep.source_end, ep.scene,
                    ep.annotation_index,
                ),
            )  # fmt: skip
            self._num_language += 1
        self._open = None
        return index

    def _maybe_checkpoint(self) -> None:
        if self.checkpoint_every is None:
            return
        elapsed = time.monotonic() - self._last_checkpoint_time
        if self._since_checkpoint >= self.checkpoint_every or elapsed >= self.checkpoint_every_s:
            self._checkpoint(reopen=True)

    def _checkpoint(self, reopen: bool) -> None:
        self.dataset.finalize()
        self._snapshot()
        self._since_checkpoint = 0
        self._last_checkpoint_time = time.monotonic()
        if reopen:
            self.dataset = LeRobotDataset.resume(self.repo_id, root=self.root, **self._open_kwargs)
        else:
            shutil.rmtree(self.root / TEMP_IMAGES_DIR, ignore_errors=True)  # empty staging folders

    def _open_group_start(self, total: int) -> int | None:
        """Where the group a checkpoint of ``total`` episodes would cut begins (None: it cuts none)."""
        if self._group_start is not None and total > self._group_start:
            return self._group_start  # an explicit checkpoint() inside a group
        return self._unfinished_group

    def _snapshot(self) -> None:
        """Record the finalized state: metadata copies + committed files, written last (atomically)."""
        total = self.dataset.meta.total_episodes
        folder = self.root / CHECKPOINT_DIR / str(total)
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        for rel in SNAPSHOT_FILES:
            if (self.root / rel).exists():
                shutil.copy2(self.root / rel, folder / Path(rel).name)
        state = {
            "num_episodes": total,
            "num_frames": self.dataset.meta.total_frames,
            "num_play_episodes": self._num_play,
            "num_language_episodes": self._num_language,
            "open_group_start": self._open_group_start(total),
            "files": _list_committed_files(self.root),
        }
        write_json_atomic(folder / CHECKPOINT_STATE, state)
        for old in (self.root / CHECKPOINT_DIR).iterdir():
            if old != folder:
                shutil.rmtree(old, ignore_errors=True)

    def _recover(self) -> ResumeReport:
        """Bring a dataset left by an earlier run back to its last checkpoint if that run was killed hard."""
        checkpoint = _latest_checkpoint(self.root)
        if checkpoint is None:
            raise FileNotFoundError(
                f"{self.root}: no {CHECKPOINT_DIR}/<n>/{CHECKPOINT_STATE}; this dataset was not written by "
                "SpilDatasetWriter and cannot be resumed by it"
            )
        state = json.loads((checkpoint / CHECKPOINT_STATE).read_text(encoding="utf-8"))
        info = json.loads((self.root / "meta" / "info.json").read_text(encoding="utf-8"))
        current_files = _list_committed_files(self.root)
        rolled_back = 0
        if info["total_episodes"] != state["num_episodes"] or current_files != state["files"]:
            rolled_back = info["total_episodes"] - state["num_episodes"]
            for rel, size in state["files"].items():
                if current_files.get(rel) != size:
                    raise RuntimeError(
                        f"{self.root / rel}: committed at checkpoint {checkpoint.name} with {size} bytes, now "
                        f"{current_files.get(rel, 'missing')}; the dataset cannot be repaired"
                    )
            for rel in current_files.keys() - state["files"].keys():
                (self.root / rel).unlink()
            for rel in SNAPSHOT_FILES:
                saved = checkpoint / Path(rel).name
                if saved.exists():
                    shutil.copy2(saved, self.root / rel)
                elif (self.root / rel).exists():
                    (self.root / rel).unlink()
            logger.warning(
                "%s: an earlier run was killed after checkpoint %s; rolled back %d episodes",
                self.root, checkpoint.name, rolled_back,
            )  # fmt: skip
        shutil.rmtree(self.root / TEMP_IMAGES_DIR, ignore_errors=True)
        n = state["num_episodes"]
        before = len(schema.load_play_records(self.root)) + len(schema.load_language_records(self.root))
        schema.truncate_play_records(self.root, n)
        schema.truncate_language_records(self.root, n)
        play = schema.load_play_records(self.root)
        language = schema.load_language_records(self.root)
        if len(play) + len(language) != n:
            raise RuntimeError(
                f"{self.root}: {n} episodes but {len(play)} play + {len(language)} language records "
                f"({schema.PLAY_RECORDS_FILE}, {schema.LANGUAGE_RECORDS_FILE})"
            )
        return ResumeReport(
            num_episodes=n,
            num_frames=state["num_frames"],
            num_play_episodes=len(play),
            num_language_episodes=len(language),
            rolled_back_episodes=rolled_back,
            dropped_records=before - n,
            open_group_start=state.get("open_group_start"),
        )

    def _check_schema(self, use_videos: bool, static_shape, gripper_shape, cameras: bool = True) -> None:
        info = json.loads((self.root / "meta" / "info.json").read_text(encoding="utf-8"))
        has_cameras = [key for key in schema.CAMERA_KEYS if key in info["features"]]
        if bool(has_cameras) != cameras:
            raise ValueError(
                f"{self.root}/meta/info.json: "
                + (
                    f"the dataset has camera features ({', '.join(has_cameras)}); cannot add frames without cameras "
                    "to it: resume without --no-cameras (cameras=True), or write a camera-less dataset to another root"
                    if has_cameras
                    else "the dataset has no camera features (it was written with --no-cameras, cameras=False); "
                    "cannot add camera frames to it: resume with --no-cameras, or write camera frames to another root"
                )
            )
        expected = schema.dataset_features(use_videos, static_shape, gripper_shape, cameras=cameras)
        for key, ft in expected.items():
            got = info["features"].get(key)
            if got is None or got["dtype"] != ft["dtype"] or tuple(got["shape"]) != tuple(ft["shape"]):
                raise ValueError(
                    f"{self.root}/meta/info.json: feature {key!r} is {got and (got['dtype'], tuple(got['shape']))}, "
                    f"expected {(ft['dtype'], tuple(ft['shape']))} (use_videos={use_videos}); resume with the "
                    "settings of the first run"
                )

    def _abandon_and_roll_back(self) -> None:
        """After a failed save: release LeRobot's writers without finalizing, then restore the checkpoint."""
        writer = self.dataset.writer
        with contextlib.suppress(Exception):
            writer.close_writer()
        with contextlib.suppress(Exception):
            self.dataset.meta._close_writer()
        writer._finalized = True  # keep LeRobot's __del__ from finalizing a half-written episode
        self.dataset.meta._finalized = True
        self.dataset._is_finalized = True
        report = self._recover()
        logger.error("a save failed; %s rolled back to its last checkpoint: %s", self.root, report)

    @contextlib.contextmanager
    def _critical_section(self, raise_pending: bool = True) -> Iterator[None]:
        self._critical += 1
        try:
            yield
        finally:
            self._critical -= 1
        if raise_pending and self._critical == 0 and self._pending_signal is not None:
            signum, self._pending_signal = self._pending_signal, None
            raise DatasetWriteInterrupted(signum)

    def _on_signal(self, signum: int, frame) -> None:
        if os.getpid() != self._pid:
            return  # a forked child (LeRobot's video encoding pool) leaves interruptions to the parent
        if self._critical or self._closed:
            if self._pending_signal is None:
                logger.warning("%s received: finishing the current save first", signal.Signals(signum).name)
            self._pending_signal = signum
            return
        raise DatasetWriteInterrupted(signum)

    def _install_signal_handlers(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            logger.warning("SpilDatasetWriter outside the main thread: SIGINT/SIGTERM are not handled")
            return
        for signum in (signal.SIGINT, signal.SIGTERM):
            self._old_handlers[signum] = signal.signal(signum, self._on_signal)

    def _restore_signal_handlers(self) -> None:
        for signum, handler in self._old_handlers.items():
            signal.signal(signum, handler)
        self._old_handlers = {}


def check_finalized(root: str | Path) -> None:
    """Raise a RuntimeError with :func:`interrupted_write`'s advice before LeRobot fails on an unfinalized dataset."""
    problem = interrupted_write(root)
    if problem is not None:
        raise RuntimeError(problem)
