"""Configs saved before the KL-weight renames keep loading, with the same effective values, through every way
LeRobot reads them: ``PreTrainedConfig.from_pretrained``, lerobot-train's ``--config_path`` / ``--resume``,
lerobot-eval's ``--policy.path``, and stage 2's recorded stage-1 config.

Renames: stage 1 (``spil_skill_prior``) ``kl_beta`` → ``beta_1``, ``skill_beta`` → ``beta_2``, ``kl_balance`` v →
``kl_balancing_mix`` 1 − v (the old α weighed the posterior side); stage 2 / HULC ``kl_beta`` → ``plan_kl_beta``.
The old files are real ones written by the current code with the keys renamed back.
"""

import json
import logging
import sys
from pathlib import Path

import draccus
import pytest
import yaml
from lerobot.configs import PreTrainedConfig
from lerobot.configs.eval import EvalPipelineConfig
from lerobot.configs.train import TrainPipelineConfig

from _spil_helpers import ACTION_FEATURE, save_prior, spil_input_features, tiny_prior_config
from lerobot_spil.policies.hulc.configuration_hulc import HULCConfig
from lerobot_spil.policies.skill_prior.checkpoint import skill_prior_config_from_dict, skill_prior_config_to_dict
from lerobot_spil.policies.skill_prior.configuration_skill_prior import SkillPriorConfig
from lerobot_spil.policies.spil.configuration_spil import SPILConfig

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
OLD_NAMES = ("kl_beta", "skill_beta", "kl_balance")


def _as_old_stage1(raw: dict, kl_balance: float | None) -> dict:
    """A stage-1 config dict as the code before the rename wrote it: old keys, no new ones."""
    old = {k: v for k, v in raw.items() if k not in OLD_NAMES}
    old["kl_beta"], old["skill_beta"] = old.pop("beta_1"), old.pop("beta_2")
    old.pop("kl_balancing_mix")
    old["kl_balance"] = kl_balance
    return old


def _as_old_stage2(raw: dict) -> dict:
    old = {k: v for k, v in raw.items() if k != "kl_beta"}
    old["kl_beta"] = old.pop("plan_kl_beta")
    return old


def _rewrite(path: Path, change) -> None:
    path.write_text(json.dumps(change(json.loads(path.read_text())), indent=4))


@pytest.mark.parametrize("kl_balance, mix", [(0.8, 0.2), (None, None)])
def test_an_old_stage1_config_json_loads_with_the_same_values(kl_balance, mix, tmp_path, caplog):
    folder = save_prior(tmp_path / "prior", beta_1=3e-4, beta_2=2e-3)
    saved = json.loads((folder / "config.json").read_text())
    assert (saved["beta_1"], saved["beta_2"], saved["kl_balancing_mix"]) == (3e-4, 2e-3, None)
    assert all(saved[name] is None for name in OLD_NAMES)  # the old names are never written with a value
    _rewrite(folder / "config.json", lambda raw: _as_old_stage1(raw, kl_balance))
    assert "beta_1" not in json.loads((folder / "config.json").read_text())

    with caplog.at_level(logging.WARNING):
        config = PreTrainedConfig.from_pretrained(folder)
    assert isinstance(config, SkillPriorConfig)
    assert (config.beta_1, config.beta_2) == (3e-4, 2e-3)
    assert config.kl_balancing_mix == mix
    assert all(getattr(config, name) is None for name in OLD_NAMES)
    assert "`kl_beta` is the old name of `beta_1`" in caplog.text
    assert ("`kl_balance` is the old name of `kl_balancing_mix`" in caplog.text) == (kl_balance is not None)
    # Saved again, it is a new-style config.
    assert json.loads(json.dumps(skill_prior_config_to_dict(config)))["beta_1"] == 3e-4


def test_the_stage1_config_recorded_by_an_old_spil_checkpoint_loads():
    """A spil config.json records its stage-1 config (``skill_prior_config``); an old record reads the same."""
    new = tiny_prior_config(beta_1=5e-5, kl_balancing_mix=0.3)
    old = _as_old_stage1(skill_prior_config_to_dict(new), kl_balance=0.7)
    config = skill_prior_config_from_dict(old)
    assert (config.beta_1, config.beta_2) == (5e-5, new.beta_2)
    assert config.kl_balancing_mix == pytest.approx(0.3)


@pytest.mark.parametrize("config_cls", [SPILConfig, HULCConfig], ids=["spil", "hulc"])
def test_an_old_stage2_config_json_loads_with_the_same_plan_kl_beta(config_cls, tmp_path):
    config_cls(device="cpu", plan_kl_beta=2e-3)._save_pretrained(tmp_path)
    _rewrite(tmp_path / "config.json", _as_old_stage2)
    config = PreTrainedConfig.from_pretrained(tmp_path)
    assert isinstance(config, config_cls)
    assert (config.plan_kl_beta, config.kl_beta, config.kl_balancing_mix) == (2e-3, None, 0.8)


def test_old_and_new_names_with_different_values_are_refused(tmp_path):
    with pytest.raises(ValueError, match=r"`kl_beta` is the old name of `beta_1`.*kl_beta=0\.001.*beta_1=0\.002"):
        SkillPriorConfig(device="cpu", kl_beta=1e-3, beta_1=2e-3)
    with pytest.raises(
        ValueError, match=r"`kl_balance` is the old name of `kl_balancing_mix`.*= kl_balancing_mix=0\.2"
    ):
        SkillPriorConfig(device="cpu", kl_balance=0.8, kl_balancing_mix=0.8)
    with pytest.raises(ValueError, match=r"`kl_beta` is the old name of `plan_kl_beta`"):
        HULCConfig(device="cpu", kl_beta=1e-3, plan_kl_beta=2e-3)
    # The same value under both names is one value; an old name alone works (with a warning), as on the CLI.
    assert SkillPriorConfig(device="cpu", kl_balance=0.8, kl_balancing_mix=0.2).kl_balancing_mix == pytest.approx(0.2)
    assert HULCConfig(device="cpu", kl_beta=0.02).plan_kl_beta == 0.02
    # An old config.json and a command-line value of the new name that disagree: refused, naming both.
    SPILConfig(device="cpu", plan_kl_beta=2e-3)._save_pretrained(tmp_path)
    _rewrite(tmp_path / "config.json", _as_old_stage2)
    with pytest.raises(Exception) as info:
        PreTrainedConfig.from_pretrained(tmp_path, cli_overrides=["--plan_kl_beta=0.004"])
    assert "kl_beta=0.002" in str(info.value.__cause__) and "plan_kl_beta=0.004" in str(info.value.__cause__)


def test_lerobot_train_resumes_from_an_old_train_config_json(tmp_path, monkeypatch):
    """``lerobot-train --config_path=<checkpoint>/pretrained_model/train_config.json --resume=true``: LeRobot's
    own TrainPipelineConfig.from_pretrained and validate(), on a train_config.json of a stage-1 run."""
    pretrained = tmp_path / "out" / "checkpoints" / "000010" / "pretrained_model"
    save_prior(pretrained, beta_1=3e-4)
    monkeypatch.setattr(sys, "argv", ["lerobot-train"])
    policy = json.loads((pretrained / "config.json").read_text())
    tree = {"dataset": {"repo_id": "local/old", "root": str(tmp_path / "data")}, "policy": policy, "steps": 20}
    tree["output_dir"] = str(tmp_path / "out")
    fresh = draccus.decode(TrainPipelineConfig, tree)
    fresh.output_dir = tmp_path / "new"
    fresh.validate()  # as lerobot-train, before it writes train_config.json
    fresh._save_pretrained(pretrained)
    _rewrite(pretrained / "train_config.json", lambda raw: {**raw, "policy": _as_old_stage1(raw["policy"], 0.8)})
    _rewrite(pretrained / "config.json", lambda raw: _as_old_stage1(raw, 0.8))

    cli = ["--resume=true"]
    monkeypatch.setattr(sys, "argv", ["lerobot-train", f"--config_path={pretrained / 'train_config.json'}", *cli])
    cfg = TrainPipelineConfig.from_pretrained(str(pretrained / "train_config.json"), cli_args=cli)
    cfg.validate()
    assert cfg.resume and cfg.policy.pretrained_path == pretrained
    assert (cfg.policy.beta_1, cfg.policy.beta_2) == (3e-4, fresh.policy.beta_2)
    assert cfg.policy.kl_balancing_mix == pytest.approx(0.2) and cfg.policy.kl_balance is None


def test_lerobot_eval_loads_an_old_spil_config_json(tmp_path, monkeypatch):
    """``lerobot-eval --policy.path=<folder> --config_path=configs/env/...``: EvalPipelineConfig reads the policy
    with PreTrainedConfig.from_pretrained, as lerobot-eval does."""
    SPILConfig(
        device="cpu", plan_kl_beta=1e-4, input_features=spil_input_features(), output_features=dict(ACTION_FEATURE)
    )._save_pretrained(tmp_path)
    _rewrite(tmp_path / "config.json", _as_old_stage2)
    env_preset = CONFIGS / "env" / "calvin_d_state_lh_mtlc.yaml"
    monkeypatch.setattr(sys, "argv", ["lerobot-eval", f"--config_path={env_preset}", f"--policy.path={tmp_path}"])
    cfg = draccus.decode(EvalPipelineConfig, yaml.safe_load(env_preset.read_text()))
    assert isinstance(cfg.policy, SPILConfig) and cfg.policy.pretrained_path == tmp_path
    assert (cfg.policy.plan_kl_beta, cfg.policy.kl_beta) == (1e-4, None)
