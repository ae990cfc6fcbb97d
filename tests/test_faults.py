"""Bad inputs and faults a new user meets, each kept as a probe: datasets that cannot be silently mixed or
poisoned, and errors that say what was wrong, where, and what to do (one line, non-zero exit, no traceback)."""

import shutil
from pathlib import Path

import numpy as np
import pytest
from _calvin_raw_factory import make_calvin_split

from lerobot_spil.datasets import collect, convert_calvin, schema

REPO = "local/faults"
SMALL_SEGMENTS = ((5000, 5003), (5010, 5012), (5020, 5024))
SMALL_ANNOTATIONS = ((5001, 5003, "open_drawer", "open the drawer"),)


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file of a folder with its content, to show that a refused command changed nothing."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def collect_cli(root: Path, capsys, *extra: str, frames: int = 20) -> tuple[int, str, str]:
    argv = ["--frames", str(frames), "--episode-frames", "10", "--repo-id", REPO, "--root", str(root),
            "--no-videos", "--image-writer-threads", "0", "--lang-fraction", "0", *extra]  # fmt: skip
    if "--scene" not in extra:
        argv += ["--scene", "D"]
    rc = collect.main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def convert_cli(raw_dir: Path, root: Path, capsys, *extra: str) -> tuple[int, str]:
    rc = convert_calvin.main(["--raw-dir", str(raw_dir), "--repo-id", REPO, "--root", str(root), "--no-use-videos",
                              "--workers", "0", *extra])  # fmt: skip
    return rc, capsys.readouterr().err


@pytest.fixture(scope="module")
def raw_split(tmp_path_factory):
    root = tmp_path_factory.mktemp("raw") / "task_D_D" / "training"
    return make_calvin_split(root, SMALL_SEGMENTS, SMALL_ANNOTATIONS, extra_keys=False)


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    """A tiny finished collection: scene D, seed 0, two play episodes of 10 frames, PNG cameras."""
    root = tmp_path_factory.mktemp("collected") / "play"
    assert collect.main(["--frames", "20", "--episode-frames", "10", "--repo-id", REPO, "--root", str(root),
                         "--no-videos", "--image-writer-threads", "0", "--lang-fraction", "0", "--scene", "D",
                         "--seed", "0"]) == 0  # fmt: skip
    return root


def fresh_copy(root: Path, tmp_path: Path) -> Path:
    copy = tmp_path / root.name
    shutil.copytree(root, copy)
    return copy


# ── the collector resumes only its own collection ─────────────────────────────────────────────────────────────


def test_collect_resume_refuses_a_converted_dataset(raw_split, tmp_path, capsys):
    root = tmp_path / "converted"
    assert convert_cli(raw_split.path, root, capsys)[0] == 0
    before = snapshot(root)
    rc, out, err = collect_cli(root, capsys, "--resume", frames=40)
    assert rc == 1
    assert "calvin:task_D_D/training, not a lerobot-spil-collect collection" in err, err
    assert "episode 0 is PlayEpisodeRecord" in err and "mujoco:D:seed=0:episode=0" in err
    assert "Traceback" not in err and "window starts" not in out
    assert snapshot(root) == before  # refused before the writer opened it: not a byte changed


def test_convert_resume_refuses_a_collection(raw_split, collected, tmp_path, capsys):
    """The same check from the converter's side."""
    rc, err = convert_cli(raw_split.path, fresh_copy(collected, tmp_path), capsys, "--resume")
    assert rc == 1 and "mujoco:D:seed=0:episode=0" in err and "calvin:task_D_D/training" in err, err


@pytest.mark.parametrize("option", [("--scene", "A"), ("--seed", "5"), ("--scene", "D,A")])
def test_collect_resume_refuses_another_scene_or_seed(collected, tmp_path, capsys, option):
    root = fresh_copy(collected, tmp_path)
    before = snapshot(root)
    rc, out, err = collect_cli(root, capsys, "--resume", *option, frames=40)
    assert rc == 1, err
    assert f"{root} holds play collected with --scene D --seed 0; resume with those options" in err, err
    assert "Traceback" not in err and "window starts" not in out
    assert snapshot(root) == before


def test_collect_resume_with_nothing_to_collect_says_so(collected, tmp_path, capsys):
    root = fresh_copy(collected, tmp_path)
    rc, out, err = collect_cli(root, capsys, "--resume", "--seed", "0", frames=20)
    assert rc == 0, err
    assert f"{root} already holds 20 play frames (--frames 20): nothing to collect" in out
    assert "window starts" not in out  # no collection summary as if it had collected
    assert len(schema.load_play_records(root)) == 2


def test_collect_into_an_existing_dataset_is_one_line(collected, tmp_path, capsys):
    root = fresh_copy(collected, tmp_path)
    rc, _, err = collect_cli(root, capsys)
    assert rc == 1 and "Traceback" not in err
    (line,) = err.strip().splitlines()
    assert line.startswith("lerobot-spil-collect: error: ") and "--resume" in line


def test_collect_resume_with_videos_into_png_dataset_is_one_line(collected, tmp_path, capsys):
    root = fresh_copy(collected, tmp_path)
    argv = ["--frames", "30", "--episode-frames", "10", "--repo-id", REPO, "--root", str(root),
            "--lang-fraction", "0", "--resume"]  # fmt: skip
    assert collect.main(argv) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and "observation.images.static" in err and "use_videos=True" in err, err
