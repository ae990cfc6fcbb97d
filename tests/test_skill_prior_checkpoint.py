"""Reading a stage-1 checkpoint (``policies/skill_prior/checkpoint.py``): the folder, its config, the frozen f_θ and
f_κ, and the errors that name the file and what a stage-1 folder holds."""

import json
import shutil

import pytest
import torch

from _spil_helpers import one_thread, save_prior  # noqa: F401
from lerobot_spil.policies.skill_prior.checkpoint import (
    load_skill_networks,
    read_skill_prior_config,
    resolve_skill_prior_folder,
    skill_prior_config_from_dict,
    skill_prior_config_to_dict,
)
from lerobot_spil.policies.skill_prior.modeling_skill_prior import SkillPriorPolicy


@pytest.fixture(scope="module")
def prior_dir(tmp_path_factory):
    return save_prior(tmp_path_factory.mktemp("prior") / "pretrained_model", train_steps=3)


def test_the_networks_carry_the_checkpoints_weights_and_the_config_round_trips(prior_dir):
    folder = resolve_skill_prior_folder(str(prior_dir))
    config = read_skill_prior_config(folder)
    assert skill_prior_config_from_dict(skill_prior_config_to_dict(config)) == config
    generator, locator = load_skill_networks(folder, config)
    stored = SkillPriorPolicy.from_pretrained(prior_dir).model
    for ours, theirs in ((generator, stored.generator), (locator, stored.locator)):
        assert ours.state_dict().keys() == theirs.state_dict().keys()
        assert all(torch.equal(v, theirs.state_dict()[k]) for k, v in ours.state_dict().items())


def test_bad_folders_give_clear_errors(prior_dir, tmp_path):
    with pytest.raises(FileNotFoundError, match="no such folder"):
        resolve_skill_prior_folder(str(tmp_path / "does_not_exist"))
    with pytest.raises(ValueError, match="is a file; expected a spil_skill_prior checkpoint folder"):
        resolve_skill_prior_folder(str(prior_dir / "config.json"))
    other = shutil.copytree(prior_dir, tmp_path / "act")
    config = json.loads((other / "config.json").read_text())
    (other / "config.json").write_text(json.dumps({**config, "type": "act"}))
    with pytest.raises(ValueError, match="policy type 'act', expected 'spil_skill_prior'"):
        read_skill_prior_config(other)
    (other / "config.json").unlink()
    with pytest.raises(FileNotFoundError, match="config.json: missing"):
        read_skill_prior_config(other)
    prior_config = read_skill_prior_config(prior_dir)
    no_weights = shutil.copytree(prior_dir, tmp_path / "no_weights")
    (no_weights / "model.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match="model.safetensors: missing"):
        load_skill_networks(no_weights, prior_config)
    bigger = read_skill_prior_config(prior_dir)
    bigger.decoder_hidden_dim *= 2
    with pytest.raises(ValueError, match="weights under 'model.generator.' do not fit the stage-1 config"):
        load_skill_networks(prior_dir, bigger)
