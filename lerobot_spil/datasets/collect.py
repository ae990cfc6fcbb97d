"""``lerobot-spil-collect``: scripted play in the MuJoCo CALVIN scenes, written in the project's dataset schema.

Continuous play, like a person playing: the scripted expert (``envs/calvin/expert.py``) carries out random
feasible tasks one after another — with action noise, random speeds and paths, pauses and free motions in
between — so each play episode is a long stream holding many tasks, not one task each. Each finished play
episode is annotated the way CALVIN annotated its play data (``datasets/annotate.py``): 64-frame windows in
which the task oracle sees exactly one completed task are candidates, and a class-balanced ``--lang-fraction``
of window starts gets a sentence from the training instruction table. Every annotated window is also written
as its own language episode with its ``LanguageEpisodeRecord`` (``datasets/schema.py``), through the shared
``SpilDatasetWriter``.

Without cameras the simulation (physics and the oracle's search for annotation candidates) runs in a forked
background process one episode ahead of the writer (``--in-process`` keeps it in one process; the data are the
same), so on two cores collection goes at the rate of the physics rather than physics plus LeRobot's episode
saving. With cameras everything stays in one process: an OpenGL context must not cross a fork, and LeRobot
already encodes the videos in parallel.

Reproducible: play episode ``k`` depends only on ``(--seed, k)``, the scene and the tasks earlier episodes
started (kept in each play record), so ``--resume`` continues an interrupted run with exactly the episodes an
uninterrupted run would have written; it refuses a dataset holding other episodes (another ``--scene`` or
``--seed``, or another command's), before touching it. A play episode and its language episodes are one episode
group of the writer. Stopping it (Ctrl-C, SIGTERM) leaves a dataset that loads and holds every finished episode,
and ``--resume`` first writes the language episodes the stop cut off; a hard kill loses at most the groups after
the writer's last checkpoint (``--checkpoint-every``), and ``--resume`` rolls back to it.

``--no-cameras`` records CALVIN's state-observation setting: the same play, annotation and language episodes
without the two camera features (nothing is rendered), so collection runs at the speed of the physics.

``--tasks`` restricts play and labels to some tasks (a single-task sanity check plays e.g.
``open_drawer,close_drawer``, so that each task's precondition comes back after the other).

Example::

    lerobot-spil-collect --scene D --frames 50000 --repo-id local/calvin_d --root data/calvin_d
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing
import os
import queue as queue_module
import re
import signal
import sys
import traceback
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_spil.datasets import schema
from lerobot_spil.datasets.annotate import (
    AnnotationConfig,
    StreamAnnotator,
    WindowCandidate,
    find_candidates,
    num_window_starts,
)
from lerobot_spil.datasets.hub_card import DatasetCardFacts, push_dataset_to_hub
from lerobot_spil.datasets.writer import DatasetWriteInterrupted, SpilDatasetWriter, write_json_atomic
from lerobot_spil.envs.calvin.chains import check_scene, initial_condition_to_obs, initial_scene_states
from lerobot_spil.envs.calvin.controller import EVAL_START_ROBOT_OBS
from lerobot_spil.envs.calvin.expert import ExpertConfig, ScriptedExpert, TaskNotFeasible
from lerobot_spil.envs.calvin.instructions import InstructionTable
from lerobot_spil.envs.calvin.tasks import TASK_NAMES, TaskOracle, check_task_names, split_task_list

logger = logging.getLogger(__name__)

HOLD = np.array([0, 0, 0, 0, 0, 0, 1.0])
SETTLE_STEPS = 5  # unrecorded zero-action steps after each reset, so blocks rest on their supports


@dataclass
class PlayConfig:
    """How the scripted play behaves between and during tasks.

    Args:
        pause_prob: probability of a pause (robot still) before a task.
        pause_steps: range [low, high) of a pause's length in steps.
        free_motion_prob: probability of a free motion through the air before a task.
        home_prob: probability of a return to CALVIN's evaluation start pose (gripper open) before a task, in
            place of the free motion; every LH-MTLC chain starts there, so this gives demonstrations from it.
            0 (default) plays as before, draw for draw.
        block_jitter: std (m) of the random shift of blocks on the desk at the start of an episode.
        expert: the expert's options (noise, speeds, path variation) during play.
    """

    pause_prob: float = 0.25
    pause_steps: tuple[int, int] = (5, 30)
    free_motion_prob: float = 0.3
    home_prob: float = 0.0
    block_jitter: float = 0.015
    expert: ExpertConfig = field(
        default_factory=lambda: ExpertConfig(speed_range=(0.5, 1.0), action_noise=0.15, path_variation=0.01)
    )

    def __post_init__(self):
        for name in ("pause_prob", "free_motion_prob", "home_prob"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"PlayConfig.{name} must be in [0, 1], got {v}")
        lo, hi = self.pause_steps
        if not 1 <= lo < hi:
            raise ValueError(f"PlayConfig.pause_steps must satisfy 1 <= low < high, got {self.pause_steps}")
        if self.block_jitter < 0:
            raise ValueError(f"PlayConfig.block_jitter must be >= 0, got {self.block_jitter}")


def random_start(sim, rng: np.random.Generator, block_jitter: float) -> None:
    """Reset to one of CALVIN's initial symbolic states, with the blocks on the desk shifted a little."""
    states = initial_scene_states()
    state = states[int(rng.integers(len(states)))]
    robot_obs, scene_obs = initial_condition_to_obs(state, sim.scene, sim.block_names)
    for i, name in enumerate(sim.block_names):
        if state[name.replace("block_", "") + "_block"] == "table" and block_jitter > 0:
            scene_obs[6 + 6 * i : 8 + 6 * i] += rng.normal(0.0, block_jitter, 2)
            scene_obs[11 + 6 * i] += rng.normal(0.0, 0.3)
    sim.reset(robot_obs, scene_obs)
    for _ in range(SETTLE_STEPS):
        sim.step(HOLD.copy())


def play_actions(
    expert: ScriptedExpert,
    rng: np.random.Generator,
    config: PlayConfig,
    task_counts: Counter,
    tasks: Sequence[str] = TASK_NAMES,
) -> Iterator[np.ndarray]:
    """An endless stream of play actions: random feasible tasks with pauses and free motions in between.

    Tasks (of ``tasks``, default all 34) are drawn without replacement with weights 1 / (1 + times tried), so
    rare tasks come up as often as the scene allows; ``task_counts`` is updated with every task started.
    """
    names = check_task_names(tasks)
    while True:
        pause = int(rng.integers(*config.pause_steps)) if rng.random() < config.pause_prob else 0
        empty_hand = expert.geometry.held_block() is None
        if config.home_prob > 0 and rng.random() < config.home_prob and empty_hand:
            # back at the start pose, the pause comes after the return: the robot rests there, as at a chain's start
            yield from expert.return_to(EVAL_START_ROBOT_OBS[:3], yaw=float(EVAL_START_ROBOT_OBS[5]))
            yield from expert.wait(pause)
        else:
            yield from expert.wait(pause)
            if rng.random() < config.free_motion_prob and empty_hand:
                yield from expert.free_motion()
        weights = np.array([1.0 / (1 + task_counts[t]) for t in names])
        order = rng.choice(len(names), size=len(names), replace=False, p=weights / weights.sum())
        started = False
        for j in order:
            task = names[j]
            plan = expert.plan(task)
            try:
                first = next(plan)
            except (TaskNotFeasible, StopIteration):
                continue
            task_counts[task] += 1
            started = True
            yield first
            yield from plan
            break
        if not started:
            # nothing feasible: a held block blocks every task that needs an empty hand
            try:
                yield from expert.put_down() if expert.geometry.held_block() else expert.free_motion()
            except TaskNotFeasible:
                yield from expert.free_motion()


@dataclass
class CollectConfig:
    """What ``lerobot-spil-collect`` records (see ``--help``)."""

    scenes: tuple[str, ...]
    frames: int
    repo_id: str
    root: Path
    lang_fraction: float = 0.01
    # frames of an annotation window (CALVIN's 64). The annotation covers at most this many frames up to the
    # task's end, so a task the expert takes longer over keeps its first motions unlabelled
    lang_window: int = AnnotationConfig.window
    tasks: tuple[str, ...] = TASK_NAMES  # tasks played and labelled (e.g. one easy task for a sanity check)
    seed: int = 0
    episode_frames: int = 1800
    use_videos: bool = True
    cameras: bool = True  # False: no camera features, nothing rendered (CALVIN's state observations)
    static_size: int = 200
    gripper_size: int = 84
    resume: bool = False
    push_to_hub: bool = False
    private: bool = False
    checkpoint_every: int = 20  # play episodes, each with its language episodes, between two checkpoints
    image_writer_threads: int = 2  # LeRobot's asynchronous PNG writer threads (0 = write in the loop)
    in_process: bool = False  # no cameras: simulate in the writing process, not a forked one (slower; debugging)
    play: PlayConfig = field(default_factory=PlayConfig)

    def __post_init__(self):
        self.scenes = tuple(check_scene(s) for s in self.scenes)
        if not self.tasks:
            raise ValueError("--tasks must name at least one task")
        self.tasks = tuple(check_task_names(self.tasks, what="--tasks"))
        if self.frames < 1:
            raise ValueError(f"--frames must be >= 1, got {self.frames}")
        if self.episode_frames < 2:
            raise ValueError(f"--episode-frames must be >= 2, got {self.episode_frames}")
        if not 0.0 <= self.lang_fraction <= 1.0:
            raise ValueError(f"--lang-fraction must be in [0, 1], got {self.lang_fraction}")
        try:
            self.annotation()
        except ValueError as e:
            raise ValueError(f"--lang-window {self.lang_window}: {e}") from None
        if self.static_size < 8 or self.gripper_size < 8:
            raise ValueError(
                f"image sizes must be >= 8, got --static-size {self.static_size} --gripper-size {self.gripper_size}"
            )
        self.root = Path(self.root)

    def annotation(self) -> AnnotationConfig:
        """CALVIN's annotation rules at this collection's window length and language fraction."""
        return AnnotationConfig(window=self.lang_window, lang_fraction=self.lang_fraction)


_PLAY_SOURCE = re.compile(r"mujoco:(?P<scene>[^:]+):seed=(?P<seed>-?\d+):episode=(?P<episode>\d+)")


def play_source(scene: str, seed: int, episode: int) -> str:
    """Provenance of collected play episode ``episode``: its frames depend on these three alone (module doc)."""
    return f"mujoco:{scene}:seed={seed}:episode={episode}"


def _collected_with(play: list[schema.PlayEpisodeRecord]) -> tuple[str, bool]:
    """What the play records of a dataset say it holds, and whether this collector wrote them."""
    found = [_PLAY_SOURCE.fullmatch(r.source) for r in play]
    if not all(found):
        others = sorted({r.source for r, m in zip(play, found, strict=True) if m is None})
        return f"play episodes from {', '.join(others)}, not a lerobot-spil-collect collection", False
    scenes = [m["scene"] for m in found]
    # --scene A,B,C cycles through its scenes: the shortest repeating prefix is the option
    period = next(p for p in range(1, len(scenes) + 1) if all(s == scenes[i % p] for i, s in enumerate(scenes)))
    seeds = sorted({int(m["seed"]) for m in found})
    return f"play collected with --scene {','.join(scenes[:period])} --seed {','.join(map(str, seeds))}", True


def check_resumed_collection(root: Path, scenes: Sequence[str], seed: int) -> None:
    """``--resume`` continues only a collection of these scenes and seed: every stored episode must be the one
    this run would have written (play episode ``k`` from ``play_source``, language episodes copying windows of
    the play episode before them). Checked before the writer opens, so a refusal leaves the folder as it is."""
    play = sorted(schema.load_play_records(root), key=lambda r: r.episode_index)
    if not play:
        return
    ordinal = {r.episode_index: k for k, r in enumerate(play)}

    def expected(index: int, record) -> str | None:
        if isinstance(record, schema.PlayEpisodeRecord):
            k = ordinal[index]
            want = play_source(scenes[k % len(scenes)], seed, k)
            return None if (record.source, record.source_start) == (want, 0) else f"play episode {want}"
        before = [i for i in ordinal if i < index]
        if not before:
            return f"play episode {play_source(scenes[0], seed, 0)}"
        want = f"play_episode:{max(before)}"
        ok = isinstance(record, schema.LanguageEpisodeRecord) and record.source == want
        return None if ok else f"a language episode copying a window of {want}"

    held, ours = _collected_with(play)
    hint = f"{root} holds {held}; " + (
        "resume with those options, or use another --root" if ours else "use another --root"
    )
    schema.check_resumed_records(root, expected, hint=hint)


OPTIONS_FILE = "meta/spil_collect_options.json"  # the options that shape the data, checked by --resume
_FEATURE_OPTIONS = ("cameras", "use_videos", "static_size", "gripper_size")


def collection_options(config: CollectConfig) -> dict:
    """The options a collection's frames depend on (not --frames, which --resume may raise, nor speed knobs)."""
    options = {
        "scenes": list(config.scenes), "seed": config.seed, "tasks": list(config.tasks),
        "episode_frames": config.episode_frames, "lang_fraction": config.lang_fraction, "cameras": config.cameras,
        "lang_window": config.lang_window,
        "use_videos": config.use_videos, "static_size": config.static_size, "gripper_size": config.gripper_size,
        "play": asdict(config.play),
    }  # fmt: skip
    return json.loads(json.dumps(options))  # tuples as lists, as they read back


def check_collection_options(root: Path, config: CollectConfig) -> None:
    """``--resume`` continues a collection only with the options it was started with: a clear error naming each
    option that differs, before anything is written. Datasets from before the options file are not checked."""
    path = Path(root) / OPTIONS_FILE
    if not path.exists():
        logger.warning("%s: no %s (an older collection); the play options of this resume cannot be checked", root,
                       OPTIONS_FILE)  # fmt: skip
        return
    try:
        stored = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a readable JSON file of collection options ({e})") from e
    stored.setdefault("lang_window", AnnotationConfig.window)  # collections from before --lang-window used 64
    # collections from before the block-turn options turned blocks at 0.3 with a 15-step ramp
    for key, before in (("block_turn_speed", 0.3), ("block_turn_ramp", 15)):
        stored.get("play", {}).get("expert", {}).setdefault(key, before)

    def flat(d: dict, prefix: str = "") -> dict:
        out = {}
        for k, v in d.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return out

    # the options that shape the features (cameras, videos, sizes) are the writer's to check, against info.json
    want, got = (
        {k: v for k, v in flat(d).items() if k not in _FEATURE_OPTIONS} for d in (stored, collection_options(config))
    )
    diff = [f"{k}: collected with {want.get(k)!r}, this run {got.get(k)!r}" for k in sorted(want | got)
            if want.get(k) != got.get(k)]  # fmt: skip
    if diff:
        raise ValueError(
            f"{root} was collected with other options than this --resume ({path}): "
            + "; ".join(diff)
            + ". Resume with the first run's options, or use another --root"
        )


def _restore_run(root: Path, annotator: StreamAnnotator, before: int | None = None) -> tuple[int, Counter]:
    """The state of an earlier run from its records, as it was before episode index ``before`` (None: after all
    of them): the annotator's counts are set, and the play frames recorded and the tasks the play started are
    returned."""
    keep = lambda r: before is None or r.episode_index < before  # noqa: E731
    play = [r for r in schema.load_play_records(root) if keep(r)]
    frames, task_counts = 0, Counter()
    for rec in play:
        frames += rec.num_frames
        annotator.window_starts += num_window_starts(rec.num_frames, annotator.config.window)
        task_counts.update(rec.tasks_started or {})
    language = [r for r in schema.load_language_records(root) if keep(r)]
    annotator.labelled = len(language)
    annotator.counts.update(r.task_id for r in language)
    return frames, task_counts


def _unfinished_play_episode(root: Path, group_start: int | None) -> tuple[schema.PlayEpisodeRecord | None, list]:
    """The play episode whose language episodes a stopped run did not all write (the writer's unfinished
    episode group), with those it wrote; (None, []) when the last group is complete."""
    if group_start is None:
        return None, []
    play = {r.episode_index: r for r in schema.load_play_records(root)}
    if group_start not in play:
        raise RuntimeError(
            f"{root}: the unfinished episode group starts at episode {group_start}, which is not a play episode "
            f"({schema.PLAY_RECORDS_FILE}); this dataset was not written by lerobot-spil-collect"
        )
    source = f"play_episode:{group_start}"
    written = sorted(
        (r for r in schema.load_language_records(root) if r.source == source), key=lambda r: r.episode_index
    )
    return play[group_start], written


@dataclass
class PlayEpisode:
    """One simulated play episode as the writer needs it: its frames, column by column, and the candidate windows
    of its annotation (found where it was simulated, so the oracle runs beside the physics, not the writer)."""

    episode: int  # play episode number of the run: its play depends on (seed, episode) and the scene
    scene: str
    robot_obs: np.ndarray  # (N, 15)
    scene_obs: np.ndarray  # (N, 24)
    actions: np.ndarray  # (N, 7) relative actions
    abs_actions: np.ndarray  # (N, 7) absolute TCP targets + gripper
    static: np.ndarray | None  # (N, H, W, 3) uint8 static camera; None without cameras
    gripper: np.ndarray | None  # (N, h, w, 3) uint8 gripper camera; None without cameras
    candidates: list[WindowCandidate]  # annotation candidates (annotate.find_candidates)
    annotation_rng_state: dict  # state of the episode's annotation rng after the candidate search
    tasks_started: dict[str, int]  # tasks the play started (the running task balance of later episodes)

    @property
    def num_frames(self) -> int:
        return len(self.actions)

    def frames(self) -> list[dict]:
        """The frames in the schema (``task`` = no instruction)."""
        images = (self.static, self.gripper) if self.static is not None else ([None] * self.num_frames,) * 2
        return [
            schema.make_frame(
                images[0][t],
                images[1][t],
                self.robot_obs[t],
                self.scene_obs[t],
                self.actions[t],
                self.abs_actions[t],
                task=schema.NO_INSTRUCTION,
            )
            for t in range(self.num_frames)
        ]


def annotation_rng(config: CollectConfig, episode: int) -> np.random.Generator:
    """The generator of play episode ``episode``'s annotation: window cuts, choice of windows, sentences."""
    return np.random.default_rng([config.seed, episode, 1])


def simulate_play_episode(
    sim, config: CollectConfig, episode: int, num_frames: int, task_counts: Counter, oracle: TaskOracle
) -> PlayEpisode:
    """Play episode ``episode`` (``num_frames`` frames) in ``sim``, and its annotation candidates. It depends on
    the seed, ``episode``, the scene and ``task_counts`` (tasks started by the run's earlier episodes; updated)."""
    cfg = config
    counts_before = Counter(task_counts)
    rng = np.random.default_rng([cfg.seed, episode])
    random_start(sim, rng, cfg.play.block_jitter)
    expert = ScriptedExpert(sim, cfg.play.expert, seed=int(rng.integers(2**63)))
    actions = play_actions(expert, rng, cfg.play, task_counts, cfg.tasks)
    keys = ("robot_obs", "scene_obs", "actions", "abs_actions", "static", "gripper")
    columns: dict[str, list] = {k: [] for k in keys}
    infos = []
    for _ in range(num_frames):
        if cfg.cameras:
            images = sim.render()
            columns["static"].append(images["static"])
            columns["gripper"].append(images["gripper"])
        columns["robot_obs"].append(sim.robot_obs())
        columns["scene_obs"].append(sim.scene_obs())
        infos.append(sim.get_info())
        action = next(actions)
        target_pos, target_euler = expert.target_pose()
        columns["actions"].append(action)
        columns["abs_actions"].append(np.concatenate([target_pos, target_euler, [action[6]]]))
        sim.step(action, mode="rel")
    rng = annotation_rng(cfg, episode)
    candidates = find_candidates(infos, oracle.completed, rng, cfg.annotation(), cfg.tasks)
    stack = lambda key, dtype: np.asarray(columns[key], dtype=dtype)  # noqa: E731
    return PlayEpisode(
        episode=episode, scene=sim.scene, robot_obs=stack("robot_obs", np.float32),
        scene_obs=stack("scene_obs", np.float32), actions=stack("actions", np.float32),
        abs_actions=stack("abs_actions", np.float32),
        static=stack("static", np.uint8) if cfg.cameras else None,
        gripper=stack("gripper", np.uint8) if cfg.cameras else None,
        candidates=candidates, annotation_rng_state=rng.bit_generator.state,
        tasks_started=dict(sorted((task_counts - counts_before).items())),
    )  # fmt: skip


def simulate_play(
    config: CollectConfig, first_episode: int, frames_done: int, task_counts: Counter | None = None
) -> Iterator[PlayEpisode]:
    """The play episodes still to record, in order: ``first_episode``, ``first_episode + 1``, … until
    ``config.frames`` play frames exist (``frames_done`` of them already recorded, whose play started the tasks
    ``task_counts`` counts)."""
    from lerobot_spil.envs.calvin.sim import CalvinSim

    sims: dict[str, CalvinSim] = {}
    task_counts, oracle = Counter(task_counts), TaskOracle()
    episode, done = first_episode, frames_done
    try:
        while done < config.frames:
            n = min(config.episode_frames, config.frames - done)
            scene = config.scenes[episode % len(config.scenes)]
            if scene not in sims:
                sims[scene] = CalvinSim(
                    scene,
                    static_size=config.static_size,
                    gripper_size=config.gripper_size,
                    render=config.cameras,
                    fast_render=True,
                )
            yield simulate_play_episode(sims[scene], config, episode, n, task_counts, oracle)
            done += n
            episode += 1
    finally:
        for sim in sims.values():
            sim.close()


# ── Simulation in a background process (no cameras) ────────────────────────────────────────────────
# The physics of the next play episode runs in a forked process while this one writes the last: on two cores
# collection then goes at the rate of the physics, not of physics + LeRobot's episode saving. Only without cameras:
# a forked child must not render (the OpenGL driver's state and threads do not survive a fork).

_POLL_S = 1.0  # how often a waiting side checks that the other one is still alive


def _put_while_parent_lives(queue, item, parent: int) -> bool:
    while True:
        try:
            queue.put(item, timeout=_POLL_S)
            return True
        except queue_module.Full:
            if os.getppid() != parent:  # the writing process is gone (killed): stop
                return False


def _play_process(config: CollectConfig, start, out, parent: int) -> None:
    # Ctrl-C reaches the whole process group: the writing process handles it and then ends this one (SIGTERM).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        while True:  # wait for where to start (known once the writer has opened, and maybe rolled back, the data)
            try:
                first_episode, frames_done, task_counts = start.get(timeout=_POLL_S)
                break
            except queue_module.Empty:
                if os.getppid() != parent:
                    return
        for episode in simulate_play(config, first_episode, frames_done, task_counts):
            if not _put_while_parent_lives(out, ("episode", episode), parent):
                return
        _put_while_parent_lives(out, ("done", None), parent)
    except Exception:
        _put_while_parent_lives(out, ("error", traceback.format_exc()), parent)


class BackgroundPlay:
    """:func:`simulate_play` (without cameras) in a child process, one episode ahead of the writer.

    The child is forked at construction, before the writer starts threads; :meth:`episodes` tells it where to
    start and yields what it simulates. It ends with the episodes, on :meth:`close`, or when this process dies.
    """

    def __init__(self, config: CollectConfig):
        if config.cameras:
            raise ValueError("BackgroundPlay simulates without cameras only (a forked process must not render)")
        ctx = multiprocessing.get_context("fork")
        self._start, self._out = ctx.Queue(maxsize=1), ctx.Queue(maxsize=1)
        self._process = ctx.Process(
            target=_play_process,
            args=(config, self._start, self._out, os.getpid()),
            name="spil-collect-play",
            daemon=True,
        )
        self._process.start()

    def episodes(self, first_episode: int, frames_done: int, task_counts: Counter) -> Iterator[PlayEpisode]:
        self._start.put((first_episode, frames_done, task_counts))
        while True:
            try:
                kind, payload = self._out.get(timeout=_POLL_S)
            except queue_module.Empty:
                if not self._process.is_alive():
                    raise RuntimeError(
                        f"the play simulation process died (exit code {self._process.exitcode})"
                    ) from None
                continue
            if kind == "done":
                return
            if kind == "error":
                raise RuntimeError(f"the play simulation process failed:\n{payload}")
            yield payload

    def close(self) -> None:
        if self._process.is_alive():
            self._process.terminate()
        self._process.join(timeout=30)
        for q in (self._start, self._out):
            q.cancel_join_thread()
            q.close()


class Collector:
    """Records play episodes into a :class:`SpilDatasetWriter` (see module doc)."""

    def __init__(self, config: CollectConfig):
        self.config = config
        self.instructions = InstructionTable.default_train()
        self.annotator = StreamAnnotator(config.annotation())

    def write_play_episode(
        self, writer: SpilDatasetWriter, play: PlayEpisode, progress: tqdm | None = None
    ) -> tuple[int, list[dict]]:
        """Write a simulated play episode; returns its episode index in the dataset and its frames."""
        writer.start_play_episode(
            source=play_source(play.scene, self.config.seed, play.episode),
            source_start=0,
            scene=play.scene,
            tasks_started=play.tasks_started,
        )
        frames = play.frames()
        for frame in frames:
            writer.add_frame(frame)
            if progress is not None:
                progress.update(1)
        return writer.end_episode(), frames

    def write_language_episodes(
        self,
        writer: SpilDatasetWriter,
        play_index: int,
        play: PlayEpisode,
        frames: list[dict],
        written: Sequence[schema.LanguageEpisodeRecord] = (),
    ) -> int:
        """Choose the windows to label among the play episode's candidates; write each as a language episode.

        ``written``: the language episodes of this play episode a stopped run already saved (``--resume``
        finishing its group); they must be the first ones chosen, and are not written again.
        """
        rng = annotation_rng(self.config, play.episode)
        rng.bit_generator.state = play.annotation_rng_state  # continue where the candidate search left it
        chosen = self.annotator.choose(play.candidates, play.num_frames, rng)
        for i, cand in enumerate(chosen):
            instruction = self.instructions.sample(cand.task, rng)
            if i < len(written):
                rec = written[i]
                if (rec.task_id, rec.instruction, rec.source_start, rec.source_end) != (
                    cand.task, instruction, cand.start, cand.end
                ):  # fmt: skip
                    raise RuntimeError(
                        f"{self.config.root}: language episode {rec.episode_index} ({rec.task_id!r}, frames "
                        f"{rec.source_start}..{rec.source_end} of play episode {play_index}) is not the window "
                        f"this run chooses ({cand.task!r}, frames {cand.start}..{cand.end}): the dataset was "
                        "written with other options; resume with those, or use another --root"
                    )
                continue
            writer.write_language_episode(
                ({**f, "task": instruction} for f in frames[cand.start : cand.end + 1]),
                task_id=cand.task,
                instruction=instruction,
                source=f"play_episode:{play_index}",
                source_start=cand.start,
                source_end=cand.end,
                scene=play.scene,
            )
        return len(chosen) - len(written)

    def run(self) -> int:
        """Collect until ``frames`` play frames exist; returns the process exit code."""
        cfg = self.config
        shape = lambda n: (n, n, 3)  # noqa: E731
        if cfg.resume:
            check_resumed_collection(cfg.root, cfg.scenes, cfg.seed)
            check_collection_options(cfg.root, cfg)
        # forked before the writer has threads; with cameras, rendering stays in this process
        background = None if cfg.in_process or cfg.cameras else BackgroundPlay(cfg)
        try:
            # a root that cannot take these frames raises here; main() prints its message in one line
            writer = SpilDatasetWriter(
                cfg.repo_id,
                cfg.root,
                use_videos=cfg.use_videos,
                cameras=cfg.cameras,
                resume=cfg.resume,
                static_shape=shape(cfg.static_size),
                gripper_shape=shape(cfg.gripper_size),
                # a play episode and its language episodes are one episode group: checkpoints fall between
                # groups (every --checkpoint-every of them), and --resume finishes a group a stop cut short
                checkpoint_every=cfg.checkpoint_every,
                image_writer_threads=cfg.image_writer_threads,
            )
            with writer:
                if not cfg.resume:
                    write_json_atomic(cfg.root / OPTIONS_FILE, collection_options(cfg))
                unfinished, written = _unfinished_play_episode(cfg.root, writer.resume_report.open_group_start)
                done, task_counts = 0, Counter()
                if cfg.resume:
                    logger.info("resuming %s: %s", cfg.root, writer.resume_report)
                    # the run's state before the unfinished play episode, which is simulated again
                    done, task_counts = _restore_run(cfg.root, self.annotator, unfinished and unfinished.episode_index)
                first = writer.num_play_episodes - (unfinished is not None)
                if background is None:
                    plays = simulate_play(cfg, first, done, task_counts)
                else:
                    plays = background.episodes(first, done, task_counts)
                recorded = done + (0 if unfinished is None else unfinished.num_frames)
                with tqdm(
                    total=cfg.frames,
                    initial=min(recorded, cfg.frames),
                    unit="frame",
                    desc="play frames",
                    dynamic_ncols=True,
                    smoothing=0.1,
                ) as bar:
                    for play in plays:
                        with writer.episode_group():
                            if unfinished is None:
                                play_index, frames = self.write_play_episode(writer, play, bar)
                                self.write_language_episodes(writer, play_index, play, frames)
                            else:  # the stopped run saved this play episode and some of its language episodes
                                self._check_replayed(play, unfinished)
                                frames = play.frames()
                                self.write_language_episodes(writer, unfinished.episode_index, play, frames, written)
                                unfinished = None
                        bar.set_postfix(
                            episodes=writer.num_episodes,
                            lang=writer.num_language_episodes,
                            lang_frac=f"{self.annotator.fraction:.4f}",
                        )
        except DatasetWriteInterrupted as e:
            print(
                f"interrupted ({e}); {cfg.root} holds every finished episode — continue with --resume", file=sys.stderr
            )
            return e.exit_code
        finally:
            if background is not None:
                background.close()
        if writer.num_episodes == writer.resume_report.num_episodes:
            print(f"{cfg.root} already holds {recorded} play frames (--frames {cfg.frames}): nothing to collect")
        else:
            self.report()
        if cfg.push_to_hub:
            push_dataset_to_hub(cfg.repo_id, cfg.root, self.card_facts(), private=cfg.private)
        return 0

    def _check_replayed(self, play: PlayEpisode, record: schema.PlayEpisodeRecord) -> None:
        """The play episode simulated again to finish its group is the one the stopped run saved."""
        want = (play_source(play.scene, self.config.seed, play.episode), play.num_frames, play.tasks_started)
        got = (record.source, record.num_frames, record.tasks_started)
        if want != got:
            raise RuntimeError(
                f"{self.config.root}: play episode {record.episode_index} is {got[0]} with {got[1]} frames and tasks "
                f"{got[2]}, but this run simulates {want[0]} with {want[1]} frames and tasks {want[2]}: resume with "
                "the options of the first run, or use another --root"
            )

    def card_facts(self) -> DatasetCardFacts:
        cfg = self.config
        return DatasetCardFacts(
            source=f"scripted play in the MuJoCo re-creation of CALVIN, scene(s) {', '.join(cfg.scenes)}",
            description=(
                f"Scripted play (lerobot-spil-collect, seed {cfg.seed}) in CALVIN scene(s) "
                f"{', '.join(cfg.scenes)}: {cfg.frames} play frames at {schema.FPS} fps in play episodes of up to "
                f"{cfg.episode_frames} frames. Language fraction {cfg.lang_fraction} of {cfg.lang_window}-frame "
                f"window starts (CALVIN's automatic annotation), measured {self.annotator.fraction:.4f} "
                f"({self.annotator.labelled} language episodes)."
                + ("" if cfg.tasks == TASK_NAMES else f" Play and labels restricted to {', '.join(cfg.tasks)}.")
                + ("" if cfg.cameras else " No camera features: robot_obs and scene_obs only (CALVIN's state setting).")
            ),
            tags=["calvin", "mujoco", "play", *[f"scene-{s}" for s in cfg.scenes]],
        )

    def report(self) -> None:
        a = self.annotator
        demos = schema.count_demonstrations(schema.load_language_records(self.config.root))
        print(
            f"{self.config.root}: {a.window_starts} window starts, {a.labelled} language episodes "
            f"(fraction {a.fraction:.4f}, requested {self.config.lang_fraction}) of {sum(demos.values())} distinct "
            f"demonstrations (overlapping windows of one task count once); per task, episodes/demonstrations: "
            f"{ {t: f'{n}/{demos.get(t, 0)}' for t, n in sorted(a.counts.items())} }"
        )


def parse_args(argv: Sequence[str] | None = None) -> CollectConfig:
    p = argparse.ArgumentParser(
        prog="lerobot-spil-collect",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--scene", default="D", help="scene, or comma-separated scenes used in turn per episode (A,B,C)")
    p.add_argument("--frames", type=int, required=True, help="play frames to record (language copies not counted)")
    p.add_argument("--repo-id", required=True, help="dataset id, e.g. local/calvin_d")
    p.add_argument("--root", type=Path, required=True, help="dataset folder")
    p.add_argument("--lang-fraction", type=float, default=0.01, help="share of annotation window starts labelled")
    p.add_argument("--lang-window", type=int, default=AnnotationConfig.window,
                   help="frames of an annotation window (CALVIN: 64); the task must end in its last 16 frames, so "
                   "a longer window also labels the first motions of tasks the expert takes longer over")  # fmt: skip
    p.add_argument(
        "--tasks",
        default="all",
        help="comma-separated task names to play and label (e.g. open_drawer,close_drawer), or 'all'",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episode-frames", type=int, default=1800,
                   help="frames per play episode (60 s at 30 fps). Each episode starts at CALVIN's evaluation start "
                   "pose, where every LH-MTLC chain starts: shorter episodes give more demonstrations from there "
                   "(Table I's recipe uses 200)")  # fmt: skip
    p.add_argument("--no-videos", action="store_true", help="store the cameras as PNG instead of MP4")
    p.add_argument(
        "--no-cameras",
        action="store_true",
        help="no camera features, nothing rendered: robot_obs + scene_obs only (CALVIN's state setting)",
    )
    p.add_argument("--static-size", type=int, default=200, help="static camera size (CALVIN: 200)")
    p.add_argument("--gripper-size", type=int, default=84, help="gripper camera size (CALVIN: 84)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted collection in --root")
    p.add_argument("--push-to-hub", action="store_true", help="upload with LeRobot's push_to_hub when done")
    p.add_argument("--private", action="store_true", help="with --push-to-hub: a private dataset repo")
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=20,
        help="finalize a loadable checkpoint every N play episodes, each with its language episodes (bounds the "
        "loss on a hard kill; also every 10 min)",
    )
    p.add_argument(
        "--image-writer-threads",
        type=int,
        default=2,
        help="threads writing frames' images in the background (0: in the recording loop)",
    )
    p.add_argument(
        "--in-process",
        action="store_true",
        help="with --no-cameras: simulate in the writing process (by default a second process "
        "simulates the next episode while this one writes)",
    )
    p.add_argument("--action-noise", type=float, default=0.15, help="expert action noise (action units)")
    expert_defaults = ExpertConfig()
    p.add_argument(
        "--block-turn-speed",
        type=float,
        default=expert_defaults.block_turn_speed,
        help="peak yaw rate of the expert's block turns (fraction of 0.05 rad a step); at the default the turns "
        "are too slow for CALVIN's 64-frame annotation window, 1.0 with --block-turn-ramp 8 labels them",
    )
    p.add_argument(
        "--block-turn-ramp",
        type=int,
        default=expert_defaults.block_turn_ramp,
        help="steps of the ramp up and down of that yaw rate",
    )
    defaults = PlayConfig()
    p.add_argument(
        "--pause-prob",
        type=float,
        default=defaults.pause_prob,
        help="probability of a pause (robot still) before a task",
    )
    p.add_argument(
        "--free-motion-prob",
        type=float,
        default=defaults.free_motion_prob,
        help="probability of a free motion through the air before a task",
    )
    p.add_argument(
        "--home-prob",
        type=float,
        default=defaults.home_prob,
        help="probability of a return to CALVIN's evaluation start pose (where every chain starts) before a "
        "task, in place of the free motion",
    )
    args = p.parse_args(argv)
    try:
        play = PlayConfig(
            pause_prob=args.pause_prob,
            free_motion_prob=args.free_motion_prob,
            home_prob=args.home_prob,
            expert=ExpertConfig(
                speed_range=(0.5, 1.0),
                action_noise=args.action_noise,
                path_variation=0.01,
                block_turn_speed=args.block_turn_speed,
                block_turn_ramp=args.block_turn_ramp,
            ),
        )
        return CollectConfig(
            scenes=tuple(args.scene.split(",")),
            frames=args.frames,
            repo_id=args.repo_id,
            root=args.root,
            lang_fraction=args.lang_fraction,
            lang_window=args.lang_window,
            seed=args.seed,
            tasks=TASK_NAMES if args.tasks == "all" else tuple(split_task_list(args.tasks)),
            episode_frames=args.episode_frames,
            use_videos=not args.no_videos,
            cameras=not args.no_cameras,
            static_size=args.static_size,
            gripper_size=args.gripper_size,
            resume=args.resume,
            push_to_hub=args.push_to_hub,
            private=args.private,
            checkpoint_every=args.checkpoint_every,
            image_writer_threads=args.image_writer_threads,
            play=play,
            in_process=args.in_process,
        )
    except ValueError as e:
        p.error(str(e))


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    config = parse_args(argv)
    try:
        return Collector(config).run()
    except (FileExistsError, FileNotFoundError, ValueError, RuntimeError) as e:
        # the writer's and the resume checks' messages say what is wrong and what to do: no traceback
        print(f"lerobot-spil-collect: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
