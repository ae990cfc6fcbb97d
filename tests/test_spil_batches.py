"""Algorithm 2's batches under lerobot-train (lerobot_spil/datasets/sampler.py): a fixed number of play and language
windows per batch for SPIL, play episodes only for stage 1, and clear errors for datasets that lack a needed kind."""

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.datasets.sampler import EpisodeAwareSampler

from _spil_helpers import one_thread, save_prior, tiny_spil_config, window_batch  # noqa: F401
from _synthetic import make_synthetic_play_dataset
from lerobot_spil.datasets import sampler as batches
from lerobot_spil.datasets.schema import NO_INSTRUCTION

REPO = "local/spil_batches"


def _dataset(root: Path, language_fraction: float, num_episodes: int = 6, episode_len: int = 30):
    make_synthetic_play_dataset(root, REPO, num_episodes=num_episodes, episode_len=episode_len,
                                static_size=36, gripper_size=36, language_fraction=language_fraction)  # fmt: skip
    return LeRobotDatasetMetadata(REPO, root=root)


@pytest.fixture(scope="module")
def meta(tmp_path_factory):
    """3 play episodes (frames 0-89) and 3 language episodes (frames 90-179) of 30 frames."""
    return _dataset(tmp_path_factory.mktemp("batches") / "data", language_fraction=0.5)


@pytest.fixture
def registry(monkeypatch):
    """A loaded lerobot_train module, restored after the test, and no recipe left behind."""
    import lerobot.scripts.lerobot_train as lerobot_train

    monkeypatch.setattr(lerobot_train, "EpisodeAwareSampler", EpisodeAwareSampler)
    monkeypatch.setattr(batches, "_RECIPE", None)
    return lerobot_train


def _sampler(meta, play: int, language: int, seed: int = 1, **kwargs):
    batches.register_batch_recipe(batches.BatchRecipe.for_dataset(meta, "spil", play, language))
    eps = meta.episodes
    return batches.recipe_sampler(eps["dataset_from_index"], eps["dataset_to_index"], drop_n_last_frames=9,
                                  shuffle=True, seed=seed, **kwargs)  # fmt: skip


def test_every_block_holds_the_configured_windows_and_resumes_exactly(meta, registry):
    from accelerate.data_loader import BatchSamplerShard
    from torch.utils.data import BatchSampler

    sampler = _sampler(meta, play=3, language=2)
    assert isinstance(sampler, batches.PlayLanguageSampler)
    # 63 play starts (3 episodes x 21) fill 21 blocks of 3, 63 language starts 32 blocks of 2: an epoch is 32
    # blocks, every start drawn at least once, the play starts cycled.
    assert len(sampler) == 32 * 5
    order = list(iter(sampler)) + list(iter(sampler))  # two epochs
    starts = {int(f) + k for f in meta.episodes["dataset_from_index"] for k in range(21)}  # drop_n_last_frames=9
    assert set(order) <= starts
    kinds = np.array(order) >= 90  # language episodes hold frames 90-179
    assert all(kinds[i : i + 5].tolist() == [False] * 3 + [True] * 2 for i in range(0, len(order), 5))
    play = [i for i in order if i < 90]
    assert sorted(play[:63]) == sorted(s for s in starts if s < 90)  # each play start once per pass
    # lerobot-train's resume: a fresh sampler at (epoch, start_index) continues the same order.
    resumed = _sampler(meta, play=3, language=2)
    resumed.load_state_dict({"epoch": 1, "start_index": 35})
    assert list(iter(resumed)) == order[len(sampler) + 35 :]
    # Under DDP accelerate hands each process whole batches: each holds 3 play + 2 language windows.
    for rank in (0, 1):
        shard = BatchSamplerShard(BatchSampler(_sampler(meta, 3, 2), 5, False), num_processes=2, process_index=rank)
        for batch in shard:
            assert (np.array(batch) >= 90).sum() == 2, batch
    assert list(iter(_sampler(meta, 3, 2, seed=2))) != order[: len(sampler)]


def test_other_datasets_and_play_only_settings_get_lerobots_sampler(meta, registry):
    eps = meta.episodes
    batches.register_batch_recipe(batches.BatchRecipe.for_dataset(meta, "spil", 3, 2))
    other = batches.recipe_sampler([0, 50], [50, 100], drop_n_last_frames=9, shuffle=True)
    assert type(other) is EpisodeAwareSampler and len(other) == 82  # not the registered dataset: unchanged
    batches.register_batch_recipe(batches.BatchRecipe.for_dataset(meta, "x", None, 0))  # stage 1
    sampler = batches.recipe_sampler(eps["dataset_from_index"], eps["dataset_to_index"], drop_n_last_frames=4)
    assert type(sampler) is EpisodeAwareSampler and set(sampler.indices) == {
        f + k for f in (0, 30, 60) for k in range(26)
    }


@pytest.mark.parametrize("play, language", [(4, 0), (0, 4)])
def test_one_kind_at_a_fixed_count_fills_every_batch(meta, registry, play, language):
    """play_batch_size=0 or language_batch_size=0: 78 starts of the one kind used do not divide into batches of
    4, yet every batch of lerobot-train's loader (drop_last=False) holds 4 windows of that kind, the last of
    each epoch included (it used to hold 2, which the policy refuses); the starts are drawn pass after pass."""
    from torch.utils.data import BatchSampler

    eps = meta.episodes
    batches.register_batch_recipe(batches.BatchRecipe.for_dataset(meta, "x", play, language))
    sampler = batches.recipe_sampler(eps["dataset_from_index"], eps["dataset_to_index"], drop_n_last_frames=4,
                                     shuffle=True)  # fmt: skip
    first = (0, 30, 60) if play else (90, 120, 150)
    starts = {f + k for f in first for k in range(26)}
    order = []
    for _ in range(2):  # two epochs
        drawn = list(BatchSampler(sampler, 4, drop_last=False))
        assert [len(b) for b in drawn] == [4] * 20
        order += sum(drawn, [])
    assert sorted(order[:78]) == sorted(order[78:156]) == sorted(starts)  # passes over the starts, one by one


def test_spil_registers_its_recipe_under_lerobot_train_and_checks_each_batch(meta, registry, tmp_path):
    """Built as lerobot-train builds it (with the dataset's metadata), SPIL makes lerobot_train's sampler name
    build its sampler; under it a batch of another size is refused with the --batch_size to use."""
    from lerobot_spil.policies.spil.modeling_spil import SPILPolicy

    prior = save_prior(tmp_path / "prior")
    policy = SPILPolicy(tiny_spil_config(prior, play_batch_size=2, language_batch_size=2), dataset_meta=meta)
    assert registry.EpisodeAwareSampler is batches.recipe_sampler
    eps = meta.episodes
    sampler = registry.EpisodeAwareSampler(eps["dataset_from_index"], eps["dataset_to_index"], drop_n_last_frames=5,
                                           shuffle=True)  # fmt: skip
    assert isinstance(sampler, batches.PlayLanguageSampler) and policy._batch_recipe.sampler is sampler
    policy.train()
    _, logs = policy.forward(window_batch(2, 2))
    assert logs["lang_share"] == 0.5 and logs["clip_windows"] >= 0
    with pytest.raises(ValueError, match="holds 3 play and 1 language windows.*--batch_size=4"):
        policy.forward(window_batch(3, 1))


def test_datasets_without_a_needed_kind_are_refused_when_the_policy_is_built(tmp_path, registry):
    from _spil_helpers import tiny_prior_config
    from lerobot_spil.policies.skill_prior.modeling_skill_prior import SkillPriorPolicy
    from lerobot_spil.policies.spil.modeling_spil import SPILPolicy

    prior = save_prior(tmp_path / "prior")
    play_only = _dataset(tmp_path / "play", language_fraction=0.0, num_episodes=2)
    with pytest.raises(ValueError, match=r"holds 2 play episodes .* and 0 language episodes.*language_batch_size=32"):
        SPILPolicy(tiny_spil_config(prior), dataset_meta=play_only)
    SPILPolicy(tiny_spil_config(prior, language_batch_size=0), dataset_meta=play_only)  # a setting without language
    language_only = _dataset(tmp_path / "language", language_fraction=1.0, num_episodes=2)
    with pytest.raises(ValueError, match=r"holds 0 play episodes .* and 2 language episodes.*play_batch_size=32"):
        SPILPolicy(tiny_spil_config(prior), dataset_meta=language_only)
    with pytest.raises(ValueError, match=r"spil_skill_prior trains on play windows.*--policy.play_only=false"):
        SkillPriorPolicy(tiny_prior_config(), dataset_meta=language_only)
    SkillPriorPolicy(tiny_prior_config(play_only=False), dataset_meta=language_only)
    with pytest.raises(ValueError, match=r"episode 1 holds play frames .* and instructions"):
        batches.language_episodes([[NO_INSTRUCTION], [NO_INSTRUCTION, "open the drawer"]], "dataset x")


def _env() -> dict:
    env = dict(
        os.environ, HF_HUB_OFFLINE="1", WANDB_MODE="disabled", OMP_NUM_THREADS="1", TOKENIZERS_PARALLELISM="false"
    )
    env["PATH"] = f"{Path(sys.executable).parent}:{env.get('PATH', '')}"
    return env


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_lerobot_train_batches_are_half_language_on_a_collected_dataset(tmp_path):
    """The real lerobot-train on a collected dataset with 1% of window starts labelled, where a uniform draw
    over window starts gives about a quarter language windows: with 4 + 4 windows per batch the share measured
    in the batches (the policy's lang_share in the log line) is 0.5 over 50 steps; clip_windows is logged too.
    A dataset without language episodes is refused before the first step."""
    from lerobot_spil.datasets.collect import main as collect
    from test_spil_train import TINY_POLICY

    root = tmp_path / "play"
    assert (
        collect(
            [
                "--scene",
                "D",
                "--frames",
                "2000",
                "--episode-frames",
                "500",
                "--repo-id",
                REPO,
                "--root",
                str(root),
                "--lang-fraction",
                "0.01",
                "--no-videos",
                "--static-size",
                "48",
                "--gripper-size",
                "36",
                "--seed",
                "3",
            ]
        )
        == 0
    )
    meta = LeRobotDatasetMetadata(REPO, root=root)
    lengths = np.asarray(meta.episodes["length"])
    is_language = batches.language_episodes(meta.episodes["tasks"], REPO)
    starts = np.clip(lengths - (TINY_POLICY["min_window_size"] - 1), 0, None)
    uniform_share = starts[is_language].sum() / starts.sum()
    assert is_language.sum() >= 10 and uniform_share < 0.4, (is_language.sum(), uniform_share)

    save_prior(tmp_path / "prior")
    preset = {"policy": {**TINY_POLICY, "play_batch_size": 4, "language_batch_size": 4}, "batch_size": 8,
              "num_workers": 0, "log_freq": 1, "env_eval_freq": 0, "seed": 7, "wandb": {"enable": False}}  # fmt: skip
    (tmp_path / "tiny.yaml").write_text(yaml.safe_dump(preset))
    train = [str(Path(sys.executable).parent / "lerobot-train"), f"--config_path={tmp_path / 'tiny.yaml'}",
             f"--policy.skill_prior_path={tmp_path / 'prior'}", f"--dataset.repo_id={REPO}", "--steps=50",
             "--save_freq=50"]  # fmt: skip
    result = subprocess.run([*train, f"--dataset.root={root}", f"--output_dir={tmp_path / 'out'}"], env=_env(),
                            capture_output=True, text=True, timeout=900)  # fmt: skip
    log = result.stdout + result.stderr
    assert result.returncode == 0, log[-6000:]
    shares = [float(v) for v in re.findall(r"lang_share:([0-9.]+)", log)]
    clip_windows = [float(v) for v in re.findall(r"clip_windows:([0-9.]+)", log)]
    assert len(shares) == 50 and len(clip_windows) == 50
    assert abs(np.mean(shares) - 0.5) <= 0.02 and set(shares) == {0.5}, shares
    print(
        f"{is_language.sum()} language episodes; uniform language share {uniform_share:.3f}; lang_share "
        f"{np.mean(shares):.3f} over {len(shares)} steps; clip_windows {np.mean(clip_windows):.2f} a step"
    )

    play_only = tmp_path / "play_only"
    make_synthetic_play_dataset(play_only, REPO, num_episodes=2, episode_len=30, static_size=36, gripper_size=36)
    result = subprocess.run([*train, f"--dataset.root={play_only}", f"--output_dir={tmp_path / 'refused'}"],
                            env=_env(), capture_output=True, text=True, timeout=600)  # fmt: skip
    log = result.stdout + result.stderr
    assert result.returncode != 0
    assert "holds 2 play episodes" in log and "0 language episodes" in log and "language_batch_size=4" in log
    assert "Start offline training" not in log
