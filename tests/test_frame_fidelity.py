"""Training frames look like evaluation frames: the writer's default video encoding keeps rendered frames within
40 dB PSNR on both cameras after a round trip through the dataset, and a resumed dataset keeps its own encoding."""

import importlib.util
import json
from pathlib import Path

import av
import numpy as np
from lerobot.configs.video import RGBEncoderConfig
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_spil.datasets import schema
from lerobot_spil.datasets.writer import SpilDatasetWriter

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location(
        "bench_frame_fidelity", ROOT / "benchmarks" / "bench_frame_fidelity.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_default_encoding_keeps_both_cameras_above_40_db(tmp_path):
    """Scene-D play rendered as the collector renders it (200² and 84² cameras), written with the writer's
    default, read back through LeRobotDataset: mean PSNR ≥ 40 dB per camera; LeRobot's own default (AV1, 4:2:0,
    CRF 30) is far below."""
    bench = _bench()
    frames = bench.render_play(60, 200, 84, seed=1)
    rows = {name: bench.measure(name, bench.SETTINGS.get(name), frames, 30, tmp_path / name, None, window=4, windows=2)
            for name in ("default", "lerobot-av1-crf30")}  # fmt: skip
    for camera in ("static", "gripper"):
        assert rows["default"][camera][0] >= 40.0, rows["default"]
        assert rows["lerobot-av1-crf30"][camera][0] < 36.0, rows["lerobot-av1-crf30"]


def _frames(n: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (2, 64, 64, 3), dtype=np.uint8)
    return [schema.make_frame(np.roll(base[0], i, 1), np.roll(base[1], i, 0), np.zeros(15), np.zeros(24),
                              np.zeros(7), np.zeros(7), schema.NO_INSTRUCTION) for i in range(n)]  # fmt: skip


def test_resume_appends_with_the_encoding_the_videos_were_written_with(tmp_path):
    root = tmp_path / "ds"
    shapes = dict(static_shape=(64, 64, 3), gripper_shape=(64, 64, 3), handle_signals=False)
    older = RGBEncoderConfig(vcodec="h264", pix_fmt="yuv420p", crf=30)  # e.g. a dataset from an earlier version
    for resume, encoder, seed in ((False, older, 0), (True, None, 1)):
        with SpilDatasetWriter("local/fidelity", root, resume=resume, rgb_encoder=encoder, **shapes) as writer:
            writer.start_play_episode(source="test", scene="D")
            for frame in _frames(12, seed):
                writer.add_frame(frame)
            writer.end_episode()
    info = json.loads((root / "meta" / "info.json").read_text())["features"][schema.STATIC_IMAGE]["info"]
    assert (info["video.codec"], info["video.pix_fmt"]) == ("h264", "yuv420p")
    decoded = 0
    for video in (root / "videos" / schema.STATIC_IMAGE).rglob("*.mp4"):  # the resumed run writes a new file
        with av.open(str(video)) as container:
            stream = container.streams.video[0].codec_context
            assert (stream.name, stream.pix_fmt) == ("h264", "yuv420p"), video  # not LeRobot's, nor our default
            decoded += sum(1 for _ in container.decode(video=0))
    assert decoded == 24
    dataset = LeRobotDataset("local/fidelity", root=root)
    assert len(dataset) == 24 and dataset.meta.total_episodes == 2
    dataset[23]  # the appended episode decodes
