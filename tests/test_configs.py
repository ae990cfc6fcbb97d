"""Every preset in configs/ parses through lerobot-train's / lerobot-eval's own config loading and holds only
differences from the defaults (so that what a preset shows is what it changes)."""

import dataclasses
import sys
from pathlib import Path

import draccus
import pytest
import yaml
from lerobot.configs.eval import EvalPipelineConfig
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.train import TrainPipelineConfig
from lerobot.envs.configs import EnvConfig

import lerobot_spil  # noqa: F401  (registers the policy and env types)

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
POLICY_PRESETS = sorted((CONFIGS / "policy").glob("*.yaml"))
ENV_PRESETS = sorted((CONFIGS / "env").glob("*.yaml"))
# Resolved per machine (LeRobot picks cuda, mps or cpu when unset): stating it is always a choice.
MACHINE_DEPENDENT = {("policy", "device")}


def test_every_file_in_configs_is_covered():
    assert sorted(CONFIGS.rglob("*")) == sorted([*POLICY_PRESETS, *ENV_PRESETS, CONFIGS / "policy", CONFIGS / "env"])
    assert POLICY_PRESETS and ENV_PRESETS


def _leaves(tree: dict, prefix: tuple[str, ...] = ()):
    for key, value in tree.items():
        if isinstance(value, dict):
            yield from _leaves(value, (*prefix, key))
        else:
            yield (*prefix, key), value


def _field_default(cls, name: str):
    field = {f.name: f for f in dataclasses.fields(cls)}[name]
    assert field.default is not dataclasses.MISSING or field.default_factory is not dataclasses.MISSING, name
    return field.default if field.default is not dataclasses.MISSING else field.default_factory()


def _default(pipeline_cls, choice_cls, key: tuple[str, ...]):
    """The default a preset's ``key`` overrides: the chosen policy/env type's field default, else the pipeline's."""
    if key[0] in ("policy", "env"):
        value = _field_default(choice_cls, key[1])
        rest = key[2:]
    else:
        value = _field_default(pipeline_cls, key[0])
        rest = key[1:]
    for name in rest:
        value = _field_default(type(value), name)
    return list(value) if isinstance(value, tuple) else value


def _check_only_differences(path: Path, pipeline_cls, choice_cls) -> None:
    restated = [
        ".".join(key)
        for key, value in _leaves(yaml.safe_load(path.read_text()))
        if key[-1] != "type" and key not in MACHINE_DEPENDENT and _default(pipeline_cls, choice_cls, key) == value
    ]
    assert not restated, f"{path.name} restates defaults: {restated}"


def _train_config(path: Path, tmp_path: Path) -> TrainPipelineConfig:
    """What lerobot-train's parser decodes from ``--config_path=path`` plus the required dataset overrides,
    without building its argparse help (seconds per file): the YAML merged with the overrides, draccus-decoded."""
    tree = yaml.safe_load(path.read_text())
    tree["dataset"] = {"repo_id": f"local/{path.stem}", "root": str(tmp_path / "data")}
    tree["output_dir"] = str(tmp_path / "out")
    return draccus.decode(TrainPipelineConfig, tree)


def test_decoding_equals_lerobot_train_parsing(tmp_path, monkeypatch):
    """``_train_config`` gives what lerobot-train itself builds (TrainPipelineConfig.from_pretrained, as its
    parser.wrap does for --config_path), checked on the preset with the most fields."""
    path = CONFIGS / "policy" / "spil_sanity_cpu.yaml"
    cli = [
        f"--dataset.repo_id=local/{path.stem}",
        f"--dataset.root={tmp_path / 'data'}",
        f"--output_dir={tmp_path / 'out'}",
    ]
    monkeypatch.setattr(sys, "argv", ["lerobot-train", f"--config_path={path}", *cli])
    parsed = TrainPipelineConfig.from_pretrained(str(path), cli_args=cli)
    assert draccus.encode(parsed) == draccus.encode(_train_config(path, tmp_path))


@pytest.mark.parametrize("path", POLICY_PRESETS, ids=lambda p: p.name)
def test_policy_preset_builds_a_valid_train_config(path, tmp_path, monkeypatch):
    # validate() reads sys.argv again for --policy.path / --config_path, as under lerobot-train
    monkeypatch.setattr(sys, "argv", ["lerobot-train", f"--config_path={path}"])
    cfg = _train_config(path, tmp_path)
    cfg.validate()
    raw = yaml.safe_load(path.read_text())
    assert cfg.policy.type == raw["policy"]["type"]
    for key, value in _leaves(raw):
        obj = cfg
        for name in key:
            obj = getattr(obj, name)
        assert (list(obj) if isinstance(obj, tuple) else obj) == value, (path.name, key)
    assert cfg.optimizer is not None and cfg.optimizer.lr == cfg.policy.optimizer_lr
    _check_only_differences(path, TrainPipelineConfig, PreTrainedConfig.get_choice_class(raw["policy"]["type"]))


@pytest.mark.parametrize("path", ENV_PRESETS, ids=lambda p: p.name)
def test_env_preset_builds_a_valid_eval_config(path, monkeypatch):
    # lerobot-eval decodes --config_path with draccus into EvalPipelineConfig; no --policy.path: a scratch policy
    monkeypatch.setattr(sys, "argv", ["lerobot-eval", f"--config_path={path}"])
    raw = yaml.safe_load(path.read_text())
    cfg = draccus.decode(EvalPipelineConfig, yaml.safe_load(path.read_text()))
    assert cfg.env.type == raw["env"]["type"]
    for key, value in _leaves(raw):
        obj = cfg
        for name in key:
            obj = getattr(obj, name)
        assert obj == value, (path.name, key)
    assert set(cfg.env.features_map) == set(cfg.env.features)
    _check_only_differences(path, EvalPipelineConfig, EnvConfig.get_choice_class(raw["env"]["type"]))


def test_lerobot_eval_parses_an_env_preset(monkeypatch):
    """The env presets through lerobot-eval's own parser (draccus.parse with the file, as parser.wrap calls it)."""
    path = CONFIGS / "env" / "calvin_d_state_lh_mtlc.yaml"
    monkeypatch.setattr(sys, "argv", ["lerobot-eval", f"--config_path={path}"])
    parsed = draccus.parse(config_class=EvalPipelineConfig, config_path=str(path), args=[])
    decoded = draccus.decode(EvalPipelineConfig, yaml.safe_load(path.read_text()))
    for part in ("env", "eval"):
        assert draccus.encode(getattr(parsed, part)) == draccus.encode(getattr(decoded, part)), part


def test_a_restated_default_is_caught(tmp_path):
    """The check above can fail: a preset that restates a default is named with the key."""
    preset = tmp_path / "restated.yaml"
    preset.write_text("policy:\n  type: spil\n  gamma_1: 0.005\n  gamma_2: 0.001\nseed: 1000\n")
    with pytest.raises(AssertionError, match=r"restates defaults: \['policy.gamma_1', 'seed'\]"):
        _check_only_differences(preset, TrainPipelineConfig, PreTrainedConfig.get_choice_class("spil"))
