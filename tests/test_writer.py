"""SpilDatasetWriter: episodes and records, interruption by SIGTERM/SIGKILL in a subprocess, resume, hub push."""

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_spil.datasets import schema
from lerobot_spil.datasets.hub_card import DatasetCardFacts, build_dataset_card, push_dataset_to_hub
from lerobot_spil.datasets.schema import NO_INSTRUCTION, make_frame
from lerobot_spil.datasets.writer import DatasetWriteInterrupted, SpilDatasetWriter

REPO = "local/writer_test"


def frame(i: int) -> dict:
    """A frame whose every value encodes ``i`` (images too), so a read-back can be checked exactly."""
    rng = np.random.default_rng(i)
    return make_frame(
        rgb_static=rng.integers(0, 256, (200, 200, 3), dtype=np.uint8),
        rgb_gripper=rng.integers(0, 256, (84, 84, 3), dtype=np.uint8),
        robot_obs=np.full(15, i, np.float32),
        scene_obs=np.full(24, -i, np.float32),
        rel_action=np.linspace(-1, 1, 7) * (i % 3),
        abs_action=np.arange(7) + i,
        task=NO_INSTRUCTION,
    )


def assert_frame(item: dict, i: int) -> None:
    expected = frame(i)
    assert float(item[schema.STATE][0]) == i
    assert float(item[schema.ENV_STATE][0]) == -i
    np.testing.assert_allclose(item[schema.ABS_ACTION].numpy(), expected[schema.ABS_ACTION])
    static = (item[schema.STATIC_IMAGE].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8)
    np.testing.assert_array_equal(static, expected[schema.STATIC_IMAGE])  # PNG: lossless


def test_play_and_language_episodes_with_records(tmp_path):
    root = tmp_path / "ds"
    with SpilDatasetWriter(REPO, root, use_videos=False, checkpoint_every=2) as w:
        for e in range(3):
            w.start_play_episode("unit", source_start=100 * e, scene="D")
            for i in range(4):
                w.add_frame(frame(10 * e + i))
            assert w.end_episode() == e
        w.write_language_episode(
            (frame(10 + i) for i in range(2, 4)), "open_drawer", "open the drawer", "play_episode:1", 2, 3, "D", 7
        )
        assert w.num_play_episodes == 3 and w.num_language_episodes == 1

    ds = LeRobotDataset(REPO, root=root)
    assert ds.num_episodes == 4 and ds.num_frames == 14
    for e in range(3):
        for i in range(4):
            item = ds[4 * e + i]
            assert item["task"] == NO_INSTRUCTION and int(item["episode_index"]) == e
            assert_frame(item, 10 * e + i)
    for j, i in enumerate(range(12, 14)):
        assert ds[i]["task"] == "open the drawer"
        assert_frame(ds[i], 10 + 2 + j)
    play = schema.load_play_records(root)
    assert [(r.episode_index, r.source_start, r.source_end, r.scene) for r in play] == [
        (0, 0, 3, "D"), (1, 100, 103, "D"), (2, 200, 203, "D")
    ]  # fmt: skip
    (lang,) = schema.load_language_records(root)
    assert (lang.episode_index, lang.task_id, lang.instruction, lang.source_start, lang.source_end) == (
        3, "open_drawer", "open the drawer", 2, 3
    )  # fmt: skip
    assert lang.annotation_index == 7

    with SpilDatasetWriter(REPO, root, use_videos=False, resume=True) as w:
        r = w.resume_report
        assert (r.num_episodes, r.num_frames, r.num_play_episodes, r.num_language_episodes) == (4, 14, 3, 1)
        assert r.rolled_back_episodes == 0
        w.start_play_episode("unit", 300)
        w.add_frame(frame(99))
        assert w.end_episode() == 4
    ds = LeRobotDataset(REPO, root=root)
    assert ds.num_episodes == 5
    assert_frame(ds[14], 99)


def test_bad_use_is_rejected_with_clear_messages(tmp_path):
    root = tmp_path / "ds"
    with SpilDatasetWriter(REPO, root, use_videos=False) as w:
        w.start_language_episode("open_drawer", "open the drawer", "calvin:training", 10, 12)
        w.add_frame(frame(0))
        with pytest.raises(ValueError, match=r"has 1 frames, expected 3"):
            w.end_episode()
        with pytest.raises(ValueError, match=r"has task 'close the drawer', expected 'open the drawer'"):
            w.add_frame({**frame(1), "task": "close the drawer"})
        with pytest.raises(RuntimeError, match="still open"):
            w.start_play_episode("unit")
        w.discard_episode()
        with pytest.raises(ValueError, match="instruction"):
            w.start_language_episode("open_drawer", NO_INSTRUCTION, "x", 0, 1)
    with pytest.raises(FileExistsError, match="resume"):
        SpilDatasetWriter(REPO, root, use_videos=False)
    with pytest.raises(ValueError, match=r"observation.images.static.*expected \('video'"):
        SpilDatasetWriter(REPO, root, use_videos=True, resume=True)


def blind(frame_: dict) -> dict:
    """The frame without its camera images (a dataset of CALVIN's state setting)."""
    return {k: v for k, v in frame_.items() if k not in schema.CAMERA_KEYS}


def test_dataset_without_cameras_and_resume_refuses_the_other_kind(tmp_path):
    root, cams = tmp_path / "blind", tmp_path / "cams"
    with SpilDatasetWriter(REPO, root, cameras=False, checkpoint_every=1) as w:
        w.start_play_episode("unit", scene="D")
        for i in range(4):
            w.add_frame(blind(frame(i)))
        w.end_episode()
        w.write_language_episode((blind(frame(i)) for i in (1, 2)), "open_drawer", "open the drawer",
                                 "play_episode:0", 1, 2, "D")  # fmt: skip
        w.start_play_episode("unit")
        with pytest.raises(ValueError, match="has camera images, but this dataset was created without cameras"):
            w.add_frame(frame(5))
        w.discard_episode()
    ds = LeRobotDataset(REPO, root=root)
    assert ds.num_episodes == 2 and ds.num_frames == 6 and not ds.meta.camera_keys
    assert set(ds.meta.features) >= {schema.STATE, schema.ENV_STATE, schema.ACTION, schema.ABS_ACTION}
    assert float(ds[5][schema.STATE][0]) == 2 and ds[5]["task"] == "open the drawer"
    assert not (root / "videos").exists()

    # resuming with the other choice is refused before anything is written, naming what the dataset holds
    with pytest.raises(ValueError, match=r"has no camera features .*--no-cameras.*cannot add camera frames"):
        SpilDatasetWriter(REPO, root, use_videos=False, resume=True)
    with SpilDatasetWriter(REPO, cams, use_videos=False) as w:
        w.start_play_episode("unit")
        w.add_frame(frame(0))
        with pytest.raises(ValueError, match="has no camera images, but this dataset has cameras"):
            w.add_frame(blind(frame(1)))
        w.end_episode()
    with pytest.raises(
        ValueError,
        match=r"has camera features \(observation.images.static, observation.images."
        r"gripper\); cannot add frames without cameras",
    ):
        SpilDatasetWriter(REPO, cams, cameras=False, resume=True)
    with SpilDatasetWriter(REPO, root, cameras=False, resume=True) as w:  # the same choice resumes
        assert w.num_episodes == 2
        w.start_play_episode("unit")
        w.add_frame(blind(frame(7)))
        w.end_episode()
    assert LeRobotDataset(REPO, root=root).num_frames == 7


def test_lean_episode_save_writes_the_same_rows(tmp_path):
    """The writer skips LeRobot's no-op image embedding and the content hash of the episode table: the parquet
    rows are those of LeRobot's plain save_episode."""
    import pyarrow.parquet as pq

    from lerobot_spil.datasets import writer as writer_module

    roots = {}
    for lean in (True, False):
        root = roots[lean] = tmp_path / f"lean_{lean}"
        dataset = LeRobotDataset.create(REPO, schema.FPS, schema.dataset_features(cameras=False), root=root,
                                        use_videos=False)  # fmt: skip
        for i in range(5):
            dataset.add_frame(blind(frame(i)))
        if lean:
            with writer_module._lean_episode_tables():
                dataset.save_episode()
        else:
            dataset.save_episode()
        dataset.finalize()
    lean, plain = (pq.read_table(next((roots[k] / "data").rglob("*.parquet"))) for k in (True, False))
    assert lean.equals(plain) and lean.num_rows == 5
    from lerobot.datasets import dataset_writer

    assert dataset_writer.embed_images.__module__ == "lerobot.datasets.io_utils"  # put back after the save


def test_exception_in_loop_drops_open_episode_and_keeps_saved_ones(tmp_path):
    root = tmp_path / "ds"
    with (
        pytest.raises(RuntimeError, match="corrupt source"),
        SpilDatasetWriter(REPO, root, use_videos=False, checkpoint_every=100) as w,
    ):
        for e in range(2):
            w.start_play_episode("unit", 10 * e)
            for i in range(3):
                w.add_frame(frame(i))
            w.end_episode()
        w.start_play_episode("unit", 20)
        w.add_frame(frame(5))
        raise RuntimeError("corrupt source")
    ds = LeRobotDataset(REPO, root=root)
    assert ds.num_episodes == 2 and ds.num_frames == 6
    assert not (root / "images").exists()
    assert len(schema.load_play_records(root)) == 2


def _state_frame(i: int) -> dict:
    return {k: v for k, v in frame(i).items() if k not in (schema.STATIC_IMAGE, schema.GRIPPER_IMAGE)}


def _write_group(w: SpilDatasetWriter, play_start: int, n_language: int, fail_after: int | None = None) -> None:
    """A play episode and ``n_language`` language episodes copying it; raises after ``fail_after`` of those."""
    with w.episode_group():
        w.start_play_episode("unit", play_start)
        for i in range(4):
            w.add_frame(_state_frame(i))
        index = w.end_episode()
        for k in range(n_language):
            if k == fail_after:
                raise RuntimeError("disk full")
            w.write_language_episode([_state_frame(i) for i in range(2)], "open_drawer", "open the drawer",
                                     f"play_episode:{index}", 0, 1)  # fmt: skip


def test_episode_groups_count_as_one_and_a_stop_inside_one_is_recorded(tmp_path):
    """``checkpoint_every`` counts whole groups, checkpoints never cut one, and a group left by an exception keeps
    its saved episodes and is reported (``open_group_start``) to the next writer, which continues it."""
    root = tmp_path / "ds"
    checkpoints = []
    with SpilDatasetWriter(REPO, root, cameras=False, checkpoint_every=2) as w:
        original = w._checkpoint
        w._checkpoint = lambda reopen: (checkpoints.append(w.num_episodes), original(reopen))
        for g in range(4):
            _write_group(w, 10 * g, n_language=3)
        assert checkpoints == [8, 16]  # after groups 2 and 4 (4 episodes each), never between a group's episodes
        with pytest.raises(RuntimeError, match="disk full"):
            _write_group(w, 50, n_language=3, fail_after=1)
        w._checkpoint = original
    assert LeRobotDataset(REPO, root=root).num_episodes == 18  # nothing saved is lost

    w = SpilDatasetWriter(REPO, root, cameras=False, resume=True)
    assert w.resume_report.open_group_start == 16 and "unfinished" in str(w.resume_report)
    # a stop while finishing it: still the same unfinished group
    with pytest.raises(DatasetWriteInterrupted), w.episode_group():
        w.write_language_episode([_state_frame(0), _state_frame(1)], "open_drawer", "open the drawer",
                                 "play_episode:16", 0, 1)  # fmt: skip
        raise DatasetWriteInterrupted(signal.SIGTERM)
    w.close(interrupted=True)
    w = SpilDatasetWriter(REPO, root, cameras=False, resume=True)
    assert w.resume_report.open_group_start == 16 and w.num_episodes == 19
    with w.episode_group():
        w.write_language_episode([_state_frame(0), _state_frame(1)], "open_drawer", "open the drawer",
                                 "play_episode:16", 0, 1)  # fmt: skip
    with pytest.raises(KeyError), w.episode_group():  # a group stopped before it saved anything leaves no trace
        w.start_play_episode("unit", 60)
        w.add_frame(_state_frame(0))
        raise KeyError("stop")
    w.close()
    w = SpilDatasetWriter(REPO, root, cameras=False, resume=True)
    assert w.resume_report.open_group_start is None and w.num_episodes == 20
    w.close()


def test_writer_dropped_without_close_still_finalizes(tmp_path):
    import gc

    root = tmp_path / "ds"
    w = SpilDatasetWriter(REPO, root, use_videos=False, handle_signals=False)
    w.start_play_episode("unit")
    w.add_frame(frame(3))
    w.end_episode()
    del w
    gc.collect()
    assert LeRobotDataset(REPO, root=root).num_episodes == 1
    with SpilDatasetWriter(REPO, root, use_videos=False, resume=True) as w:  # nothing to roll back
        assert (w.num_episodes, w.resume_report.rolled_back_episodes) == (1, 0)


CHILD = textwrap.dedent(
    """
    import sys, time
    sys.path.insert(0, {tests!r})
    from test_writer import frame
    from lerobot_spil.datasets.writer import SpilDatasetWriter, DatasetWriteInterrupted
    resume = sys.argv[2] == "resume"
    try:
        with SpilDatasetWriter("local/writer_test", sys.argv[1], use_videos=sys.argv[4] == "video", resume=resume,
                               checkpoint_every=int(sys.argv[3])) as w:
            start = w.num_episodes
            for e in range(start, start + 100):
                w.start_play_episode("unit", 10 * e)
                w.add_frame(frame(e)); w.add_frame(frame(e + 1))
                print("mid", e, flush=True)
                if e >= start + 3:
                    time.sleep(60)  # the parent signals us here, inside an open episode
                w.add_frame(frame(e + 2))
                w.end_episode()
    except DatasetWriteInterrupted as e:
        sys.exit(e.exit_code)
    """
)


def run_child_until(root: Path, mode: str, checkpoint_every: int, sig: int, cameras: str = "png") -> int:
    code = CHILD.format(tests=str(Path(__file__).parent))
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(root), mode, str(checkpoint_every), cameras],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "HF_HUB_OFFLINE": "1"},
    )
    seen = 0
    for line in proc.stdout:
        seen += line.startswith("mid")
        if seen == 4:  # 3 episodes of this run saved, the 4th open with 2 frames
            proc.send_signal(sig)
            break
    return proc.wait(timeout=120)


@pytest.mark.timeout(300)
def test_sigterm_finalizes_finished_episodes_and_resume_continues(tmp_path):
    root = tmp_path / "ds"
    assert run_child_until(root, "new", checkpoint_every=1000, sig=signal.SIGTERM) == 128 + signal.SIGTERM
    ds = LeRobotDataset(REPO, root=root)  # loads without any repair
    assert ds.num_episodes == 3 and ds.num_frames == 9
    assert_frame(ds[8], 2 + 2)
    assert not (root / "images").exists()

    with SpilDatasetWriter(REPO, root, use_videos=False, resume=True) as w:
        assert (w.resume_report.num_episodes, w.resume_report.rolled_back_episodes) == (3, 0)
        w.start_play_episode("unit", 30)
        w.add_frame(frame(3))
        w.end_episode()
    ds = LeRobotDataset(REPO, root=root)
    assert ds.num_episodes == 4
    assert [r.source_start for r in schema.load_play_records(root)] == [0, 10, 20, 30]
    assert_frame(ds[9], 3)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("cameras", ["png", "video"])
def test_sigkill_rolls_back_to_last_checkpoint_on_resume(tmp_path, cameras):
    root = tmp_path / "ds"
    use_videos = cameras == "video"
    assert run_child_until(root, "new", checkpoint_every=2, sig=signal.SIGKILL, cameras=cameras) == -signal.SIGKILL
    # Episodes 0, 1 are checkpointed; episode 2 was saved after it into a parquet file without footer.
    info = json.loads((root / "meta/info.json").read_text())
    assert info["total_episodes"] == 3
    with SpilDatasetWriter(REPO, root, use_videos=use_videos, resume=True) as w:
        report = w.resume_report
        assert (report.num_episodes, report.rolled_back_episodes, report.dropped_records) == (2, 1, 1)
        w.start_play_episode("unit", 20)
        for i in range(3):
            w.add_frame(frame(2 + i))
        w.end_episode()
    ds = LeRobotDataset(REPO, root=root)
    assert ds.num_episodes == 3 and ds.num_frames == 9
    assert [r.episode_index for r in schema.load_play_records(root)] == [0, 1, 2]
    for i in range(3):
        if use_videos:  # lossy: the frame must be closest to the frame written there
            assert float(ds[6 + i][schema.STATE][0]) == 2 + i
            static = (ds[6 + i][schema.STATIC_IMAGE].numpy().transpose(1, 2, 0) * 255).astype(float)
            errors = [np.abs(static - frame(j)[schema.STATIC_IMAGE]).mean() for j in range(6)]
            assert int(np.argmin(errors)) == 2 + i
        else:
            assert_frame(ds[6 + i], 2 + i)


def test_sigint_in_process_raises_in_loop(tmp_path):
    root = tmp_path / "ds"
    previous = signal.getsignal(signal.SIGINT)
    with (
        pytest.raises(DatasetWriteInterrupted) as info,
        SpilDatasetWriter(REPO, root, use_videos=False, on_interrupt="save") as w,
    ):
        w.start_play_episode("unit", 0)
        w.add_frame(frame(0))
        os.kill(os.getpid(), signal.SIGINT)
        w.add_frame(frame(1))  # not reached: outside a save, the handler raises at once
    assert info.value.exit_code == 130
    ds = LeRobotDataset(REPO, root=root)  # on_interrupt="save" kept the open play episode
    assert ds.num_episodes == 1 and ds.num_frames == 1
    assert signal.getsignal(signal.SIGINT) is previous


def test_push_to_hub_uses_lerobot_upload_with_card(tmp_path, monkeypatch):
    root = tmp_path / "ds"
    with SpilDatasetWriter(REPO, root, use_videos=False) as w:
        w.start_play_episode("unit")
        w.add_frame(frame(0))
        w.end_episode()
    facts = DatasetCardFacts(source="CALVIN task_D_D, training split", url="http://calvin.cs.uni-freiburg.de")
    card = build_dataset_card(REPO, root, facts)
    assert "CALVIN task_D_D, training split" in card.content and NO_INSTRUCTION in card.content
    assert "calvin.cs.uni-freiburg.de" in card.content and "spil" in card.data.tags

    calls = []

    class FakeApi:
        def __getattr__(self, name):
            return lambda *a, **k: calls.append((name, k))

    import lerobot.datasets.lerobot_dataset as lerobot_dataset

    monkeypatch.setattr(lerobot_dataset, "HfApi", FakeApi)
    monkeypatch.setattr(type(card), "push_to_hub", lambda self, **k: calls.append(("card", self.content)))
    push_dataset_to_hub(REPO, root, facts)
    names = [c[0] for c in calls]
    assert names[:2] == ["create_repo", "upload_folder"] and "card" in names
    assert Path(calls[1][1]["folder_path"]) == root
    assert "CALVIN task_D_D, training split" in dict(calls)["card"]
