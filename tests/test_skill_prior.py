"""spil_skill_prior policy: registration, eq. 2 pieces, masking, frames, save/load, bad input."""

import copy
import json
from types import SimpleNamespace

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature, PreTrainedConfig
from lerobot.policies.factory import get_policy_class, make_pre_post_processors

from lerobot_spil.action_frames import tcp_to_world, world_to_tcp
from lerobot_spil.policies.skill_prior.configuration_skill_prior import SkillPriorConfig
from lerobot_spil.policies.skill_prior.modeling_skill_prior import (
    BaseSkillLocator,
    SkillGenerator,
    SkillPriorPolicy,
)
from lerobot_spil.policies.skill_prior.windows import pad_after, prepare_windows

SMALL = dict(encoder_hidden_dim=16, decoder_hidden_dim=16, locator_hidden_dim=8, locator_layers=2, device="cpu")


def features(action_shape=(7,), with_images=True):
    inputs = {"observation.state": PolicyFeature(FeatureType.STATE, (15,))}
    if with_images:
        inputs["observation.images.static"] = PolicyFeature(FeatureType.VISUAL, (3, 8, 8))
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, action_shape)}


def make_policy(**kwargs) -> SkillPriorPolicy:
    config = SkillPriorConfig(**{**SMALL, **kwargs})
    config.input_features, config.output_features = features()
    return SkillPriorPolicy(config)


def make_batch(batch_size=6, seed=0) -> dict:
    gen = torch.Generator().manual_seed(seed)
    state = torch.zeros(batch_size, 15)
    state[:, 3:6] = torch.tensor([3.09, -0.03, 1.55]) + 0.1 * torch.randn(batch_size, 3, generator=gen)
    actions = torch.rand(batch_size, 5, 7, generator=gen) * 2 - 1
    actions[..., 6] = torch.sign(actions[..., 6])
    return {
        "action": actions,
        "action_is_pad": torch.zeros(batch_size, 5, dtype=torch.bool),
        "observation.state": state,
        "episode_index": torch.arange(batch_size),
        "index": torch.arange(batch_size) * 10,
        "task": ["<play: no instruction>"] * batch_size,
    }


def test_registered_with_lerobot():
    assert PreTrainedConfig.get_choice_class("spil_skill_prior") is SkillPriorConfig
    assert get_policy_class("spil_skill_prior") is SkillPriorPolicy
    config = SkillPriorConfig(device="cpu")
    assert (config.skill_horizon, config.latent_dim, config.action_dim, config.action_frame) == (5, 20, 7, "tcp")
    assert config.action_delta_indices == [0, 1, 2, 3, 4]
    assert config.observation_delta_indices is None  # the sample's own state is the window's first frame
    assert SkillPriorConfig(frame_reference="per_step", device="cpu").observation_delta_indices == [0, 1, 2, 3, 4]
    assert config.drop_n_last_frames == 4 and not config.push_to_hub
    assert {m.value for m in config.normalization_mapping.values()} == {"IDENTITY"}


def test_images_are_dropped_from_the_inputs():
    policy = make_policy()
    assert list(policy.config.input_features) == ["observation.state"]


def test_processors_leave_state_and_action_raw():
    policy = make_policy()
    pre, post = make_pre_post_processors(policy.config, dataset_stats=None)
    batch = make_batch()
    out = pre(batch)
    torch.testing.assert_close(out["action"], batch["action"])
    torch.testing.assert_close(out["observation.state"], batch["observation.state"])


def test_networks_have_the_contract_shapes():
    policy = make_policy()
    assert isinstance(policy.model.generator, SkillGenerator) and isinstance(policy.model.locator, BaseSkillLocator)
    assert policy.model.generator(torch.zeros(4, 20)).shape == (4, 5, 7)
    mu, scale = policy.model.locator()
    assert mu.shape == scale.shape == (3, 20) and (scale > 0).all()
    assert torch.cdist(mu, mu)[~torch.eye(3, dtype=torch.bool)].min() > 0.1  # three distinct Gaussians at init


def test_forward_loss_is_eq2_and_logs_plain_floats():
    policy = make_policy(beta_1=0.5, beta_2=0.25)
    torch.manual_seed(0)
    loss, logs = policy.forward(make_batch())
    assert set(logs) == {
        "reconstruction_loss", "kl_loss", "skill_kl_loss",
        "label_share_translation", "label_share_rotation", "label_share_grasp",
    }  # fmt: skip
    assert all(isinstance(v, float) for v in logs.values())
    expected = logs["reconstruction_loss"] + 0.5 * logs["kl_loss"] + 0.25 * logs["skill_kl_loss"]
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    assert sum(v for k, v in logs.items() if k.startswith("label_share")) == pytest.approx(1.0)
    loss.backward()
    assert all(p.grad is not None for p in policy.model.locator.parameters())  # the locator learns from L_skill


def _gaussian_kl(mu_q, scale_q, mu_p, scale_p):
    """KL(N(mu_q, scale_q²) ‖ N(mu_p, scale_p²)) summed over the last dim, in closed form."""
    return (torch.log(scale_p / scale_q) + (scale_q**2 + (mu_q - mu_p) ** 2) / (2 * scale_p**2) - 0.5).sum(-1)


def test_eq2_regularisers_equal_the_closed_form_kls_of_the_known_gaussians():
    """L_reg and L_skill of eq. 2 computed here from the encoder's and the locator's Gaussians and the labels of
    eq. 1, with the closed-form Gaussian KL (float64), equal the logged terms."""
    policy = make_policy(locator_class_weights=(1.0, 2.0, 0.5))
    batch = make_batch()
    _, logs = policy.forward(batch)
    with torch.no_grad():
        x, lengths = prepare_windows(batch, policy.config)
        mu, scale = (t.double() for t in policy.model.encoder(x, lengths))
        p_mu, p_scale = (t.double() for t in policy.model.locator())
        labels = policy.model.labels(x, lengths).double()
    l_reg = _gaussian_kl(mu, scale, torch.zeros_like(mu), torch.ones_like(mu)).mean()
    kl_k = torch.stack([_gaussian_kl(mu, scale, p_mu[k], p_scale[k]) for k in range(3)], dim=-1)  # (B, 3)
    l_skill = (labels * torch.tensor([1.0, 2.0, 0.5], dtype=torch.float64) * kl_k).sum(-1).mean()
    assert logs["kl_loss"] == pytest.approx(l_reg.item(), rel=1e-5)
    assert logs["skill_kl_loss"] == pytest.approx(l_skill.item(), rel=1e-5)


def test_kl_balancing_sends_mix_of_the_base_skill_gradient_to_the_locator():
    """Stage 1 with kl_balancing_mix α (lerobot_spil/policies/kl_balancing.py): the base skill locator (the prior
    side of L_skill, and trained by nothing else) gets α of its unbalanced gradient; the logged terms keep their
    values. With α swapped the locator would get 1 − α."""
    alpha = 0.8
    grads, logs = [], []
    for mix in (None, alpha):
        torch.manual_seed(0)  # the same weights and the same sampled z
        policy = make_policy(kl_balancing_mix=mix)
        loss, log = policy.forward(make_batch())
        loss.backward()
        grads.append([p.grad.clone() for p in policy.model.locator.parameters()])
        logs.append(log)
    assert logs[1]["kl_loss"] == pytest.approx(logs[0]["kl_loss"], rel=1e-5)
    assert logs[1]["skill_kl_loss"] == pytest.approx(logs[0]["skill_kl_loss"], rel=1e-5)
    assert any(g.abs().sum() > 0 for g in grads[0])
    for got, full in zip(grads[1], grads[0], strict=True):
        torch.testing.assert_close(got, alpha * full, rtol=1e-4, atol=1e-8)


def test_the_constructor_leaves_the_given_config_as_it_is():
    """The policy keeps only the inputs the prior reads (its own copy of the config); the given one is unchanged."""
    config = SkillPriorConfig(**SMALL)
    config.input_features, config.output_features = features()
    before = copy.deepcopy(config)
    policy = SkillPriorPolicy(config)
    assert config == before and "observation.images.static" in config.input_features
    assert list(policy.config.input_features) == ["observation.state"]


def test_padded_steps_do_not_change_the_loss():
    policy = make_policy()
    batch = make_batch()
    batch["action_is_pad"][:3, 3:] = True
    torch.manual_seed(0)
    loss, _ = policy.forward(batch)
    garbage = {**batch, "action": batch["action"].clone()}
    garbage["action"][:3, 3:] = torch.tensor([9.0, -9, 9, -9, 9, -9, -1])
    torch.manual_seed(0)
    loss_garbage, _ = policy.forward(garbage)
    assert loss_garbage.item() == pytest.approx(loss.item(), rel=1e-6)
    garbage["action_is_pad"][:3, 3:] = False  # unmasked, the same values do count
    torch.manual_seed(0)
    assert policy.forward(garbage)[0].item() > 2 * loss.item()


def test_windows_are_converted_with_the_first_frame_pose():
    config = make_policy().config
    batch = make_batch()
    x, lengths = prepare_windows(batch, config)
    torch.testing.assert_close(x, world_to_tcp(batch["action"], batch["observation.state"][:, None]))
    assert lengths.tolist() == [5] * 6
    world = make_policy(action_frame="world").config
    torch.testing.assert_close(prepare_windows(batch, world)[0], batch["action"])


def test_reconstruction_is_returned_in_the_world_frame():
    policy = make_policy().eval()
    batch = make_batch()
    x, lengths = prepare_windows(batch, policy.config)
    mu, _ = policy.model.encoder(x, lengths)
    expected = tcp_to_world(policy.model.generator(mu), batch["observation.state"][:, None])
    torch.testing.assert_close(policy.predict_action_chunk(batch), expected)


def test_window_augmentation_pads_like_the_original_code():
    policy = make_policy(window_augmentation=True, min_skill_len=2)
    x = torch.rand(64, 5, 7) + 0.5  # no zeros anywhere
    torch.manual_seed(0)
    out = policy.model.augment(x, torch.full((64,), 5))
    kept = (out[..., :6] != 0).all(-1).sum(-1)
    assert kept.min() >= 2 and kept.max() == 5 and len(set(kept.tolist())) == 4  # L ~ U{2..5}
    for b in range(64):
        L = int(kept[b])
        torch.testing.assert_close(out[b, :L], x[b, :L])
        assert (out[b, L:, :6] == 0).all() and (out[b, L:, 6] == x[b, L - 1, 6]).all()  # gripper held


def test_pad_after_holds_the_gripper():
    x = torch.arange(2 * 5 * 7, dtype=torch.float32).reshape(2, 5, 7)
    out = pad_after(x, torch.tensor([2, 5]))
    torch.testing.assert_close(out[1], x[1])
    assert (out[0, 2:, :6] == 0).all() and (out[0, 2:, 6] == x[0, 1, 6]).all()


def test_save_and_load_are_bit_exact(tmp_path):
    policy = make_policy(action_frame="world", label_variant="code")
    policy.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["type"] == "spil_skill_prior" and saved["action_frame"] == "world" and saved["label_variant"] == "code"
    assert (tmp_path / "model.safetensors").is_file()
    loaded = SkillPriorPolicy.from_pretrained(tmp_path)
    assert loaded.config.action_frame == "world" and loaded.config.skill_horizon == 5
    original, restored = policy.state_dict(), loaded.state_dict()
    assert original.keys() == restored.keys()
    for key in original:
        assert torch.equal(original[key], restored[key]), key
    batch = make_batch()
    assert torch.equal(policy.eval().predict_action_chunk(batch), loaded.predict_action_chunk(batch))


def test_dataset_without_7d_action_is_refused():
    config = SkillPriorConfig(**SMALL)
    config.input_features, config.output_features = features(action_shape=(6,))
    with pytest.raises(ValueError, match=r"7-D 'action'.*shape \(6,\)"):
        SkillPriorPolicy(config)
    config.output_features = {}
    with pytest.raises(ValueError, match="needs an 'action' feature"):
        SkillPriorPolicy(config)


def test_tcp_frame_without_state_is_refused():
    config = SkillPriorConfig(**SMALL)
    _, config.output_features = features()
    config.input_features = {"observation.images.static": PolicyFeature(FeatureType.VISUAL, (3, 8, 8))}
    with pytest.raises(ValueError, match="observation.state"):
        SkillPriorPolicy(config)


def test_nan_actions_are_reported_with_their_frames():
    policy = make_policy()
    batch = make_batch()
    batch["action"][4, 2, 1] = float("nan")
    with pytest.raises(ValueError, match=r"NaN.*episode_index=\[4\].*index=\[40\]"):
        policy.forward(batch)
    batch["action_is_pad"][4, 2:] = True  # a NaN in a padded step is never read
    policy.forward(batch)


def test_window_longer_than_the_data_is_refused():
    meta = SimpleNamespace(repo_id="local/tiny", episodes={"length": [3, 4, 2]})
    config = SkillPriorConfig(**SMALL)
    config.input_features, config.output_features = features()
    with pytest.raises(ValueError, match=r"skill_horizon=5.*longer than every episode.*local/tiny.*longest: 4"):
        SkillPriorPolicy(config, dataset_meta=meta)
    episodes = {"length": [3, 40], "dataset_from_index": [0, 3], "dataset_to_index": [3, 43],
                "tasks": [["<play: no instruction>"]] * 2}  # fmt: skip
    SkillPriorPolicy(config, dataset_meta=SimpleNamespace(repo_id="local/ok", root="data/ok", episodes=episodes))


def test_batch_with_the_wrong_window_is_refused():
    policy = make_policy()
    batch = make_batch()
    batch["action"] = batch["action"][:, :3]
    with pytest.raises(ValueError, match=r"skill_horizon=5.*\(6, 3, 7\)"):
        policy.forward(batch)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"action_frame": "gripper"}, "action_frame"),
        ({"label_variant": "soft"}, "label_variant"),
        ({"skill_horizon": 0}, "skill_horizon"),
        ({"min_skill_len": 6}, "min_skill_len"),
        ({"kl_balancing_mix": 1.5}, "kl_balancing_mix"),
        ({"rnn_type": "transformer"}, "rnn_type"),
    ],
)
def test_config_validation_names_the_value(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SkillPriorConfig(**{**SMALL, **kwargs})


def test_select_action_explains_that_the_prior_is_not_a_controller():
    with pytest.raises(RuntimeError, match="stage-1 skill prior"):
        make_policy().select_action(make_batch())


@pytest.mark.parametrize("preset", ["skill_prior_d_d.yaml", "skill_prior_abc_d.yaml"])
def test_presets_parse_as_lerobot_train_configs(preset, monkeypatch, tmp_path):
    """`lerobot-train --config_path=configs/policy/<preset>` builds a spil_skill_prior TrainPipelineConfig."""
    import sys
    from pathlib import Path

    from lerobot.configs import parser
    from lerobot.configs.train import TrainPipelineConfig

    path = Path(__file__).resolve().parents[1] / "configs" / "policy" / preset

    @parser.wrap()
    def parse(cfg: TrainPipelineConfig) -> TrainPipelineConfig:
        return cfg

    argv = [f"--config_path={path}", "--dataset.repo_id=local/x", f"--dataset.root={tmp_path}", "--policy.device=cpu"]
    monkeypatch.setattr(sys, "argv", ["lerobot-train", *argv])
    cfg = parse()
    assert isinstance(cfg.policy, SkillPriorConfig)
    assert (cfg.policy.beta_1, cfg.policy.beta_2, cfg.policy.skill_horizon) == (1e-4, 1e-5, 5)
    assert cfg.policy.window_augmentation and cfg.policy.action_frame == "tcp" and cfg.batch_size == 256
    cfg.validate()  # what lerobot-train runs before training (push_to_hub stays off: no repo_id needed)
    assert cfg.optimizer.lr == pytest.approx(2e-4)
