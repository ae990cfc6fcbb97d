"""The in-memory window reads of camera-free and PNG-camera datasets (lerobot_spil.datasets.fast_frames) give
exactly what LeRobot's own DatasetReader.get_item gives, and other datasets (videos) keep LeRobot's path."""

import numpy as np
import pytest
import torch
from lerobot.datasets import LeRobotDataset
from lerobot.datasets.dataset_reader import DatasetReader

import lerobot_spil  # noqa: F401  (installs the fast path, as LeRobot's plugin discovery does)
from lerobot_spil.datasets import fast_frames
from lerobot_spil.datasets.collect import main as collect

WINDOW = [-3, -1, 0, 1, 5, 31]  # frames: before the episode start, inside, past its end


@pytest.fixture(scope="module")
def blind_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("fast") / "blind"
    assert (
        collect(
            [
                "--scene",
                "D",
                "--frames",
                "240",
                "--episode-frames",
                "80",
                "--no-cameras",
                "--lang-fraction",
                "0.05",
                "--repo-id",
                "local/fast_blind",
                "--root",
                str(root),
                "--seed",
                "0",
            ]
        )
        == 0
    )
    return root


def _collect_with_cameras(root, *flags):
    args = ["--scene", "D", "--frames", "240", "--episode-frames", "80", "--lang-fraction", "0.05", "--static-size",
            "16", "--gripper-size", "12", "--repo-id", "local/fast_blind", "--root", str(root), "--seed", "0",
            *flags]  # fmt: skip
    assert collect(args) == 0
    return root


@pytest.fixture(scope="module")
def png_dataset(tmp_path_factory):
    return _collect_with_cameras(tmp_path_factory.mktemp("fast") / "png", "--no-videos")


STATE_KEYS = ("action", "observation.state", "observation.environment_state")
CAMERA_KEYS = ("observation.images.static", "observation.images.gripper")


def _open(root, keys=STATE_KEYS):
    return LeRobotDataset("local/fast_blind", root=root, delta_timestamps={k: [d / 30 for d in WINDOW] for k in keys})


@pytest.mark.parametrize(
    ("data", "keys"),
    [("blind_dataset", STATE_KEYS), ("png_dataset", STATE_KEYS + CAMERA_KEYS), ("png_dataset", ("action",))],
    ids=["state", "png-windows", "png-single-frames"],
)
def test_every_item_equals_lerobots_own_read(request, data, keys):
    ds = _open(request.getfixturevalue(data), keys)
    reader = ds._ensure_reader()
    original = DatasetReader.get_item._lerobot_get_item
    tasks = set()
    for i in range(len(ds)):
        fast, slow = ds[i], original(reader, i)
        assert fast.keys() == slow.keys()
        for key, value in slow.items():
            if isinstance(value, torch.Tensor):
                assert fast[key].dtype == value.dtype and fast[key].shape == value.shape, key
                assert torch.equal(fast[key], value), (i, key)
            else:
                assert fast[key] == value, (i, key)
        tasks.add(fast["task"])
    assert getattr(reader, fast_frames._CACHE_ATTR).usable  # the fast path really ran
    assert len(tasks) > 1  # play and language episodes both read
    pads = torch.stack([ds[i]["action_is_pad"] for i in range(len(ds))])
    assert pads[:, 0].any() and pads[:, -1].any() and not pads[:, 2].any()  # padding on both sides, never at 0


def test_other_datasets_keep_lerobots_path(blind_dataset, tmp_path):
    # An episode subset (relative != absolute rows) is left to LeRobot.
    subset = LeRobotDataset("local/fast_blind", root=blind_dataset, episodes=[1, 2])
    reader = subset._ensure_reader()
    subset[0]
    assert fast_frames._columns(reader) is None
    first = subset[0]
    assert int(first["episode_index"]) == 1 and first["index"] == subset.hf_dataset[0]["index"]


def test_a_replaced_hf_dataset_is_read_afresh(blind_dataset):
    ds = _open(blind_dataset)
    reader = ds._ensure_reader()
    ds[0]
    before = getattr(reader, fast_frames._CACHE_ATTR)
    reader.hf_dataset = reader.hf_dataset.select(range(len(reader.hf_dataset)))
    ds[0]
    assert getattr(reader, fast_frames._CACHE_ATTR) is not before
    np.testing.assert_array_equal(
        ds[7]["action"].numpy(), DatasetReader.get_item._lerobot_get_item(reader, 7)["action"].numpy()
    )


def test_video_datasets_keep_lerobots_path(tmp_path):
    root = _collect_with_cameras(tmp_path / "video")
    ds = _open(root, ("action",) + CAMERA_KEYS)
    reader = ds._ensure_reader()
    item = ds[3]
    assert fast_frames._columns(reader) is None and item["observation.images.static"].shape == (6, 3, 16, 16)
