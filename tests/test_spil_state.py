"""SPIL in CALVIN's state setting: a dataset without cameras selects the robot_obs + scene_obs encoder."""

import math

import pytest
import torch

from _spil_helpers import one_thread, overfit, save_prior, skill_windows, tiny_spil_config  # noqa: F401
from _state_helpers import STATE_INPUT_FEATURES, state_observation, state_stats, state_window_batch
from lerobot_spil.datasets.schema import ENV_STATE, STATE
from lerobot_spil.policies.spil.encoders import STATE_OBS_EULER, STATE_OBS_MIN_STD, STATE_OBS_NORMALISED
from lerobot_spil.policies.spil.modeling_spil import SPILPolicy


@pytest.fixture(scope="module")
def prior_dir(tmp_path_factory):
    return save_prior(tmp_path_factory.mktemp("prior") / "pretrained_model")


def state_policy(prior_dir, stats: dict | None = None, **overrides) -> SPILPolicy:
    torch.manual_seed(0)
    config = tiny_spil_config(prior_dir, input_features=dict(STATE_INPUT_FEATURES), state_obs_hidden_dim=32,
                              state_obs_features=16, **overrides)  # fmt: skip
    return SPILPolicy(config, dataset_stats=stats)


def test_no_camera_feature_selects_the_state_encoder(prior_dir):
    policy = state_policy(prior_dir)
    model = policy.model
    assert policy.config.observation_setting == "state" and policy.config.perceptual_dim == 16
    assert model.state_obs_encoder is not None
    assert model.static_encoder is None and model.gripper_encoder is None and model.state_encoder is None
    assert not any(k.startswith(("static_encoder", "gripper_encoder")) for k in model.state_dict())
    # The rest of f_Φ runs on the state embedding: plan recognition's width, the visual goal encoder's input.
    assert model.plan_recognition.position.shape[-1] == 16
    assert model.visual_goal_encoder.net[0][0].in_features == 16


def test_state_is_normalised_with_the_dataset_stats_and_angles_do_not_jump(prior_dir):
    batch = state_window_batch(2, 2)
    stats = state_stats(batch)
    policy = state_policy(prior_dir, stats)
    encoder = policy.model.state_obs_encoder
    mean = torch.cat([stats[STATE]["mean"], stats[ENV_STATE]["mean"]])
    std = torch.cat([stats[STATE]["std"], stats[ENV_STATE]["std"]])
    torch.testing.assert_close(encoder.mean, mean[STATE_OBS_NORMALISED])
    torch.testing.assert_close(encoder.std, std[STATE_OBS_NORMALISED].clamp_min(STATE_OBS_MIN_STD))
    assert (std[STATE_OBS_NORMALISED] == 0).any()  # constant columns (blocks that never move) get the floor
    # A TCP roll just below +π and just above −π is the same orientation: nearly the same embedding, while the
    # raw angle differs by almost 2π.
    obs = state_observation()
    below, above = obs[STATE].clone(), obs[STATE].clone()
    below[:, 3], above[:, 3] = math.pi - 1e-3, -math.pi + 1e-3
    assert 3 in STATE_OBS_EULER
    with torch.no_grad():
        e_below = encoder(below, obs[ENV_STATE])
        e_above = encoder(above, obs[ENV_STATE])
        e_moved = encoder(below + torch.tensor([0.05] + [0.0] * 14), obs[ENV_STATE])  # 5 cm in x
    assert (e_below - e_above).abs().max() < 0.1 * (e_below - e_moved).abs().max()


@pytest.mark.slow  # fits a prior and trains SPIL for a few hundred steps
def test_state_only_spil_overfits_a_few_windows(tmp_path):
    """Stage 1 then stage 2 on the same windows, no cameras: the action loss falls by at least 90%."""
    batch = state_window_batch(3, 3, seed=5, observable=True)
    prior = save_prior(tmp_path / "prior", train_steps=300, windows=skill_windows(batch))
    policy = state_policy(prior, state_stats(batch), min_window_size=10, plan_transformer_dropout=0.0)
    start, end = overfit(policy, batch, steps=150)
    assert end <= 0.1 * start, f"action loss {start:.4f} -> {end:.4f}"


def test_select_action_and_save_load_round_trip_on_state_observations(prior_dir, tmp_path):
    policy = state_policy(prior_dir, state_stats(state_window_batch(2, 2)))
    policy.eval()
    obs = state_observation(batch=2)
    n_h = policy.config.skill_horizon
    actions = torch.stack([policy.select_action(obs) for _ in range(2 * n_h)])
    assert actions.shape == (2 * n_h, 2, 7) and torch.isfinite(actions).all()
    assert set(actions[..., 6].unique().tolist()) <= {-1.0, 1.0}
    policy.save_pretrained(tmp_path / "spil")
    loaded = SPILPolicy.from_pretrained(tmp_path / "spil")
    assert loaded.config.observation_setting == "state"
    assert torch.equal(loaded.model.state_obs_encoder.mean, policy.model.state_obs_encoder.mean)
    assert torch.equal(loaded.model.state_obs_encoder.std, policy.model.state_obs_encoder.std)
    acted = []
    for p in (policy, loaded):
        p.reset()
        torch.manual_seed(1)
        acted.append(torch.stack([p.select_action(obs) for _ in range(n_h + 1)]))
    assert torch.equal(acted[0], acted[1])


@pytest.mark.slow
def test_lerobot_train_on_a_no_camera_dataset(tmp_path):
    """The real lerobot-train on a dataset without cameras: spil runs in the state setting, its loss falls, and
    the checkpoint holds the dataset's state statistics."""
    import json
    import re

    import yaml
    from safetensors.torch import load_file

    from _state_helpers import make_state_dataset
    from test_spil_train import BIN, TINY_POLICY, _run

    make_state_dataset(tmp_path / "data", num_episodes=4, episode_len=40)
    save_prior(tmp_path / "prior", train_steps=300)  # a prior that decodes the synthetic skills
    policy = {**TINY_POLICY, "state_obs_hidden_dim": 32, "state_obs_features": 16, "optimizer_lr": 3e-3,
              "play_batch_size": 4, "language_batch_size": 4}  # fmt: skip
    preset = {"policy": policy, "batch_size": 8, "num_workers": 0, "log_freq": 1, "env_eval_freq": 0, "seed": 3,
              "wandb": {"enable": False}}  # fmt: skip
    (tmp_path / "tiny.yaml").write_text(yaml.safe_dump(preset))
    result = _run(
        [
            str(BIN / "lerobot-train"),
            f"--config_path={tmp_path / 'tiny.yaml'}",
            f"--policy.skill_prior_path={tmp_path / 'prior'}",
            "--dataset.repo_id=local/state_synthetic",
            f"--dataset.root={tmp_path / 'data'}",
            f"--output_dir={tmp_path / 'out'}",
            "--steps=120",  # at 60 the loss fell only to 0.72x its start on session 21's install (torch 2.11)
            "--save_freq=120",
        ],
        tmp_path,
    )
    losses = [float(x) for x in re.findall(r"\bloss:([0-9.]+)", result.stdout + result.stderr)]
    assert len(losses) >= 30, (result.stdout + result.stderr)[-3000:]
    assert sum(losses[-10:]) < 0.7 * sum(losses[:10]), losses
    model = tmp_path / "out" / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((model / "config.json").read_text())
    assert set(config["input_features"]) == {STATE, ENV_STATE}
    weights = load_file(model / "model.safetensors")
    stats = json.loads((tmp_path / "data" / "meta" / "stats.json").read_text())
    mean = torch.tensor(stats[STATE]["mean"] + stats[ENV_STATE]["mean"])
    torch.testing.assert_close(weights["model.state_obs_encoder.mean"], mean[STATE_OBS_NORMALISED])
    assert not any(k.startswith(("model.static_encoder", "model.gripper_encoder")) for k in weights)
