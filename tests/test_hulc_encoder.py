"""The shared f_Φ's observation settings (images, or CALVIN's state setting) and their bad inputs, for both
policies: a state dataset without scene_obs, and a policy of one setting given observations of the other."""

import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy

from _spil_helpers import observation, one_thread, save_prior, tiny_spil_config  # noqa: F401
from _state_helpers import STATE_INPUT_FEATURES, make_state_dataset, state_observation
from lerobot_spil.datasets.schema import ENV_STATE
from lerobot_spil.policies.hulc.configuration_hulc import HULCConfig
from lerobot_spil.policies.spil.configuration_spil import SPILConfig
from lerobot_spil.policies.spil.modeling_spil import SPILPolicy
from test_hulc import make_hulc


@pytest.fixture(scope="module")
def prior_dir(tmp_path_factory):
    return save_prior(tmp_path_factory.mktemp("prior") / "pretrained_model")


def _spil(prior_dir, state: bool) -> SPILPolicy:
    torch.manual_seed(0)
    features = {"input_features": dict(STATE_INPUT_FEATURES), "state_obs_features": 16} if state else {}
    policy = SPILPolicy(tiny_spil_config(prior_dir, **features))
    return policy.eval()


@pytest.mark.parametrize("policy_type", ["spil", "hulc"])
def test_a_state_dataset_without_scene_obs_is_refused_when_the_policy_is_built(policy_type, prior_dir, tmp_path):
    """lerobot-train's own make_policy on a dataset without cameras and without observation.environment_state:
    the error names the missing key and the setting that needs it, before any training step."""
    make_state_dataset(tmp_path / "data", num_episodes=1, episode_len=10, language_fraction=0.0, drop=(ENV_STATE,))
    meta = LeRobotDatasetMetadata("local/state_synthetic", root=tmp_path / "data")
    if policy_type == "spil":
        config = SPILConfig(device="cpu", skill_prior_path=str(prior_dir), visual_features=8, latent_goal_dim=8,
                            plan_transformer_heads=2, state_obs_features=16)  # fmt: skip
    else:
        config = HULCConfig(device="cpu", plan_transformer_heads=2, state_obs_features=16)
    with pytest.raises(
        ValueError, match=r"state setting, which needs 'observation.environment_state' \(CALVIN scene_obs"
    ):
        make_policy(config, ds_meta=meta)


@pytest.mark.parametrize("policy_type", ["spil", "hulc"])
def test_an_image_policy_given_state_observations_names_the_missing_camera(policy_type, prior_dir):
    policy = _spil(prior_dir, state=False) if policy_type == "spil" else make_hulc(state=False).eval()
    with pytest.raises(ValueError, match=(
        rf"this {policy_type} policy acts in the image setting .*the input has no 'observation.images.static'.*"
        r"--env.obs_type=pixels_agent_pos"
    )):  # fmt: skip
        policy.select_action(state_observation())


@pytest.mark.parametrize("policy_type", ["spil", "hulc"])
def test_a_state_policy_given_camera_observations_or_no_scene_obs_is_refused(policy_type, prior_dir):
    policy = _spil(prior_dir, state=True) if policy_type == "spil" else make_hulc(state=True).eval()
    with_cameras = {**observation(), ENV_STATE: state_observation()[ENV_STATE]}
    with pytest.raises(ValueError, match=r"CALVIN's state setting .*carries camera images .*--env.obs_type=state"):
        policy.select_action(with_cameras)
    no_scene = state_observation()
    del no_scene[ENV_STATE]
    with pytest.raises(ValueError, match=r"state setting .*the input has no 'observation.environment_state'"):
        policy.select_action(no_scene)
    policy.reset()
    assert policy.select_action(state_observation()).shape == (1, 7)  # its own setting still acts


def test_a_training_batch_of_the_other_setting_names_the_missing_key(prior_dir):
    from _spil_helpers import window_batch

    policy = _spil(prior_dir, state=True)
    with pytest.raises(ValueError, match=r"state setting .*no 'observation.environment_state'"):
        policy.forward(window_batch(1, 1))
    batch = window_batch(1, 1)
    batch["observation.images.static"] = batch["observation.images.static"][:, 0]  # frames instead of windows
    with pytest.raises(ValueError, match=r"'observation.images.static' has shape .* training expects windows"):
        _spil(prior_dir, state=False).forward(batch)
