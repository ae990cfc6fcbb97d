"""lerobot-spil-convert-calvin on a small raw CALVIN split built on disk (tests/_calvin_raw_factory.py)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from _calvin_raw_factory import ANNOTATIONS, SEGMENTS, expected_frame, make_calvin_split, write_frame
from _lerobot_cli import train_tiny_skill_prior
from lerobot_spil.datasets import schema
from lerobot_spil.datasets.calvin_raw import CalvinFormatError, CalvinSplit
from lerobot_spil.datasets.convert_calvin import card_facts, convert_calvin, main, plan_episodes

REPO = "local/calvin_test"
SOURCE = "calvin:task_D_D/training"
# Small split for the corrupt-input tests: segments of 4, 3 and 5 frames, one annotation in the first.
SMALL_SEGMENTS = ((5000, 5003), (5010, 5012), (5020, 5024))
SMALL_ANNOTATIONS = ((5001, 5003, "open_drawer", "open the drawer"),)


def image_of(item, key) -> np.ndarray:
    return (item[key].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8)


def source_ids_in_order() -> list[int]:
    """Frame ids of the converted dataset's rows: play segments, then each annotation's frames."""
    ids = [i for s, e in SEGMENTS for i in range(s, e + 1)]
    return ids + [i for s, e, _, _ in ANNOTATIONS for i in range(s, e + 1)]


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    return make_calvin_split(tmp_path_factory.mktemp("raw") / "task_D_D" / "training")


@pytest.fixture(scope="module")
def png_dataset(raw, tmp_path_factory):
    root = tmp_path_factory.mktemp("png") / "ds"
    rc = main(["--raw-dir", str(raw.path), "--repo-id", REPO, "--root", str(root), "--no-use-videos", "--workers", "2"])
    assert rc == 0
    return root


def test_png_conversion_matches_raw_frame_by_frame(png_dataset):
    ds = LeRobotDataset(REPO, root=png_dataset)
    ids = source_ids_in_order()
    assert ds.num_episodes == len(SEGMENTS) + len(ANNOTATIONS) and ds.num_frames == len(ids)
    sentences = [a[3] for a in ANNOTATIONS]
    for row, frame_id in enumerate(ids):
        item, want = ds[row], expected_frame(frame_id)
        for key, raw_key in ((schema.STATE, "robot_obs"), (schema.ENV_STATE, "scene_obs"),
                             (schema.ACTION, "rel_actions"), (schema.ABS_ACTION, "actions")):  # fmt: skip
            np.testing.assert_array_equal(
                item[key].numpy(), want[raw_key].astype(np.float32), err_msg=f"{key} {frame_id}"
            )
        np.testing.assert_array_equal(image_of(item, schema.STATIC_IMAGE), want["rgb_static"])  # lossless PNG
        np.testing.assert_array_equal(image_of(item, schema.GRIPPER_IMAGE), want["rgb_gripper"])
        episode = int(item["episode_index"])
        expected_task = schema.NO_INSTRUCTION if episode < len(SEGMENTS) else sentences[episode - len(SEGMENTS)]
        assert item["task"] == expected_task, (row, frame_id)

    lengths = [e - s + 1 for s, e in SEGMENTS] + [e - s + 1 for s, e, _, _ in ANNOTATIONS]
    episodes = ds.meta.episodes
    assert list(episodes["length"]) == lengths
    assert list(episodes["dataset_from_index"]) == list(np.cumsum([0, *lengths[:-1]]))
    for ep in range(len(lengths)):
        assert int(ds[int(episodes["dataset_from_index"][ep])]["frame_index"]) == 0


def test_records_name_source_frames_scene_and_task(png_dataset):
    play = schema.load_play_records(png_dataset)
    assert [(r.episode_index, r.source, r.source_start, r.source_end, r.scene) for r in play] == [
        (i, SOURCE, s, e, "D") for i, (s, e) in enumerate(SEGMENTS)
    ]
    language = schema.load_language_records(png_dataset)
    assert [(r.episode_index, r.task_id, r.instruction, r.source_start, r.source_end, r.annotation_index, r.scene)
            for r in language] == [
        (len(SEGMENTS) + k, task, sentence, s, e, k, "D") for k, (s, e, task, sentence) in enumerate(ANNOTATIONS)
    ]  # fmt: skip
    # The two overlapping annotations are both kept, each with all of its frames.
    assert language[0].source_end >= language[1].source_start
    assert (png_dataset / "meta" / "calvin_statistics.yaml").is_file()


def test_video_conversion_is_close_and_frames_stay_distinct(raw, tmp_path):
    root = tmp_path / "ds"
    convert_calvin(raw.path, REPO, root, use_videos=True, workers=0, progress=False)
    ds = LeRobotDataset(REPO, root=root)
    ids = source_ids_in_order()
    assert ds.num_frames == len(ids) and ds.meta.video_keys == [schema.STATIC_IMAGE, schema.GRIPPER_IMAGE]
    for row in range(0, len(ids), 7):
        item, want = ds[row], expected_frame(ids[row])
        np.testing.assert_array_equal(item[schema.STATE].numpy(), want["robot_obs"].astype(np.float32))
        for key, raw_key in ((schema.STATIC_IMAGE, "rgb_static"), (schema.GRIPPER_IMAGE, "rgb_gripper")):
            got = image_of(item, key).astype(float)
            err = np.abs(got - want[raw_key]).mean()
            other = np.abs(got - expected_frame(ids[row] + 3)[raw_key]).mean()
            assert err < 4.0, f"{key} frame {ids[row]}: mean abs error {err:.2f} (lossy video, expected < 4)"
            assert err < other / 2, f"{key} frame {ids[row]} is closer to frame {ids[row] + 3}"


def test_card_names_the_calvin_split(raw):
    facts = card_facts(CalvinSplit(raw.path))
    assert facts.source == "CALVIN task_D_D, training split"
    assert "4 language annotations" in facts.description and facts.license == "mit"


def test_plan_cuts_play_at_scene_boundaries_and_max_length(tmp_path):
    # ABC-style scene_info: scene B ends inside the first segment, scene C holds the rest.
    scenes = {"calvin_scene_B": [0, 5001], "calvin_scene_C": [5002, 9999]}
    raw = make_calvin_split(tmp_path / "task_ABC_D" / "training", SMALL_SEGMENTS, SMALL_ANNOTATIONS, scenes,
                            extra_keys=False)  # fmt: skip
    with pytest.raises(CalvinFormatError, match=r"entry 0 \(open_drawer\) frames 5001..5003 span two scenes"):
        CalvinSplit(raw.path)
    jobs = plan_episodes(CalvinSplit(raw.path, lang_folder=None))
    assert [(j.start, j.end, j.scene) for j in jobs] == [
        (5000, 5001, "B"), (5002, 5003, "C"), (5010, 5012, "C"), (5020, 5024, "C")
    ]  # fmt: skip
    jobs = plan_episodes(CalvinSplit(raw.path, None), max_play_frames=2)
    assert [(j.start, j.end) for j in jobs][-3:] == [(5020, 5021), (5022, 5023), (5024, 5024)]


def test_split_without_scene_info_takes_scene_option(tmp_path):
    raw = make_calvin_split(tmp_path / "task_D_D" / "validation", SMALL_SEGMENTS, SMALL_ANNOTATIONS, None,
                            extra_keys=False)  # fmt: skip
    split = CalvinSplit(raw.path)
    assert {j.scene for j in plan_episodes(split)} == {None}
    assert {j.scene for j in plan_episodes(split, scene="D")} == {"D"}


# ── corrupt inputs ──────────────────────────────────────────────────────────────────────────────


def small_split(tmp_path: Path):
    return make_calvin_split(tmp_path / "task_D_D" / "training", SMALL_SEGMENTS, SMALL_ANNOTATIONS, extra_keys=False)


def run_cli(raw_dir: Path, root: Path, capsys, *extra: str) -> tuple[int, str]:
    rc = main(["--raw-dir", str(raw_dir), "--repo-id", REPO, "--root", str(root), "--no-use-videos", *extra])
    return rc, capsys.readouterr().err


def assert_kept_play_segments(root: Path, n: int) -> None:
    ds = LeRobotDataset(REPO, root=root)  # still loads
    assert ds.num_episodes == n and ds.num_frames == sum(e - s + 1 for s, e in SMALL_SEGMENTS[:n])
    assert [r.source_start for r in schema.load_play_records(root)] == [s for s, _ in SMALL_SEGMENTS[:n]]
    last = ds[ds.num_frames - 1]
    want = expected_frame(SMALL_SEGMENTS[n - 1][1])["robot_obs"].astype(np.float32)
    np.testing.assert_array_equal(last[schema.STATE].numpy(), want)


@pytest.mark.parametrize("workers", [0, 2])
def test_truncated_npz_names_file_and_keeps_earlier_episodes(tmp_path, capsys, workers):
    raw = small_split(tmp_path)
    path = raw.path / "episode_0005021.npz"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    rc, err = run_cli(raw.path, tmp_path / "ds", capsys, "--workers", str(workers))
    assert rc == 1
    assert "episode_0005021.npz: cannot be read as npz (truncated or corrupt file" in err
    assert_kept_play_segments(tmp_path / "ds", 2)


def test_missing_key_and_wrong_shape_and_dtype(tmp_path, capsys):
    raw = small_split(tmp_path)
    write_frame(raw.path / "episode_0005011.npz", 5011, extra_keys=False, rel_actions=None)
    rc, err = run_cli(raw.path, tmp_path / "a", capsys)
    assert rc == 1 and "episode_0005011.npz: key 'rel_actions' is missing" in err
    assert_kept_play_segments(tmp_path / "a", 1)

    write_frame(raw.path / "episode_0005011.npz", 5011, extra_keys=False, rel_actions=np.zeros(6))
    rc, err = run_cli(raw.path, tmp_path / "b", capsys)
    assert rc == 1 and "episode_0005011.npz: key 'rel_actions' has shape (6,), expected (7,)" in err

    float_image = np.zeros((200, 200, 3), np.float32)
    write_frame(raw.path / "episode_0005011.npz", 5011, extra_keys=False, rgb_static=float_image)
    rc, err = run_cli(raw.path, tmp_path / "c", capsys)
    assert rc == 1 and "episode_0005011.npz: key 'rgb_static' has dtype float32, expected uint8" in err
    assert_kept_play_segments(tmp_path / "c", 1)


def test_missing_frame_file(tmp_path, capsys):
    raw = small_split(tmp_path)
    (raw.path / "episode_0005022.npz").unlink()
    rc, err = run_cli(raw.path, tmp_path / "ds", capsys)
    assert rc == 1 and "episode_0005022.npz: file is missing" in err
    assert_kept_play_segments(tmp_path / "ds", 2)


def test_annotation_outside_segments_is_rejected_before_writing(tmp_path, capsys):
    raw = make_calvin_split(
        tmp_path / "task_D_D" / "training", SMALL_SEGMENTS,
        (*SMALL_ANNOTATIONS, (5011, 5014, "close_drawer", "close the drawer")), extra_keys=False,
    )  # fmt: skip
    rc, err = run_cli(raw.path, tmp_path / "ds", capsys)
    assert rc == 1
    entry = "lang_annotations/auto_lang_ann.npy: entry 1 (close_drawer, 'close the drawer') covers frames 5011..5014"
    assert entry in err
    assert "outside the segments" in err
    assert not (tmp_path / "ds").exists()  # index files are checked before anything is written


def test_bad_index_files(tmp_path):
    raw = small_split(tmp_path)
    np.save(raw.path / "ep_start_end_ids.npy", np.array([5000, 5003]))
    with pytest.raises(CalvinFormatError, match=r"ep_start_end_ids.npy: shape \(2,\).*expected \(N>=1, 2\)"):
        CalvinSplit(raw.path)
    np.save(raw.path / "ep_start_end_ids.npy", np.array(SMALL_SEGMENTS))
    (raw.path / "statistics.yaml").unlink()
    with pytest.raises(CalvinFormatError, match="statistics.yaml: file is missing"):
        CalvinSplit(raw.path)


# ── resume ───────────────────────────────────────────────────────────────────────────────────


def test_resume_after_error_completes_the_same_dataset(tmp_path, capsys):
    raw = small_split(tmp_path)
    good = (raw.path / "episode_0005020.npz").read_bytes()
    (raw.path / "episode_0005020.npz").write_bytes(good[:100])
    root = tmp_path / "ds"
    rc, err = run_cli(raw.path, root, capsys)
    assert rc == 1 and "episode_0005020.npz" in err and "--resume" in err
    (raw.path / "episode_0005020.npz").write_bytes(good)
    rc, err = run_cli(raw.path, root, capsys)
    assert rc == 1 and "exists" in err and "--resume" in err  # never overwrites without --resume
    rc, _ = run_cli(raw.path, root, capsys, "--resume")
    assert rc == 0
    ds = LeRobotDataset(REPO, root=root)
    ids = [i for s, e in SMALL_SEGMENTS for i in range(s, e + 1)] + list(range(5001, 5004))
    assert ds.num_episodes == 4 and ds.num_frames == len(ids)
    for row, frame_id in enumerate(ids):
        want = expected_frame(frame_id)["actions"].astype(np.float32)
        np.testing.assert_array_equal(ds[row][schema.ABS_ACTION].numpy(), want)
    assert ds[ds.num_frames - 1]["task"] == "open the drawer"


def test_summary_counts_overlapping_annotations_of_one_task_once(tmp_path, capsys):
    # Two overlapping open_drawer windows (one demonstration labelled twice), a third one apart, and a close.
    annotations = (
        (5001, 5003, "open_drawer", "open the drawer"),
        (5002, 5003, "open_drawer", "pull the drawer open"),
        (5020, 5023, "open_drawer", "open the drawer"),
        (5021, 5024, "close_drawer", "close the drawer"),
    )
    raw = make_calvin_split(tmp_path / "task_D_D" / "training", SMALL_SEGMENTS, annotations, extra_keys=False)
    root = tmp_path / "ds"
    assert main(["--raw-dir", str(raw.path), "--repo-id", REPO, "--root", str(root), "--no-use-videos"]) == 0
    out = capsys.readouterr().out
    assert "4 language of 3 distinct demonstrations" in out, out
    assert schema.count_demonstrations(schema.load_language_records(root)) == {"close_drawer": 1, "open_drawer": 2}


def test_resume_refuses_a_different_split(tmp_path, capsys):
    raw = small_split(tmp_path)
    root = tmp_path / "ds"
    assert run_cli(raw.path, root, capsys, "--no-language")[0] == 0
    segments = ((7000, 7003), (7010, 7011), (7020, 7021), (7030, 7031))
    other = make_calvin_split(tmp_path / "task_ABC_D" / "training", segments, (), extra_keys=False)
    rc, err = run_cli(other.path, root, capsys, "--resume")
    assert rc == 1 and "episode 0 is PlayEpisodeRecord" in err and "calvin:task_ABC_D/training" in err


@pytest.mark.timeout(300)
def test_sigterm_then_resume_from_the_command_line(tmp_path):
    raw = make_calvin_split(tmp_path / "task_D_D" / "training", ((100, 139), (200, 259)), (), extra_keys=False)
    root = tmp_path / "ds"
    cmd = [sys.executable, "-m", "lerobot_spil.datasets.convert_calvin", "--raw-dir", str(raw.path), "--repo-id",
           REPO, "--root", str(root), "--no-use-videos", "--workers", "1"]  # fmt: skip
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    records = root / schema.PLAY_RECORDS_FILE
    deadline = time.monotonic() + 120
    while not records.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)  # wait until the first segment is saved, then stop it in the second
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert "rerun with --resume" in err
    assert LeRobotDataset(REPO, root=root).num_episodes == 1  # the open second segment was dropped
    resumed = subprocess.run([*cmd, "--resume"], env=env, capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    ds = LeRobotDataset(REPO, root=root)
    assert ds.num_episodes == 2 and ds.num_frames == 100
    np.testing.assert_array_equal(ds[40][schema.STATE].numpy(), expected_frame(200)["robot_obs"].astype(np.float32))
    np.testing.assert_array_equal(image_of(ds[99], schema.STATIC_IMAGE), expected_frame(259)["rgb_static"])


# ── the converted dataset under the real lerobot-train (stage 1) ────────────────────────────────


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_converted_dataset_trains_spil_skill_prior(raw, tmp_path):
    root, out = tmp_path / "ds", tmp_path / "train"
    convert_calvin(raw.path, REPO, root, use_videos=True, workers=2, progress=False)
    proc = train_tiny_skill_prior(REPO, root, out, steps=4)
    logs = proc.stdout + proc.stderr
    assert "reconstruction_loss:" in logs and "step:4" in logs.replace(" ", "")


def test_push_to_hub_from_the_command_line_names_the_split(tmp_path, capsys, monkeypatch):
    import lerobot.datasets.lerobot_dataset as lerobot_dataset
    from huggingface_hub import DatasetCard

    calls = []

    class FakeApi:  # records LeRobot's Hub calls instead of making them
        def __getattr__(self, name):
            return lambda *a, **k: calls.append((name, k))

    monkeypatch.setattr(lerobot_dataset, "HfApi", FakeApi)
    monkeypatch.setattr(DatasetCard, "push_to_hub", lambda self, **k: calls.append(("card", self.content)))
    raw = small_split(tmp_path)
    rc, _ = run_cli(raw.path, tmp_path / "ds", capsys, "--push-to-hub")
    assert rc == 0
    assert [c[0] for c in calls][:2] == ["create_repo", "upload_folder"]
    card = dict(calls)["card"]
    assert "**Source:** CALVIN task_D_D, training split" in card and "license: mit" in card
