"""Fixtures for CALVIN's state setting (no cameras): input features, synthetic windows and observations, and a
tiny no-camera LeRobotDataset in the project schema."""

from pathlib import Path

import numpy as np
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from _spil_helpers import EMB, sentence_vector, window_batch
from _synthetic import SKILL_INSTRUCTIONS, synthetic_episode
from lerobot_spil.datasets.schema import (
    ENV_STATE,
    FPS,
    GRIPPER_IMAGE,
    NO_INSTRUCTION,
    STATE,
    STATIC_IMAGE,
    LanguageEpisodeRecord,
    append_language_record,
    dataset_features,
    make_frame,
)
from lerobot_spil.language import OBS_LANGUAGE_EMBEDDING
from lerobot_spil.skills import BASE_SKILLS

STATE_INPUT_FEATURES = {
    STATE: PolicyFeature(FeatureType.STATE, (15,)),
    ENV_STATE: PolicyFeature(FeatureType.ENV, (24,)),
}


def scene_obs_of(actions: np.ndarray) -> np.ndarray:
    """A synthetic scene_obs (N, 24) from which the current action can be read (as the synthetic cameras show
    it): the articulations hold the action, the blocks stay put."""
    scene = np.zeros((len(actions), 24), dtype=np.float32)
    scene[:, :6] = actions[:, :6] * 0.05
    scene[:, 5] = (actions[:, 6] > 0).astype(np.float32)  # a light that follows the gripper command
    scene[:, 6:9] = [0.1, -0.1, 0.46]  # block_0 position (m)
    scene[:, 11] = 3.1  # block_0 yaw near π
    return scene


def state_window_batch(n_play: int, n_lang: int, seed: int = 0, observable: bool = False) -> dict:
    """``_spil_helpers.window_batch`` in the state setting: the cameras dropped, scene_obs added."""
    batch = window_batch(n_play, n_lang, seed=seed, observable=observable)
    del batch[STATIC_IMAGE], batch[GRIPPER_IMAGE]
    batch[ENV_STATE] = torch.from_numpy(scene_obs_of(batch["action"].flatten(0, 1).numpy())).view(
        *batch["action"].shape[:2], 24
    )
    return batch


def state_observation(task: str = "open the drawer", batch: int = 1, seed: int = 0) -> dict:
    """One state-setting observation (B = batch) as lerobot-eval hands it to the policy after preprocessing."""
    gen = torch.Generator().manual_seed(seed)
    state = torch.zeros(batch, 15)
    state[:, 0:3] = torch.tensor([0.02, -0.23, 0.56])
    state[:, 3:6] = torch.tensor([3.09, -0.03, 1.55])
    state[:, 6] = 0.08
    return {
        STATE: state + 0.01 * torch.randn(batch, 15, generator=gen),
        ENV_STATE: torch.from_numpy(scene_obs_of(np.zeros((batch, 7), dtype=np.float32))),
        "task": [task] * batch,
        OBS_LANGUAGE_EMBEDDING: sentence_vector(task).expand(batch, EMB).clone(),
    }


def state_stats(batch: dict) -> dict:
    """dataset_stats (mean/std per key) of a window batch's state inputs, as lerobot-train passes them."""
    return {
        key: {"mean": batch[key].flatten(0, 1).mean(0), "std": batch[key].flatten(0, 1).std(0)}
        for key in (STATE, ENV_STATE)
    }


def make_state_dataset(root: Path, repo_id: str = "local/state_synthetic", num_episodes: int = 4,
                       episode_len: int = 40, language_fraction: float = 0.5, seed: int = 0,
                       drop: tuple[str, ...] = ()) -> LeRobotDataset:  # fmt: skip
    """A finalized LeRobotDataset in the project schema without the camera features (CALVIN's state setting):
    synthetic play episodes and language episodes (one base skill each, with its instruction). ``drop``: more
    features to leave out (a broken dataset)."""
    features = {k: v for k, v in dataset_features(use_videos=False, cameras=False).items() if k not in drop}
    dataset = LeRobotDataset.create(repo_id, FPS, features, root=root, robot_type="synthetic", use_videos=False)
    rng = np.random.default_rng(seed)
    num_language = int(round(num_episodes * language_fraction))
    segments = -(-episode_len // 5)
    for episode in range(num_episodes):
        language = episode >= num_episodes - num_language
        if language:
            skill = BASE_SKILLS[episode % len(BASE_SKILLS)]
            plan, (task_id, task) = [skill] * segments, SKILL_INSTRUCTIONS[skill]
        else:
            plan, task = [BASE_SKILLS[i % 3] for i in rng.permutation(segments)], NO_INSTRUCTION
        actions, robot_obs, abs_actions = synthetic_episode(rng, plan, 5)
        scene = scene_obs_of(actions)
        for t in range(episode_len):
            frame = make_frame(None, None, robot_obs[t], scene[t], actions[t], abs_actions[t], task)
            dataset.add_frame({k: v for k, v in frame.items() if k not in drop})
        dataset.save_episode()
        if language:
            record = LanguageEpisodeRecord(episode_index=episode, task_id=task_id, instruction=task,
                                           source="synthetic", source_start=0, source_end=episode_len - 1)  # fmt: skip
            append_language_record(root, record)
    dataset.finalize()
    return dataset
