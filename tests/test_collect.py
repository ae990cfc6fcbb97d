"""Play collector: continuous scripted play, CALVIN-style annotation, language episodes, interruption and resume."""

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from _lerobot_cli import train_tiny_skill_prior
from lerobot_spil.datasets import schema
from lerobot_spil.datasets.annotate import num_window_starts
from lerobot_spil.datasets.collect import PlayConfig, main, parse_args, play_actions, random_start
from lerobot_spil.envs.calvin.expert import ScriptedExpert
from lerobot_spil.envs.calvin.instructions import InstructionTable
from lerobot_spil.envs.calvin.sim import CalvinSim
from lerobot_spil.envs.calvin.tasks import TASK_NAMES, TaskOracle

REPO = "local/collect_test"


def _columns(root: Path, keys: list[str]) -> dict[str, np.ndarray]:
    """Non-image columns of a dataset as numpy arrays (no image decoding)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(REPO, root=root)
    table = ds.hf_dataset.select_columns(keys).with_format("numpy")
    return {k: np.asarray(table[k]) for k in keys}, ds


def test_play_is_a_stream_of_many_tasks():
    """Physics only: a few hundred steps of play hold several different completed tasks."""
    sim = CalvinSim("D", render=False)
    rng = np.random.default_rng(0)
    config = PlayConfig()
    random_start(sim, rng, config.block_jitter)
    expert = ScriptedExpert(sim, config.expert, seed=1)
    counts = Counter()
    actions = play_actions(expert, rng, config, counts)
    oracle, infos = TaskOracle(), [sim.get_info()]
    for _ in range(500):
        sim.step(next(actions))
        infos.append(sim.get_info())
    done = set()
    for a, b in zip(infos[:-1:10], infos[10::10], strict=False):
        done |= oracle.completed(a, b)
    assert sum(counts.values()) >= 3, counts  # several tasks started one after another, not one per episode
    assert len(done) >= 2, done
    assert np.all(np.isfinite(sim.robot_obs()))


def test_play_is_reproducible_from_its_seed():
    def stream(seed: int) -> np.ndarray:
        sim = CalvinSim("D", render=False)
        rng = np.random.default_rng(seed)
        random_start(sim, rng, PlayConfig().block_jitter)
        actions = play_actions(ScriptedExpert(sim, PlayConfig().expert, seed=seed), rng, PlayConfig(), Counter())
        out = []
        for _ in range(150):
            a = next(actions)
            sim.step(a)
            out.append(np.concatenate([a, sim.scene_obs()]))
        return np.array(out)

    a, b, c = stream(4), stream(4), stream(5)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def _task_start_distances(home_prob: float, steps: int = 700) -> np.ndarray:
    """TCP distance (m) from CALVIN's eval start pose each time the play starts a task."""
    from lerobot_spil.envs.calvin.controller import EVAL_START_ROBOT_OBS

    sim = CalvinSim("D", render=False)
    rng = np.random.default_rng(3)
    config = PlayConfig(home_prob=home_prob)
    random_start(sim, rng, config.block_jitter)
    counts = Counter()
    actions = play_actions(ScriptedExpert(sim, config.expert, seed=3), rng, config, counts)
    distances = []
    for _ in range(steps):
        started = sum(counts.values())
        a = next(actions)
        if sum(counts.values()) > started:  # this action is the first of a new task
            distances.append(np.linalg.norm(sim.robot_obs()[:3] - EVAL_START_ROBOT_OBS[:3]))
        sim.step(a)
    return np.array(distances)


def test_play_returns_to_the_eval_start_pose_between_tasks_when_asked():
    """--home-prob 1: tasks start where every LH-MTLC chain starts; the default play starts them anywhere."""
    home, free = _task_start_distances(1.0), _task_start_distances(0.0)
    assert len(home) >= 4 and len(free) >= 4, (home, free)
    assert np.mean(home < 0.03) >= 0.75, home  # a held block (place/stack tasks) skips the return
    assert np.mean(free < 0.03) < 0.5, free


def test_cli_validation():
    with pytest.raises(SystemExit):
        parse_args(["--scene", "E", "--frames", "10", "--repo-id", REPO, "--root", "/tmp/x"])
    with pytest.raises(SystemExit):
        parse_args(["--frames", "10", "--repo-id", REPO, "--root", "/tmp/x", "--lang-fraction", "2"])
    cfg = parse_args(["--scene", "a,B", "--frames", "10", "--repo-id", REPO, "--root", "/tmp/x", "--no-videos"])
    assert cfg.scenes == ("A", "B") and not cfg.use_videos and cfg.lang_fraction == 0.01 and cfg.cameras
    assert not parse_args(["--frames", "10", "--repo-id", REPO, "--root", "/tmp/x", "--no-cameras"]).cameras
    with pytest.raises(SystemExit):  # a window that cannot hold CALVIN's cut (16-31 frames) and end margin (16)
        parse_args(["--frames", "10", "--repo-id", REPO, "--root", "/tmp/x", "--lang-window", "40"])


def test_play_options_reach_the_play_config(capsys):
    base = ["--frames", "10", "--repo-id", REPO, "--root", "/tmp/x"]
    default = parse_args(base).play
    assert (default.pause_prob, default.free_motion_prob, default.home_prob, default.expert.action_noise) == (
        0.25, 0.3, 0.0, 0.15
    )  # fmt: skip
    args = ["--pause-prob", "0", "--free-motion-prob", "0.5", "--home-prob", "0.8", "--action-noise", "0.05"]
    cfg = parse_args([*base, *args]).play
    assert (cfg.pause_prob, cfg.free_motion_prob, cfg.home_prob, cfg.expert.action_noise) == (0.0, 0.5, 0.8, 0.05)
    with pytest.raises(SystemExit):
        parse_args([*base, "--pause-prob", "1.5"])
    assert "PlayConfig.pause_prob must be in [0, 1], got 1.5" in capsys.readouterr().err


def test_tasks_option_restricts_play_and_is_validated(capsys):
    """``--tasks``: play carries out only the named tasks (physics only), and a bad name is a clear error."""
    cfg = parse_args(["--frames", "10", "--repo-id", REPO, "--root", "/tmp/x", "--tasks", "open_drawer, close_drawer"])
    assert cfg.tasks == ("open_drawer", "close_drawer")
    assert parse_args(["--frames", "10", "--repo-id", REPO, "--root", "/tmp/x"]).tasks == TASK_NAMES
    with pytest.raises(SystemExit):
        parse_args(["--frames", "10", "--repo-id", REPO, "--root", "/tmp/x", "--tasks", "open_drawer,open_door"])
    err = capsys.readouterr().err
    assert "open_door" in err and "close_drawer" in err and "turn_on_led" in err  # names the bad one, lists the valid

    sim = CalvinSim("D", render=False)
    rng = np.random.default_rng(2)
    config = PlayConfig()
    random_start(sim, rng, config.block_jitter)
    counts = Counter()
    actions = play_actions(ScriptedExpert(sim, config.expert, seed=2), rng, config, counts, cfg.tasks)
    oracle, infos, scene = TaskOracle(), [sim.get_info()], [sim.scene_obs()]
    for _ in range(600):
        sim.step(next(actions))
        infos.append(sim.get_info())
        scene.append(sim.scene_obs())
    done = set()
    for a, b in zip(infos[:-60:30], infos[60::30], strict=False):
        done |= oracle.completed(a, b)
    scene = np.array(scene)
    assert set(counts) == {"open_drawer", "close_drawer"} and min(counts.values()) >= 2, counts  # they alternate
    assert done == {"open_drawer", "close_drawer"}, done
    # nothing else in the scene moved: slider, button, switch, lights and blocks stay where they were
    still = np.delete(scene, 1, axis=1)  # scene_obs[1] is the drawer
    assert np.abs(still - still[0]).max() < 0.01, np.abs(still - still[0]).max(0)


@pytest.mark.slow
def test_collector_labels_only_the_requested_tasks(tmp_path):
    """The collector with ``--tasks``: every language episode is one of them; the card says so."""
    root = tmp_path / "play"
    assert main(["--scene", "D", "--frames", "600", "--episode-frames", "300", "--tasks", "open_drawer,close_drawer",
                 "--repo-id", REPO, "--root", str(root), "--lang-fraction", "0.1", "--no-videos",
                 "--static-size", "16", "--gripper-size", "16", "--seed", "1"]) == 0  # fmt: skip
    language = schema.load_language_records(root)
    assert len(language) >= 10 and {r.task_id for r in language} == {"open_drawer", "close_drawer"}


@pytest.mark.slow
def test_collector_checkpoints_between_play_groups(tmp_path, monkeypatch):
    """``--checkpoint-every N`` counts play episodes: each checkpoint holds N more play episodes and all of their
    language episodes (so a hard kill rolls back to a whole group), not one per saved language episode."""
    from lerobot_spil.datasets.writer import SpilDatasetWriter

    seen: list[tuple[int, int]] = []
    original = SpilDatasetWriter._checkpoint

    def checkpoint(self, reopen):
        if reopen:  # not the final one of close()
            seen.append((self.num_play_episodes, self.num_language_episodes))
        original(self, reopen)

    monkeypatch.setattr(SpilDatasetWriter, "_checkpoint", checkpoint)
    root = tmp_path / "play"
    assert main(["--scene", "D", "--frames", "600", "--episode-frames", "100", "--tasks", "open_drawer,close_drawer",
                 "--repo-id", REPO, "--root", str(root), "--lang-fraction", "0.1", "--no-cameras",
                 "--checkpoint-every", "2", "--seed", "1"]) == 0  # fmt: skip
    play = schema.load_play_records(root)
    language = schema.load_language_records(root)
    assert len(play) == 6 and len(language) >= 6, (len(play), len(language))
    assert [p for p, _ in seen] == [2, 4, 6], seen
    for p, n in seen:  # every language episode of the first p play episodes, none of a later one
        firsts = {f"play_episode:{r.episode_index}" for r in play[:p]}
        assert n == sum(r.source in firsts for r in language), (p, n)


def test_stopped_and_resumed_collection_writes_what_an_uninterrupted_one_writes(tmp_path, monkeypatch):
    """Stops anywhere (inside a play episode, between a play episode's language episodes, while ``--resume``
    finishes such a group), each followed by ``--resume``, end with the dataset of an uninterrupted run: the
    same play and language records and the same frames. A stop is the writer's DatasetWriteInterrupted, raised
    where a signal would raise it (between two frames)."""
    from lerobot_spil.datasets.writer import DatasetWriteInterrupted, SpilDatasetWriter

    args = ["--scene", "D", "--frames", "900", "--episode-frames", "150", "--repo-id", REPO, "--lang-fraction",
            "0.05", "--no-cameras", "--checkpoint-every", "2", "--seed", "2"]  # fmt: skip
    reference = tmp_path / "reference"
    assert main([*args, "--root", str(reference)]) == 0
    ref_play, ref_lang = schema.load_play_records(reference), schema.load_language_records(reference)
    assert all(r.tasks_started for r in ref_play) and len(ref_play) == 6
    # the 2nd language episode of a play episode with at least 2: where the first stop cuts its group
    by_source = Counter(r.source for r in ref_lang)
    target = next(
        r
        for r in ref_lang
        if by_source[r.source] >= 2
        and r.source_start != min(x.source_start for x in ref_lang if x.source == r.source)
        and r.source != "play_episode:0"
    )
    records = sorted([*ref_play, *ref_lang], key=lambda r: r.episode_index)
    frames_before = sum(r.source_end - r.source_start + 1 for r in records if r.episode_index < target.episode_index)

    original = SpilDatasetWriter.add_frame
    stop_at = {"call": 0, "at": None}

    def add_frame(self, frame):
        stop_at["call"] += 1
        if stop_at["call"] == stop_at["at"]:
            raise DatasetWriteInterrupted(signal.SIGTERM)
        original(self, frame)

    monkeypatch.setattr(SpilDatasetWriter, "add_frame", add_frame)
    root = tmp_path / "stopped"
    # 1: inside the group of target's play episode, after its first language episode was saved
    # 2: while --resume finishes that group; 3: inside a later play episode; then run to the end
    for at, resume in ((frames_before + 5, False), (3, True), (200, True), (None, True)):
        stop_at.update(call=0, at=at)
        code = main([*args, "--root", str(root), *(["--resume"] if resume else [])])
        assert code == (0 if at is None else 128 + signal.SIGTERM), (at, code)
        if at == frames_before + 5:
            source = target.source
            assert sum(r.source == source for r in schema.load_language_records(root)) < by_source[source]

    assert schema.load_play_records(root) == ref_play
    assert schema.load_language_records(root) == ref_lang
    keys = [schema.STATE, schema.ENV_STATE, schema.ACTION, schema.ABS_ACTION, "episode_index", "task_index"]
    got, got_ds = _columns(root, keys)
    want, want_ds = _columns(reference, keys)
    for key in keys:
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    assert got_ds.meta.tasks.equals(want_ds.meta.tasks)


def _replayed_oracle(sim: CalvinSim, oracle: TaskOracle, states: np.ndarray, env_states: np.ndarray) -> set[str]:
    """Tasks the oracle sees between the first and last stored frame, re-created in the sim from robot_obs and
    scene_obs (contacts recomputed by the physics)."""
    sim.reset(states[0].astype(np.float64), env_states[0].astype(np.float64))
    start = sim.get_info()
    sim.reset(states[-1].astype(np.float64), env_states[-1].astype(np.float64))
    return oracle.completed(start, sim.get_info())


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_collected_dataset_labels_its_windows_and_trains(tmp_path):
    root = tmp_path / "play"
    frames, episode_frames, fraction = 2000, 500, 0.01
    assert main(["--scene", "D", "--frames", str(frames), "--episode-frames", str(episode_frames),
                 "--repo-id", REPO, "--root", str(root), "--lang-fraction", str(fraction), "--no-videos",
                 "--static-size", "48", "--gripper-size", "32", "--seed", "3"]) == 0  # fmt: skip
    play = schema.load_play_records(root)
    language = schema.load_language_records(root)
    assert [r.source_end - r.source_start + 1 for r in play] == [episode_frames] * (frames // episode_frames)
    starts = sum(num_window_starts(r.source_end - r.source_start + 1, 64) for r in play)
    # the requested share of window starts is labelled (the budget rounds to whole windows)
    assert len(language) == round(fraction * starts), (len(language), starts)

    cols, ds = _columns(root, ["episode_index", "frame_index", schema.STATE, schema.ENV_STATE, "task_index"])
    assert ds.meta.total_episodes == len(play) + len(language)
    assert ds.meta.total_frames == frames + sum(r.source_end - r.source_start + 1 for r in language)
    tasks = ds.meta.tasks  # task string -> index table
    index_of = {t: int(i) for t, i in zip(tasks.index, tasks["task_index"], strict=True)}
    train = InstructionTable.default_train()
    sim, oracle = CalvinSim("D", render=False), TaskOracle()
    verified = exact = 0
    for rec in language:
        sel = cols["episode_index"] == rec.episode_index
        src = cols["episode_index"] == int(rec.source.split(":")[1])
        src_frames = np.flatnonzero(src)[rec.source_start : rec.source_end + 1]
        # a language episode is a verbatim copy of its play window, with the instruction as its task
        np.testing.assert_array_equal(cols[schema.STATE][sel], cols[schema.STATE][src_frames])
        np.testing.assert_array_equal(cols[schema.ENV_STATE][sel], cols[schema.ENV_STATE][src_frames])
        assert rec.instruction in train.sentences(rec.task_id)
        assert np.all(cols["task_index"][sel] == index_of[rec.instruction])
        assert rec.source_end - rec.source_start + 1 <= 64
        # the oracle, re-run on the stored states of the window, sees the labelled task. (A reset re-creates
        # the stored poses and lets the physics settle one step, so a block resting on an edge may touch
        # one surface more than it did: a few contact-based checks can differ from the recording.)
        done = _replayed_oracle(sim, oracle, cols[schema.STATE][sel], cols[schema.ENV_STATE][sel])
        verified += rec.task_id in done
        exact += done == {rec.task_id}
    assert verified >= 0.9 * len(language), (verified, len(language))
    assert exact >= 0.8 * len(language), (exact, len(language))
    assert np.all(
        cols["task_index"][np.isin(cols["episode_index"], [r.episode_index for r in play])]
        == index_of[schema.NO_INSTRUCTION]
    )

    # the dataset trains under the real lerobot-train (stage 1)
    train_tiny_skill_prior(REPO, root, tmp_path / "train", steps=3)


def _collector_cmd(root: Path, frames: int, resume: bool = False) -> list[str]:
    cmd = [sys.executable, "-m", "lerobot_spil.datasets.collect", "--scene", "D", "--frames", str(frames),
           "--episode-frames", "80", "--repo-id", REPO, "--root", str(root), "--lang-fraction", "0.03",
           "--static-size", "32", "--gripper-size", "32", "--checkpoint-every", "1", "--seed", "5"]  # fmt: skip
    return cmd + (["--resume"] if resume else [])


def _wait_for_play_episodes(root: Path, n: int, proc: subprocess.Popen, timeout: float = 300) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"collector ended early:\n{proc.stderr.read()[-3000:]}"
        if len(schema.load_play_records(root)) >= n:
            return
        time.sleep(0.5)
    raise AssertionError(f"no {n} play episodes after {timeout} s")


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_killed_collector_leaves_a_loadable_dataset_and_resumes(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "play"
    env = {**os.environ, "MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    total = 480

    # SIGTERM: the writer finishes what it is saving and finalizes; every finished episode loads
    proc = subprocess.Popen(_collector_cmd(root, total), env=env, stderr=subprocess.PIPE, text=True)
    _wait_for_play_episodes(root, 2, proc)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=300) == 128 + signal.SIGTERM
    ds = LeRobotDataset(REPO, root=root)
    kept = ds.meta.total_episodes
    assert kept >= 2 and len(schema.load_play_records(root)) + len(schema.load_language_records(root)) == kept
    first_frames = ds.meta.total_frames

    # SIGKILL mid-run: --resume rolls back to the last checkpoint and continues to the requested frames
    proc = subprocess.Popen(_collector_cmd(root, total, resume=True), env=env, stderr=subprocess.PIPE, text=True)
    _wait_for_play_episodes(root, len(schema.load_play_records(root)) + 1, proc)
    proc.kill()
    proc.wait(timeout=60)
    done = subprocess.run(
        _collector_cmd(root, total, resume=True), env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-3000:]
    ds = LeRobotDataset(REPO, root=root)
    play = schema.load_play_records(root)
    assert sum(r.source_end - r.source_start + 1 for r in play) == total
    assert [r.source for r in play] == [f"mujoco:D:seed=5:episode={k}" for k in range(len(play))]
    assert ds.meta.total_frames > first_frames
    assert ds.meta.total_episodes == len(play) + len(schema.load_language_records(root))
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["total_episodes"] == ds.meta.total_episodes


@pytest.mark.slow
def test_slow_tasks_get_labelled_by_a_longer_window_or_a_quicker_turn(tmp_path):
    """At the expert's default yaw rate a block turn takes more frames than CALVIN's 64-frame window's cut part
    holds: that window labels no rotation, and ``--lang-window 96`` does, with windows up to 96 frames that still
    end with the task (the same play: the window changes only the annotation). With ``--block-turn-speed 1.0
    --block-turn-ramp 8`` the turn fits, and the 64-frame window labels it."""
    common = ["--scene", "D", "--frames", "1200", "--episode-frames", "200", "--no-cameras", "--repo-id", REPO,
              "--lang-fraction", "0.1", "--seed", "0", "--tasks", "rotate_red_block_right,rotate_blue_block_left,"
              "rotate_pink_block_right,open_drawer"]  # fmt: skip
    quick, short, long = tmp_path / "quick", tmp_path / "w64", tmp_path / "w96"
    assert main([*common, "--root", str(quick), "--block-turn-speed", "1.0", "--block-turn-ramp", "8"]) == 0
    assert main([*common, "--root", str(short)]) == 0
    assert main([*common, "--root", str(long), "--lang-window", "96"]) == 0
    (a, _), (b, _) = (_columns(r, [schema.STATE, schema.ACTION, "episode_index"]) for r in (short, long))
    play_a, play_b = ([p.episode_index for p in schema.load_play_records(r)] for r in (short, long))
    assert len(play_a) == len(play_b) == 6
    for key in (schema.STATE, schema.ACTION):  # the play episodes, frame for frame the same
        np.testing.assert_array_equal(a[key][np.isin(a["episode_index"], play_a)],
                                      b[key][np.isin(b["episode_index"], play_b)])  # fmt: skip
    rotations = [[r for r in schema.load_language_records(root) if r.task_id.startswith("rotate")]
                 for root in (quick, short, long)]  # fmt: skip
    assert len(rotations[0]) >= 3 and all(r.source_end - r.source_start + 1 <= 64 for r in rotations[0])
    assert not rotations[1], [(r.task_id, r.source_start, r.source_end) for r in rotations[1]]
    assert len(rotations[2]) >= 3
    assert all(64 < r.source_end - r.source_start + 1 <= 96 for r in rotations[2])
    options = json.loads((long / "meta" / "spil_collect_options.json").read_text())
    assert options["lang_window"] == 96 and options["play"]["expert"]["block_turn_speed"] == 0.3


@pytest.mark.slow
def test_no_cameras_collects_the_same_play_without_images(tmp_path, capsys):
    """``--no-cameras``: the schema without image features, the same play and language episodes as with cameras
    (same seed), and ``--resume`` refuses to mix the two kinds with a message naming the flag."""
    blind, seeing = tmp_path / "blind", tmp_path / "seeing"
    common = ["--scene", "D", "--frames", "200", "--episode-frames", "100", "--repo-id", REPO, "--lang-fraction",
              "0.05", "--seed", "2", "--static-size", "16", "--gripper-size", "16", "--no-videos"]  # fmt: skip
    assert main([*common, "--root", str(blind), "--no-cameras"]) == 0
    report = capsys.readouterr().out
    assert main([*common, "--root", str(seeing)]) == 0
    keys = [schema.STATE, schema.ENV_STATE, schema.ACTION, "episode_index", "task_index"]
    (a, ds_a), (b, ds_b) = _columns(blind, keys), _columns(seeing, keys)
    assert not ds_a.meta.camera_keys and set(ds_b.meta.camera_keys) == set(schema.CAMERA_KEYS)
    for key in keys:  # rendering changes nothing in the play: frame for frame the same states and actions
        np.testing.assert_array_equal(a[key], b[key])
    records = schema.load_language_records(blind)
    assert records and records == schema.load_language_records(seeing)
    # the summary says how many different demonstrations the language episodes hold, per task
    demos = schema.count_demonstrations(records)
    assert f"{len(records)} language episodes" in report
    assert f"of {sum(demos.values())} distinct demonstrations" in report
    task, n = sorted(Counter(r.task_id for r in records).items())[0]
    assert f"'{task}': '{n}/{demos[task]}'" in report
    assert "No camera features" in _card_description(["--no-cameras"])
    assert "No camera features" not in _card_description([])

    capsys.readouterr()
    assert main([*common, "--root", str(blind), "--resume"]) == 1
    assert "has no camera features" in capsys.readouterr().err
    assert main([*common, "--root", str(seeing), "--resume", "--no-cameras"]) == 1
    assert "has camera features" in capsys.readouterr().err
    assert main([*common, "--frames", "300", "--root", str(blind), "--resume", "--no-cameras"]) == 0
    assert len(schema.load_play_records(blind)) == 3


def _card_description(flags: list[str]) -> str:
    from lerobot_spil.datasets.collect import Collector

    config = parse_args(["--frames", "1", "--repo-id", REPO, "--root", "/tmp/x", *flags])
    return Collector(config).card_facts().description
