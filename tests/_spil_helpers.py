"""Shared fixtures of the SPIL (stage 2) tests: tiny stage-1 priors, tiny SPIL configs, synthetic windows."""

from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature

from _synthetic import synthetic_episode
from lerobot_spil.datasets.schema import NO_INSTRUCTION
from lerobot_spil.language import OBS_LANGUAGE_EMBEDDING
from lerobot_spil.policies.skill_prior.configuration_skill_prior import SkillPriorConfig
from lerobot_spil.policies.skill_prior.modeling_skill_prior import SkillPriorPolicy
from lerobot_spil.policies.spil.configuration_spil import SPILConfig

IMAGE = 36  # gripper camera: the smallest size HULC's NatureCNN convolutions accept
STATIC = 64  # static camera: large enough for a 4×4 spatial-softmax map (36 px would leave 1×1, no position)
EMB = 16  # sentence-embedding size of the unit tests (real 384-d embeddings are used in test_language.py)
WINDOW = 10
STATE_FEATURE = {"observation.state": PolicyFeature(FeatureType.STATE, (15,))}
ACTION_FEATURE = {"action": PolicyFeature(FeatureType.ACTION, (7,))}


@pytest.fixture(autouse=True)
def one_thread():
    """One intra-op thread: on the shared 2-core machine, two OpenMP threads of tiny ops mostly wait on each
    other (measured up to 10× slower)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def spil_input_features(static: int = STATIC, gripper: int = IMAGE) -> dict:
    return {
        "observation.images.static": PolicyFeature(FeatureType.VISUAL, (3, static, static)),
        "observation.images.gripper": PolicyFeature(FeatureType.VISUAL, (3, gripper, gripper)),
        **STATE_FEATURE,
    }


def tiny_prior_config(**overrides) -> SkillPriorConfig:
    kwargs = dict(
        input_features=dict(STATE_FEATURE), output_features=dict(ACTION_FEATURE), device="cpu",
        encoder_hidden_dim=32, decoder_hidden_dim=32, locator_hidden_dim=16, locator_layers=2, latent_dim=8,
    )  # fmt: skip
    kwargs.update(overrides)
    return SkillPriorConfig(**kwargs)


def synthetic_arrays(seed: int = 0, episode_len: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """World-frame rel actions (N, 7) and raw robot_obs (N, 15) of one synthetic play stream."""
    rng = np.random.default_rng(seed)
    skills = [["translation", "rotation", "grasp"][i % 3] for i in rng.permutation(episode_len // 5)]
    actions, robot_obs, _ = synthetic_episode(rng, skills, 5)
    return actions.astype(np.float32), robot_obs.astype(np.float32)


def skill_windows(batch: dict, n_h: int = 5) -> tuple[torch.Tensor, torch.Tensor]:
    """The N_h-action skills of a window batch and the robot_obs at each skill's first frame (stage-1 inputs)."""
    t = batch["action"].shape[1]
    x = torch.cat([batch["action"][:, s : s + n_h] for s in range(0, t - n_h + 1, n_h)])
    obs = torch.cat([batch["observation.state"][:, s : s + 1] for s in range(0, t - n_h + 1, n_h)])
    return x, obs


def save_prior(folder: Path, train_steps: int = 0, lr: float = 3e-3, windows: tuple | None = None, **overrides) -> Path:
    """A stage-1 checkpoint folder; with ``train_steps`` the prior is first fitted to action windows
    (``windows`` = (actions (N, 5, 7), robot_obs (N, 1, 15)), default: all windows of a synthetic stream)."""
    torch.manual_seed(0)
    policy = SkillPriorPolicy(tiny_prior_config(**overrides))
    if train_steps:
        if windows is None:
            actions, robot_obs = synthetic_arrays(seed=1, episode_len=300)
            starts = np.arange(0, len(actions) - 5)
            windows = (
                torch.from_numpy(np.stack([actions[s : s + 5] for s in starts])),
                torch.from_numpy(np.stack([robot_obs[s : s + 1] for s in starts])),
            )
        x, obs = windows
        opt = torch.optim.Adam(policy.parameters(), lr)
        policy.train()
        for _ in range(train_steps):
            loss, _ = policy.forward(
                {"action": x, "observation.state": obs, "action_is_pad": torch.zeros(x.shape[:2], dtype=torch.bool)}
            )
            opt.zero_grad()
            loss.backward()
            opt.step()
    policy.save_pretrained(folder)
    return folder


def tiny_spil_config(prior_path: Path | str | None, **overrides) -> SPILConfig:
    kwargs = dict(
        input_features=spil_input_features(), output_features=dict(ACTION_FEATURE), device="cpu",
        skill_prior_path=None if prior_path is None else str(prior_path),
        max_window_size=WINDOW, min_window_size=6, static_shift_pad=2, gripper_shift_pad=1,
        visual_features=8, language_embedding_dim=EMB, goal_hidden_dim=32, latent_goal_dim=8,
        plan_transformer_heads=2, plan_transformer_layers=1, plan_transformer_feedforward=32,
        plan_sequence_features=32, plan_proposal_hidden_dim=32, plan_proposal_layers=2,
        plan_categoricals=4, plan_classes=4, clip_projection_dim=8, skill_selector_hidden_dim=32,
        base_skill_selector_hidden_dim=16, language_encoder_hidden_dim=32, language_encoder_dim=8,
        replan_every=10,
    )  # fmt: skip
    kwargs.update(overrides)
    return SPILConfig(**kwargs)


def informative_images(action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera frames from which the action can be read by HULC's encoders: the static camera's spatial
    softmax sees positions (a bright blob placed by the translation), the gripper camera's MLP head sees
    colours (rotation and gripper) and a blob placed by the remaining two pose dims."""

    def blob(u: float, v: float, image: int) -> np.ndarray:
        grid, c = np.arange(image, dtype=np.float32), (image - 1) / 2
        y, x = c + 0.35 * image * v, c + 0.35 * image * u
        return np.exp(-((grid[:, None] - y) ** 2 + (grid[None, :] - x) ** 2) / (image / 4.0))

    static = np.zeros((STATIC, STATIC, 3), dtype=np.float32)
    static[..., 0] = blob(action[0], action[1], STATIC)
    static[..., 1] = blob(action[1], action[2], STATIC)
    static[..., 2] = blob(action[2], action[0], STATIC)
    gripper = np.empty((IMAGE, IMAGE, 3), dtype=np.float32)
    gripper[..., 0] = 0.5 + 0.4 * action[3]
    gripper[..., 1] = 0.5 + 0.4 * action[6]
    gripper[..., 2] = blob(action[4], action[5], IMAGE)
    return (static * 255).astype(np.uint8), (gripper * 255).astype(np.uint8)


def sentence_vector(sentence: str) -> torch.Tensor:
    """A fixed stand-in sentence embedding per string (the real embedder is tested in test_language.py)."""
    seed = sum(ord(ch) * (i + 1) for i, ch in enumerate(sentence)) % (2**31)
    return torch.randn(EMB, generator=torch.Generator().manual_seed(seed))


def window_batch(n_play: int, n_lang: int, seed: int = 0, window: int = WINDOW, observable: bool = False) -> dict:
    """A training batch of synthetic windows: n_play play windows then n_lang language windows.

    ``observable``: windows start at segment boundaries and hold no gripper flip, so each N_h = 5 skill is one
    constant action that its first frame shows (a flip's timing inside a grasp segment is random, which no
    policy can read from the skill's first frame)."""
    gen = torch.Generator().manual_seed(seed)
    actions, robot_obs = synthetic_arrays(seed=seed, episode_len=240 if observable else 120)
    b = n_play + n_lang
    candidates = torch.arange(0, len(actions) - window)
    if observable:
        flips = np.abs(np.diff(actions[:, 6])) > 0
        keep = [s for s in candidates.tolist() if s % 5 == 0 and not flips[s : s + window - 1].any()]
        candidates = torch.tensor(keep)
    starts = candidates[torch.randint(0, len(candidates), (b,), generator=gen)].tolist()
    act = torch.from_numpy(np.stack([actions[s : s + window] for s in starts]))
    obs = torch.from_numpy(np.stack([robot_obs[s : s + window] for s in starts]))
    static, gripper = [], []
    for s in starts:
        frames = [informative_images(actions[s + t]) for t in range(window)]
        static.append(np.stack([f[0] for f in frames]))
        gripper.append(np.stack([f[1] for f in frames]))
    to_img = lambda x: torch.from_numpy(np.stack(x)).permute(0, 1, 4, 2, 3).float() / 255  # noqa: E731
    tasks = [NO_INSTRUCTION] * n_play + [f"instruction {i % 2}" for i in range(n_lang)]
    return {
        "observation.images.static": to_img(static),
        "observation.images.gripper": to_img(gripper),
        "observation.state": obs,
        "action": act,
        "action_is_pad": torch.zeros(b, window, dtype=torch.bool),
        "task": tasks,
        OBS_LANGUAGE_EMBEDDING: torch.stack(
            [torch.zeros(EMB) if t == NO_INSTRUCTION else sentence_vector(t) for t in tasks]
        ),
    }


def observation(task: str = "open the drawer", seed: int = 0, batch: int = 1) -> dict:
    """One inference-time observation (B = batch) as lerobot-eval hands it to the policy after preprocessing."""
    gen = torch.Generator().manual_seed(seed)
    state = torch.zeros(batch, 15)
    state[:, 0:3] = torch.tensor([0.02, -0.23, 0.56])
    state[:, 3:6] = torch.tensor([3.09, -0.03, 1.55])
    return {
        "observation.images.static": torch.rand(batch, 3, STATIC, STATIC, generator=gen),
        "observation.images.gripper": torch.rand(batch, 3, IMAGE, IMAGE, generator=gen),
        "observation.state": state,
        "task": [task] * batch,
        OBS_LANGUAGE_EMBEDDING: sentence_vector(task).expand(batch, EMB).clone(),
    }


def eval_action_loss(policy, batch: dict) -> float:
    """The action loss in eval mode (no truncation, no shifts, the plan's mode)."""
    policy.eval()
    with torch.no_grad():
        return policy.forward(batch)[1]["action_loss"]


def overfit(policy, batch: dict, steps: int, lr: float = 3e-3) -> tuple[float, float]:
    """Adam on one fixed batch for ``steps`` steps; the eval-mode action loss before and after."""
    optimizer = torch.optim.Adam(policy.get_optim_params(), lr)
    start = eval_action_loss(policy, batch)
    policy.train()
    for _ in range(steps):
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return start, eval_action_loss(policy, batch)
