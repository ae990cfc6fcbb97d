"""What the spil and hulc policies share (``policies/pretrained_hulc_encoder.py``): constructors that leave their
config as given, strict checkpoint loading, and loading with lerobot-train's resume config."""

import copy

import pytest
import torch
from safetensors.torch import load_file, save_file

from _spil_helpers import observation, one_thread, save_prior, tiny_spil_config  # noqa: F401
from lerobot_spil.policies.hulc.modeling_hulc import HULCPolicy
from lerobot_spil.policies.spil.modeling_spil import SPILPolicy
from test_hulc import tiny_hulc_config


@pytest.fixture(scope="module")
def prior_dir(tmp_path_factory):
    return save_prior(tmp_path_factory.mktemp("prior") / "pretrained_model")


def _config(policy_type: str, prior_dir):
    return tiny_spil_config(prior_dir) if policy_type == "spil" else tiny_hulc_config(state=False)


POLICIES = {"spil": SPILPolicy, "hulc": HULCPolicy}


@pytest.mark.parametrize("policy_type", POLICIES)
def test_the_constructor_leaves_the_given_config_as_it_is(policy_type, prior_dir):
    config = _config(policy_type, prior_dir)
    before = copy.deepcopy(config)
    policy = POLICIES[policy_type](config)
    assert config == before
    if policy_type == "spil":  # the policy's own copy records the stage-1 prior it was built with
        assert config.skill_prior_config is None and config.skill_horizon is None
        assert policy.config.skill_prior_config["type"] == "spil_skill_prior" and policy.config.skill_horizon == 5


@pytest.mark.parametrize("policy_type", POLICIES)
def test_a_checkpoint_missing_or_adding_weights_is_an_error(policy_type, prior_dir, tmp_path):
    torch.manual_seed(0)
    POLICIES[policy_type](_config(policy_type, prior_dir)).save_pretrained(tmp_path / "policy")
    weights_file = tmp_path / "policy" / "model.safetensors"
    weights = load_file(weights_file)
    left_out = "skill_generator" if policy_type == "spil" else "action_decoder"
    save_file({k: v for k, v in weights.items() if left_out not in k}, weights_file)
    with pytest.raises(ValueError, match=f"model.safetensors: lacks .* {policy_type} weights, e.g. .*{left_out}"):
        POLICIES[policy_type].from_pretrained(tmp_path / "policy")
    save_file({**weights, "model.not_a_weight": torch.zeros(2)}, weights_file)
    with pytest.raises(RuntimeError, match="not_a_weight"):
        POLICIES[policy_type].from_pretrained(tmp_path / "policy")


def test_spil_loads_with_a_run_config_that_has_not_recorded_the_prior(prior_dir, tmp_path):
    """lerobot-train --resume rebuilds the policy from the run's train_config.json, whose policy config is the one
    the user gave (no recorded stage-1 config): the checkpoint's own config.json supplies it, and the stage-1
    folder is never read again."""
    torch.manual_seed(0)
    policy = SPILPolicy(tiny_spil_config(prior_dir)).eval()
    policy.save_pretrained(tmp_path / "spil")
    run_config = tiny_spil_config(tmp_path / "stage_1_gone")
    loaded = SPILPolicy.from_pretrained(tmp_path / "spil", config=run_config)
    assert run_config.skill_prior_config is None  # left as given
    assert loaded.config.skill_prior_config == policy.config.skill_prior_config
    acted = []
    for p in (policy, loaded):
        p.reset()
        torch.manual_seed(3)
        acted.append(torch.stack([p.select_action(observation(seed=i)) for i in range(7)]))
    assert torch.equal(acted[0], acted[1])
