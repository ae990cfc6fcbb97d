"""Action windows of a dataset: the table reader equals LeRobot's windows; lerobot-train samples only full ones."""

import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.datasets.sampler import EpisodeAwareSampler

from _synthetic import load_synthetic_segments, make_synthetic_play_dataset
from lerobot_spil.policies.skill_prior.configuration_skill_prior import SkillPriorConfig
from lerobot_spil.policies.skill_prior.windows import dataset_windows


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("prior_windows") / "dataset"
    make_synthetic_play_dataset(root, "local/windows", num_episodes=3, episode_len=30, language_fraction=1 / 3, seed=2)
    return LeRobotDataset("local/windows", root=root, delta_timestamps={"action": [i / 30 for i in range(5)]})


def test_dataset_windows_match_lerobots_own_windows(dataset):
    batch = dataset_windows(dataset, 5)
    assert batch["action"].shape == (3 * 26, 5, 7) and batch["observation.state"].shape == (78, 5, 15)
    for j in (0, 25, 26, 77):  # first/last window of episodes 0 and 2
        item = dataset[int(batch["index"][j])]
        assert torch.equal(item["action"], batch["action"][j]) and not item["action_is_pad"].any()
        assert int(item["episode_index"]) == int(batch["episode_index"][j])
    assert dataset_windows(dataset, 5, episodes=[1], stride=5)["index"].tolist() == [30, 35, 40, 45, 50, 55]
    with pytest.raises(ValueError, match="episode 7 is not in"):
        dataset_windows(dataset, 5, episodes=[7])
    with pytest.raises(ValueError, match="no window of skill_horizon=40"):
        dataset_windows(dataset, 40)


def test_lerobot_train_sampler_draws_only_full_windows(dataset):
    config = SkillPriorConfig(device="cpu")
    sampler = EpisodeAwareSampler(
        dataset.meta.episodes["dataset_from_index"], dataset.meta.episodes["dataset_to_index"],
        drop_n_last_frames=config.drop_n_last_frames, shuffle=False,
    )  # fmt: skip
    starts = list(sampler)
    assert len(starts) == 3 * 26
    assert not any(dataset[i]["action_is_pad"].any() for i in starts)
    padded = SkillPriorConfig(device="cpu", drop_incomplete_windows=False).drop_n_last_frames
    assert padded == 0 and dataset[29]["action_is_pad"].tolist() == [False, True, True, True, True]


def test_synthetic_dataset_follows_the_schema(dataset):
    from lerobot_spil.datasets.schema import NO_INSTRUCTION, load_language_records

    plans = load_synthetic_segments(dataset.root)
    assert [p["language"] for p in plans] == [False, False, True]
    records = load_language_records(dataset.root)
    assert [r.episode_index for r in records] == [2] and records[0].instruction == dataset[60]["task"]
    assert dataset[0]["task"] == NO_INSTRUCTION
    # robot_obs integrates the actions like CALVIN's robot: pos += 0.02·a[0:3] within an episode.
    batch = dataset_windows(dataset, 2, episodes=[0])
    state, action = batch["observation.state"], batch["action"]
    torch.testing.assert_close(state[:, 1, 0:3], state[:, 0, 0:3] + 0.02 * action[:, 0, 0:3], atol=1e-5, rtol=0)
