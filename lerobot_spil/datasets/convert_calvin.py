"""``lerobot-spil-convert-calvin``: a raw CALVIN split → a LeRobotDataset v3 in the project schema.

Each segment of ``ep_start_end_ids.npy`` (cut where ``scene_info.npy`` changes scene) becomes a play episode,
then each entry of ``auto_lang_ann.npy`` becomes a language episode (its frames copied, ``task`` = its
sentence; overlapping annotations are all kept). Images, ``robot_obs``, ``scene_obs``, ``rel_actions`` and
``actions`` are carried over unchanged (as float32; cameras re-encoded as MP4 or PNG); relative actions outside
[-1, 1] and gripper actions other than ±1 are refused, or clipped with ``--clip-actions``. Provenance is in
``meta/spil_play_episodes.jsonl`` / ``meta/spil_language_episodes.jsonl`` (scene, source frame ids, task id,
annotation index), the split's ``statistics.yaml`` is kept as ``meta/calvin_statistics.yaml``.

Frames are streamed (memory does not grow with the split), decoded by ``--workers`` threads, written
through :class:`~lerobot_spil.datasets.writer.SpilDatasetWriter` (checkpoints, SIGINT/SIGTERM-safe,
``--resume``). A bad input stops the conversion with a message naming the file and what was expected;
every episode finished before it is kept and the dataset loads.

Example::

    lerobot-spil-convert-calvin --raw-dir calvin_debug_dataset/training --repo-id local/calvin_debug \\
        --root data/calvin_debug --workers 2
"""

import argparse
import collections
import json
import logging
import shutil
import sys
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_spil.datasets import calvin_raw, schema
from lerobot_spil.datasets.calvin_raw import Annotation, CalvinFormatError, CalvinSplit
from lerobot_spil.datasets.hub_card import DatasetCardFacts, push_dataset_to_hub
from lerobot_spil.datasets.writer import DatasetWriteInterrupted, SpilDatasetWriter

logger = logging.getLogger(__name__)

SOURCE_FILE = "meta/spil_calvin_source.json"
STATISTICS_FILE = "meta/calvin_statistics.yaml"
PNG_EPISODE_WARN_FRAMES = 5000
PNG_BYTES_PER_FRAME = 150_000  # both cameras as PNG, upper estimate (raw 120 kB + 21 kB)
CALVIN_URL = "http://calvin.cs.uni-freiburg.de"
CALVIN_PAPER = "https://arxiv.org/abs/2112.03227"
CALVIN_BIBTEX = """@article{mees2022calvin,
  author = {Oier Mees and Lukas Hermann and Erick Rosete-Beas and Wolfram Burgard},
  title = {CALVIN: A Benchmark for Language-Conditioned Policy Learning for Long-Horizon Robot Manipulation Tasks},
  journal = {IEEE Robotics and Automation Letters (RA-L)},
  volume = {7}, number = {3}, pages = {7327-7334}, year = {2022}
}"""


@dataclass(frozen=True)
class EpisodeJob:
    """One output episode: a play piece of a segment, or one annotation."""

    start: int  # first CALVIN frame id
    end: int  # last CALVIN frame id, inclusive
    scene: str | None
    annotation: Annotation | None = None  # None for play

    @property
    def num_frames(self) -> int:
        return self.end - self.start + 1

    def describe(self) -> str:
        if self.annotation is None:
            return f"play {self.start}..{self.end}"
        return f"language entry {self.annotation.index} ({self.annotation.task_id}) {self.start}..{self.end}"


def plan_episodes(split: CalvinSplit, max_play_frames: int | None = None, scene: str | None = None) -> list[EpisodeJob]:
    """All output episodes in dataset order: play pieces (segment order), then annotations (file order)."""
    jobs = [EpisodeJob(s, e, sc or scene) for s, e, sc in split.play_pieces(max_play_frames)]
    for ann in split.annotations:
        jobs.append(EpisodeJob(ann.start, ann.end, split.scene_of(ann.start) or scene, ann))
    return jobs


def check_resumed_records(root: Path, jobs: list[EpisodeJob], num_episodes: int, source: str) -> None:
    """The episodes already in ``root`` must be the first ``num_episodes`` jobs of this split and options."""
    if num_episodes > len(jobs):
        raise ValueError(f"{root} holds {num_episodes} episodes, more than the {len(jobs)} this split gives")

    def expected(index: int, record) -> str | None:
        job = jobs[index]
        got = None if record is None else (record.source, record.source_start, record.source_end)
        ok = got == (source, job.start, job.end) and isinstance(record, schema.LanguageEpisodeRecord) == (
            job.annotation is not None
        )
        if ok and job.annotation is not None:
            ok = (record.task_id, record.instruction) == (job.annotation.task_id, job.annotation.instruction)
        return None if ok else f"{job.describe()} of {source}"

    schema.check_resumed_records(
        root, expected, num_episodes, hint="resume with the raw dir and options of the first run, or use another --root"
    )


class FrameReader:
    """Reads and checks frames in order, with ``workers`` threads reading ahead of the consumer.

    npz decompression (zlib) releases the GIL, so threads decode in parallel without pickling frames
    between processes or re-importing the package in children. ``workers=0`` reads in the calling thread.
    At most ``4 * workers`` frames are in flight, so memory does not depend on the split size.
    """

    def __init__(self, split: CalvinSplit, workers: int = 0):
        self.split = split
        self.workers = workers
        self._pool = ThreadPoolExecutor(workers, thread_name_prefix="calvin-npz") if workers > 0 else None

    def frames(self, ids: Iterable[int]) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        if self._pool is None:
            for frame_id in ids:
                yield frame_id, self.split.load_frame(frame_id)
            return
        pending: collections.deque[tuple[int, Future]] = collections.deque()
        ids = iter(ids)
        depth = 4 * self.workers
        for frame_id in ids:
            pending.append((frame_id, self._pool.submit(calvin_raw.load_frame, self.split.frame_path(frame_id))))
            if len(pending) >= depth:
                done_id, future = pending.popleft()
                yield done_id, future.result()
        while pending:
            done_id, future = pending.popleft()
            yield done_id, future.result()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def to_schema_frame(data: dict[str, np.ndarray]) -> dict:
    """A checked CALVIN frame in the schema's keys (task is set by the writer)."""
    frame = schema.make_frame(
        data["rgb_static"], data["rgb_gripper"], data["robot_obs"], data["scene_obs"], data["rel_actions"],
        data["actions"], schema.NO_INSTRUCTION,
    )  # fmt: skip
    return frame


def card_facts(split: CalvinSplit) -> DatasetCardFacts:
    task_dir, split_dir = split.name.split("/")
    return DatasetCardFacts(
        source=f"CALVIN {task_dir}, {split_dir} split",
        description=(
            f"The `{split_dir}` split of the CALVIN dataset `{task_dir}` ({len(split.segments)} recorded segments, "
            f"{len(split.annotations)} language annotations), converted with `lerobot-spil-convert-calvin`."
        ),
        url=CALVIN_URL,
        paper=CALVIN_PAPER,
        citation_bibtex=CALVIN_BIBTEX,
        license="mit",
        tags=[task_dir],
    )


def convert_calvin(
    raw_dir: str | Path,
    repo_id: str,
    root: str | Path,
    *,
    lang_folder: str | None = calvin_raw.DEFAULT_LANG_FOLDER,
    use_videos: bool = True,
    resume: bool = False,
    workers: int = 2,
    max_play_frames: int | None = None,
    scene: str | None = None,
    clip_actions: bool = False,
    checkpoint_every: int = 200,
    image_writer_threads: int = 0,
    progress: bool = True,
    push_to_hub: bool = False,
    private: bool | None = None,
) -> SpilDatasetWriter:
    """Convert one CALVIN split folder; returns the (closed) writer, whose counters say what was written.

    Args:
        raw_dir: CALVIN split folder (``…/training`` or ``…/validation``).
        lang_folder: folder of ``auto_lang_ann.npy`` inside ``raw_dir`` (or a path); None: play episodes only.
        use_videos: MP4 cameras (default) or PNG in parquet (lossless).
        resume: continue a conversion into ``root`` that was interrupted.
        workers: threads decoding npz files ahead of the writer (0: in the writing thread).
        max_play_frames: cut play segments into episodes of at most this many frames (None: whole segments).
        scene: scene letter recorded for splits without ``scene_info.npy`` (CALVIN validation splits are "D").
        clip_actions: clip ``rel_actions`` outside [-1, 1] and take the sign of gripper actions other than ±1,
            instead of refusing them (see :func:`calvin_raw.check_actions`).
        checkpoint_every: episodes between two finalizations (bounds what a hard kill loses).
        image_writer_threads: LeRobot's asynchronous PNG writer threads.
        push_to_hub / private: upload the finished dataset with a card naming the CALVIN split.
    """
    split = CalvinSplit(raw_dir, lang_folder)  # checks every index file before anything is written
    if scene is not None and split.scenes is not None:
        raise ValueError(f"--scene {scene} given, but {split.raw_dir}/scene_info.npy already names the scenes")
    jobs = plan_episodes(split, max_play_frames, scene)
    longest = max(j.num_frames for j in jobs)
    if not use_videos and longest > PNG_EPISODE_WARN_FRAMES:
        # LeRobot embeds an episode's PNGs in memory when saving it (measured: 10x longer episodes, 2.5x memory).
        logger.warning(
            "PNG mode keeps one episode's images in memory while saving it; the longest play episode has %d "
            "frames (~%.1f GB). Use --max-play-frames or video mode to bound it.",
            longest, longest * PNG_BYTES_PER_FRAME / 1e9,
        )  # fmt: skip
    source = f"calvin:{split.name}"
    writer = SpilDatasetWriter(
        repo_id,
        root,
        use_videos=use_videos,
        resume=resume,
        checkpoint_every=checkpoint_every,
        image_writer_threads=image_writer_threads,
    )
    reader = None
    clipped: set[int] = set()  # frame ids whose actions --clip-actions changed
    try:
        with writer:
            done = writer.num_episodes
            if resume:
                check_resumed_records(writer.root, jobs, done, source)
                logger.info("resuming %s: %s", writer.root, writer.resume_report)
            _write_source_meta(writer.root, split, len(jobs))
            todo = jobs[done:]
            total = sum(j.num_frames for j in jobs)
            reader = FrameReader(split, workers)
            stream = reader.frames(i for job in todo for i in range(job.start, job.end + 1))
            bar = tqdm(total=total, initial=total - sum(j.num_frames for j in todo), unit="frame",
                       desc=f"converting {split.name}", disable=not progress, dynamic_ncols=True)  # fmt: skip
            with bar:
                for job in todo:
                    if job.annotation is None:
                        writer.start_play_episode(source, job.start, job.scene)
                    else:
                        ann = job.annotation
                        writer.start_language_episode(
                            ann.task_id, ann.instruction, source, job.start, job.end, job.scene, ann.index
                        )
                    for _ in range(job.num_frames):
                        frame_id, data = next(stream)
                        if calvin_raw.check_actions(calvin_raw.frame_filename(frame_id), frame_id, data, clip_actions):
                            clipped.add(frame_id)
                        writer.add_frame(to_schema_frame(data))
                        bar.update(1)
                    writer.end_episode()
    finally:
        if reader is not None:
            reader.close()
        if clipped:
            logger.warning("--clip-actions: clipped the actions of %d frames (first %s)", len(clipped),
                           calvin_raw.frame_filename(min(clipped)))  # fmt: skip
    if push_to_hub:
        push_dataset_to_hub(repo_id, writer.root, card_facts(split), private=private)
    return writer


def _write_source_meta(root: Path, split: CalvinSplit, num_episodes: int) -> None:
    info = {
        "raw_dir": str(split.raw_dir.resolve()),
        "split": split.name,
        "lang_file": None if split.lang_path is None else str(split.lang_path),
        "segments": [[s.start, s.end] for s in split.segments],
        "scenes": split.scenes,
        "num_annotations": len(split.annotations),
        "num_episodes": num_episodes,
    }
    (root / SOURCE_FILE).write_text(json.dumps(info, indent=1), encoding="utf-8")
    shutil.copy2(split.statistics_path, root / STATISTICS_FILE)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="lerobot-spil-convert-calvin",
        description="Convert a raw CALVIN split (episode_XXXXXXX.npz frames) into a LeRobotDataset v3 "
        "in the SPIL schema.",
    )
    p.add_argument("--raw-dir", required=True, type=Path, help="CALVIN split folder, e.g. task_D_D/training")
    p.add_argument("--repo-id", required=True, help="dataset id, e.g. local/calvin_dd or user/calvin_dd")
    p.add_argument("--root", required=True, type=Path, help="output folder of the dataset")
    p.add_argument("--lang-folder", default=calvin_raw.DEFAULT_LANG_FOLDER,
                   help="folder of auto_lang_ann.npy in --raw-dir (or a path); default %(default)s")  # fmt: skip
    p.add_argument("--no-language", action="store_true", help="play episodes only (ignore annotations)")
    p.add_argument("--use-videos", action=argparse.BooleanOptionalAction, default=True,
                   help="cameras as MP4 (default) or, with --no-use-videos, lossless PNG in parquet")  # fmt: skip
    p.add_argument("--resume", action="store_true", help="continue an interrupted conversion into --root")
    p.add_argument("--workers", type=int, default=2, help="npz decoding threads (0: none); default %(default)s")
    p.add_argument("--image-writer-threads", type=int, default=0, help="LeRobot's async PNG writer threads")
    p.add_argument("--max-play-frames", type=int, default=None,
                   help="cut play segments into episodes of at most this many frames (default: whole)")  # fmt: skip
    p.add_argument("--scene", default=None, help="scene letter for splits without scene_info.npy (validation: D)")
    p.add_argument("--clip-actions", action="store_true",
                   help="clip rel_actions outside [-1, 1], take the sign of gripper actions other than ±1 "
                   "(default: refuse them)")  # fmt: skip
    p.add_argument("--checkpoint-every", type=int, default=200, help="episodes between finalizations")
    p.add_argument("--push-to-hub", action="store_true", help="upload with LeRobot's push_to_hub and a dataset card")
    p.add_argument("--private", action="store_true", help="with --push-to-hub: create a private repository")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.workers < 0 or (args.max_play_frames is not None and args.max_play_frames < 1):
        print(f"error: --workers {args.workers} / --max-play-frames {args.max_play_frames} must be >= 0 / >= 1",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        writer = convert_calvin(
            args.raw_dir,
            args.repo_id,
            args.root,
            lang_folder=None if args.no_language else args.lang_folder,
            use_videos=args.use_videos,
            resume=args.resume,
            workers=args.workers,
            max_play_frames=args.max_play_frames,
            scene=args.scene,
            clip_actions=args.clip_actions,
            checkpoint_every=args.checkpoint_every,
            image_writer_threads=args.image_writer_threads,
            push_to_hub=args.push_to_hub,
            private=args.private or None,
        )
    except DatasetWriteInterrupted as e:
        print(f"interrupted; {args.root} holds every finished episode: rerun with --resume to continue",
              file=sys.stderr)  # fmt: skip
        return e.exit_code
    except (CalvinFormatError, FileExistsError, ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        if not isinstance(e, FileExistsError) and (args.root / "meta" / "info.json").exists():  # it says what to do
            print(f"{args.root} holds every episode finished before the error; fix the input and rerun with --resume",
                  file=sys.stderr)  # fmt: skip
        return 1
    demos = schema.count_demonstrations(schema.load_language_records(args.root))
    print(
        f"{args.root}: {writer.num_episodes} episodes ({writer.num_play_episodes} play, "
        f"{writer.num_language_episodes} language of {sum(demos.values())} distinct demonstrations), "
        f"{writer.num_frames} frames"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
