"""HULC (policy type ``hulc``): the logistic mixture, losses, per-step inference per sub-env, checkpoints, card."""

import math
from unittest import mock

import pytest
import torch
from lerobot.policies.factory import get_policy_class

from _spil_helpers import ACTION_FEATURE, EMB, WINDOW, observation, one_thread, spil_input_features, window_batch  # noqa: F401
from _state_helpers import STATE_INPUT_FEATURES, state_observation, state_stats, state_window_batch
from lerobot_spil.action_frames import tcp_to_world
from lerobot_spil.datasets.schema import NO_INSTRUCTION, STATE
from lerobot_spil.language import OBS_LANGUAGE_EMBEDDING
from lerobot_spil.policies.hulc.configuration_hulc import HULCConfig
from lerobot_spil.policies.hulc.modeling_hulc import (
    HULCPolicy,
    logistic_mixture_log_prob,
    sample_logistic_mixture,
)


def tiny_hulc_config(state: bool = False, **overrides) -> HULCConfig:
    kwargs = dict(
        input_features=dict(STATE_INPUT_FEATURES) if state else spil_input_features(),
        output_features=dict(ACTION_FEATURE), device="cpu", max_window_size=WINDOW, min_window_size=6,
        static_shift_pad=2, gripper_shift_pad=1, visual_features=8, state_obs_hidden_dim=32, state_obs_features=16,
        language_embedding_dim=EMB, goal_hidden_dim=32, latent_goal_dim=8, plan_transformer_heads=2,
        plan_transformer_layers=1, plan_transformer_feedforward=32, plan_sequence_features=32,
        plan_proposal_hidden_dim=32, plan_proposal_layers=2, plan_categoricals=4, plan_classes=4,
        clip_projection_dim=8, decoder_hidden_dim=32, n_mixtures=3, replan_every=10,
    )  # fmt: skip
    kwargs.update(overrides)
    return HULCConfig(**kwargs)


def make_hulc(state: bool = True, stats: dict | None = None, **overrides) -> HULCPolicy:
    torch.manual_seed(0)
    return HULCPolicy(tiny_hulc_config(state, **overrides), dataset_stats=stats)


# ------------------------------------------------------------------------------------------ action distribution


def _logistic_cdf(x: float, mean: float, scale: float) -> float:
    return 1.0 / (1.0 + math.exp(-(x - mean) / scale))


def test_logistic_mixture_log_likelihood_matches_an_independent_computation():
    """Known weights, means and scales: the log-likelihood equals the mixture of bin masses computed from the
    logistic CDF directly (edge bins hold the tails), and the bin masses of each dim sum to 1."""
    bins, half = 10, 1.0 / 9  # HULC: 10 classes over [-1, 1], bins of width 2/9
    logits = torch.tensor([[[0.3, -1.0, 0.8], [1.2, 0.0, -0.5]]], dtype=torch.float64)  # (1, 2 dims, 3 comps)
    means = torch.tensor([[[-0.4, 0.1, 0.7], [0.9, -0.95, 0.0]]], dtype=torch.float64)
    log_scales = torch.tensor([[[-1.5, -0.7, -2.2], [-1.0, -3.0, -0.2]]], dtype=torch.float64)
    weights = torch.softmax(logits, -1)
    for values in ([-0.3, 0.5], [-1.0, 1.0], [0.02, -0.7]):
        x = torch.tensor([values], dtype=torch.float64)
        got = logistic_mixture_log_prob(x, logits, log_scales, means, bins)
        for d, v in enumerate(values):
            mass = 0.0
            for k in range(3):
                m, s = means[0, d, k].item(), math.exp(log_scales[0, d, k].item())
                if v <= -1.0 + 1e-3:
                    bin_mass = _logistic_cdf(v + half, m, s)
                elif v >= 1.0 - 1e-3:
                    bin_mass = 1.0 - _logistic_cdf(v - half, m, s)
                else:
                    bin_mass = _logistic_cdf(v + half, m, s) - _logistic_cdf(v - half, m, s)
                mass += weights[0, d, k].item() * bin_mass
            assert got[0, d].item() == pytest.approx(math.log(mass), rel=1e-9, abs=1e-12)
    centres = torch.linspace(-1, 1, bins, dtype=torch.float64)[:, None].expand(bins, 2)
    total = logistic_mixture_log_prob(centres, logits.expand(bins, -1, -1), log_scales.expand(bins, -1, -1),
                                      means.expand(bins, -1, -1), bins).exp().sum(0)  # fmt: skip
    # Exactly 1 but for bins of mass < 1e-5, where the density at the centre stands in for the mass.
    torch.testing.assert_close(total, torch.ones(2, dtype=torch.float64), atol=1e-5, rtol=0)


def test_samples_lie_in_the_bounds_and_follow_the_bin_masses():
    torch.manual_seed(0)
    bins = 10
    logits = torch.tensor([[0.5, -0.3]])  # one dim, two components
    means = torch.tensor([[-0.6, 0.95]])
    log_scales = torch.tensor([[-1.8, -1.2]])
    n = 40_000
    x = sample_logistic_mixture(logits.expand(n, 1, 2), log_scales.expand(n, 1, 2), means.expand(n, 1, 2))[:, 0]
    assert x.shape == (n,) and x.min() >= -1.0 and x.max() <= 1.0
    centres = torch.linspace(-1, 1, bins)
    observed = torch.bincount((x[:, None] - centres[None]).abs().argmin(1), minlength=bins).float() / n
    expected = logistic_mixture_log_prob(centres[:, None], logits.expand(bins, 1, 2), log_scales.expand(bins, 1, 2),
                                         means.expand(bins, 1, 2), bins)[:, 0].exp()  # fmt: skip
    torch.testing.assert_close(observed, expected, atol=0.01, rtol=0)
    assert expected[-1] > 0.15  # the tail beyond +1 really is in the edge bin (clamped samples)


# ------------------------------------------------------------------------------------------ training


def test_factory_finds_hulc_and_its_defaults_are_the_original_codes():
    assert get_policy_class("hulc") is HULCPolicy
    config = HULCConfig()
    assert (config.plan_kl_beta, config.clip_beta, config.optimizer_lr, config.replan_every) == (0.01, 3.0, 2e-4, 30)
    assert (config.n_mixtures, config.action_bins, config.log_scale_min, config.decoder_hidden_dim) == (
        10,
        10,
        -7.0,
        2048,
    )


def test_loss_terms_and_every_parameter_joins_the_graph():
    """loss_weighting="pooled": one mean over all windows, L = NLL + α·CE + β·KL + β_clip·L_clip."""
    policy = make_hulc(state=True, loss_weighting="pooled")
    policy.train()
    loss, logs = policy.forward(state_window_batch(2, 3))
    c = policy.config
    expected = (logs["pose_nll"] + c.gripper_alpha * logs["gripper_loss"]
                + c.plan_kl_beta * logs["plan_kl"] + c.clip_beta * logs["clip_loss"])  # fmt: skip
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    loss.backward()
    assert [n for n, p in policy.named_parameters() if p.grad is None] == []
    # Play-only batches (no sentence embedding at all) also train every parameter (DDP).
    policy.zero_grad(set_to_none=True)
    batch = state_window_batch(3, 0)
    del batch[OBS_LANGUAGE_EMBEDDING]
    loss, logs = policy.forward(batch)
    loss.backward()
    assert "clip_loss" not in logs and [n for n, p in policy.named_parameters() if p.grad is None] == []


def test_code_weighting_averages_the_play_and_language_windows_losses():
    """loss_weighting="code" (default), as HULC's training step over its two datasets: (L_play + L_lang) / 2, each
    the mean over its own windows, + β_clip·L_clip. Checked against the two kinds' batches on their own."""
    policy = make_hulc(state=True).eval()  # eval: no truncation, no dropout, the plan's mode
    assert policy.config.loss_weighting == "code"
    batch = state_window_batch(3, 2)
    play = {k: v[:3] for k, v in batch.items()}
    lang = {k: v[3:] for k, v in batch.items()}
    loss, _ = policy.forward(batch)
    play_loss, _ = policy.forward(play)
    lang_loss, lang_logs = policy.forward(lang)
    clip = policy.config.clip_beta * lang_logs["clip_loss"]
    expected = (play_loss.item() + (lang_loss.item() - clip)) / 2 + clip
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    pooled, _ = make_hulc(state=True, loss_weighting="pooled").eval().forward(batch)
    assert abs(pooled.item() - loss.item()) > 1e-3  # three play windows against two: the weighing matters


@pytest.mark.parametrize("padding", ["mask", "repeat"])
def test_gripper_loss_is_the_cross_entropy_of_the_gripper_class(padding):
    """ "mask": over the real steps only; "repeat" (the original's padding): over every step, the padded ones with
    the last real gripper command held."""
    policy = make_hulc(state=True, window_padding=padding, loss_weighting="pooled").eval()
    batch = state_window_batch(1, 1)
    batch["action_is_pad"][:, 7:] = True
    captured = {}
    decoder = policy.model.action_decoder
    with mock.patch.object(
        decoder, "forward", side_effect=lambda *a: captured.setdefault("out", type(decoder).forward(decoder, *a))
    ):
        _, logs = policy.forward(batch)
    logits = captured["out"][3]
    gripper = batch["action"][..., 6].clone()
    if padding == "mask":
        logits, gripper = logits[:, :7], gripper[:, :7]
    else:
        gripper[:, 7:] = gripper[:, 6:7]
    expected = torch.nn.functional.cross_entropy(logits.flatten(0, 1), (gripper > 0).long().flatten())
    assert logs["gripper_loss"] == pytest.approx(expected.item(), rel=1e-5)


@pytest.mark.parametrize("state", [True, False], ids=["state", "images"])
def test_overfitting_a_tiny_batch_cuts_the_action_loss(state):
    batch = state_window_batch(2, 2, seed=3) if state else window_batch(2, 2, seed=3)
    policy = make_hulc(
        state, state_stats(batch) if state else None, min_window_size=WINDOW, plan_transformer_dropout=0.0
    )
    optimizer = torch.optim.Adam(policy.get_optim_params(), 3e-3)
    policy.eval()
    start = policy.forward(batch)[1]["action_loss"]
    policy.train()
    for _ in range(60 if state else 30):
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    policy.eval()
    end = policy.forward(batch)[1]["action_loss"]
    assert end < 0.4 * start, f"action loss {start:.3f} -> {end:.3f}"  # a discrete NLL: >= 0


# ------------------------------------------------------------------------------------------ inference


def test_actions_are_sampled_per_step_in_bounds_and_replanned_every_replan_every_steps():
    policy = make_hulc(state=True, replan_every=4)
    policy.eval()
    obs = state_observation(batch=3)
    with mock.patch.object(policy.model.plan_proposal, "forward", wraps=policy.model.plan_proposal.forward) as plan:
        actions = torch.stack([policy.select_action(obs) for _ in range(9)])
    assert plan.call_count == 3  # steps 0, 4 and 8
    assert actions.shape == (9, 3, 7) and actions.dtype == torch.float32
    assert actions[..., :6].abs().max() <= 1.0 and set(actions[..., 6].unique().tolist()) <= {-1.0, 1.0}


def test_actions_are_the_decoders_tcp_sample_in_the_world_frame():
    policy = make_hulc(state=True)
    policy.eval()
    obs = state_observation(batch=2)
    decode = policy.model.decode_action
    captured = {}

    def spy(*args):
        captured["tcp"], hidden = decode(*args)
        return captured["tcp"], hidden

    with mock.patch.object(policy.model, "decode_action", side_effect=spy):
        action = policy.select_action(obs)
    world = tcp_to_world(captured["tcp"][:, None], obs[STATE][:, None])[:, 0]
    torch.testing.assert_close(action[:, :6], world[:, :6].clamp(-1, 1))
    assert torch.equal(action[:, 6], captured["tcp"][:, 6])


def _two_envs(task_0: str, task_1: str, seed: int) -> dict:
    a, b = state_observation(task_0, seed=seed), state_observation(task_1, seed=seed + 100)
    return {k: torch.cat([a[k], b[k]]) if isinstance(a[k], torch.Tensor) else a[k] + b[k] for k in a}


def test_each_sub_env_keeps_its_own_plan_goal_and_decoder_state():
    """Two sub-envs in one batch act exactly as two single-env rollouts: a new instruction in sub-env 1 replans
    sub-env 1 alone, and sub-env 0's plan, step count and decoder state run on undisturbed."""
    policy = make_hulc(state=True, replan_every=5, plan_sampling="mode")
    policy.eval()
    tasks_1 = ["open the drawer"] * 3 + ["turn on the led"] * 4
    steps = [_two_envs("open the drawer", task, seed=s) for s, task in enumerate(tasks_1)]
    hidden, plans, replanned = [], [], []
    propose = policy.model.propose_plan
    with mock.patch.object(
        policy.model, "propose_plan", side_effect=lambda e, g: replanned.append(len(e)) or propose(e, g)
    ):
        for obs in steps:
            policy.select_action(obs)
            hidden.append(policy._rollout.get("hidden").clone())
            plans.append(policy._rollout.get("plan").clone())
    assert replanned == [2, 1, 1]  # both at step 0; sub-env 1 at its new instruction (step 3); sub-env 0 at step 5
    assert policy._rollout.steps_since("plan").tolist() == [2, 4]
    for env in (0, 1):
        policy.reset()
        for s, obs in enumerate(steps):
            policy.select_action({k: v[env : env + 1] for k, v in obs.items()})
            torch.testing.assert_close(policy._rollout.get("hidden")[:, 0], hidden[s][:, env])
            torch.testing.assert_close(policy._rollout.get("plan")[0], plans[s][env])


def _shuffle_plan_modules(policy: HULCPolicy) -> None:
    """New random weights for plan recognition and plan proposal (nothing else changes)."""
    torch.manual_seed(123)
    for module in (policy.model.plan_recognition, policy.model.plan_proposal):
        for p in module.parameters():
            p.data.normal_(0.0, 0.5)


@pytest.mark.parametrize("latent_plan", [True, False])
def test_without_the_latent_plan_actions_and_action_loss_do_not_depend_on_the_plan_modules(latent_plan):
    """``latent_plan=False`` (the ablation): other weights for plan recognition and proposal change neither the
    actions nor the action loss, and the plan KL weighs 0; with the plan (the method) both change."""
    policy = make_hulc(state=True, latent_plan=latent_plan, replan_every=3)
    policy.eval()
    obs = state_observation(batch=2)
    batch = state_window_batch(2, 2)

    def act_and_loss():
        policy.reset()
        torch.manual_seed(7)  # the same action samples
        actions = torch.stack([policy.select_action(obs) for _ in range(4)])
        terms, logs = policy.model.compute_loss(batch)
        return actions, terms["nll"].item(), logs["plan_kl"]

    actions, nll, kl = act_and_loss()
    _shuffle_plan_modules(policy)
    actions_after, nll_after, kl_after = act_and_loss()
    if latent_plan:
        assert not torch.equal(actions, actions_after) and nll != pytest.approx(nll_after, rel=1e-4)
        assert kl > 0
    else:
        torch.testing.assert_close(actions, actions_after)
        assert nll == pytest.approx(nll_after, rel=1e-6) and kl == kl_after == 0.0


def test_plan_source_proposal_conditions_the_action_loss_on_plan_proposal_alone():
    """``compute_loss(plan_source="proposal")`` (examples/plan_gap_diagnostic.py): the decoder gets plan
    proposal's plan, so other plan recognition weights leave its action loss as it was, and move the default
    (recognition) one; an unknown source is refused."""
    policy = make_hulc(state=True, plan_sampling="mode")
    policy.eval()
    batch = state_window_batch(2, 2)
    before = {s: policy.model.compute_loss(batch, plan_source=s)[0]["nll"].item() for s in ("recognition", "proposal")}
    torch.manual_seed(5)
    for p in policy.model.plan_recognition.parameters():
        p.data.normal_(0.0, 0.5)
    after = {s: policy.model.compute_loss(batch, plan_source=s)[0]["nll"].item() for s in ("recognition", "proposal")}
    assert after["proposal"] == pytest.approx(before["proposal"], rel=1e-6)
    assert abs(after["recognition"] - before["recognition"]) > 1e-5  # an untrained decoder: a small change
    with pytest.raises(ValueError, match="plan_source must be one of"):
        policy.model.compute_loss(batch, plan_source="posterior")


def test_play_task_at_inference_is_an_error():
    policy = make_hulc(state=True)
    policy.eval()
    with pytest.raises(ValueError, match="language instructions"):
        policy.select_action(state_observation(NO_INSTRUCTION))


# ------------------------------------------------------------------------------------------ checkpoints


def test_save_load_round_trip_acts_identically(tmp_path):
    policy = make_hulc(state=True, stats=state_stats(state_window_batch(2, 2)))
    policy.eval()
    policy.save_pretrained(tmp_path / "hulc")
    loaded = HULCPolicy.from_pretrained(tmp_path / "hulc")
    assert loaded.config.observation_setting == "state" and loaded.config.type == "hulc"
    assert torch.equal(loaded.model.state_obs_encoder.mean, policy.model.state_obs_encoder.mean)
    obs = state_observation(batch=2)
    acted = []
    for p in (policy, loaded):
        p.reset()
        torch.manual_seed(4)
        acted.append(torch.stack([p.select_action(obs) for _ in range(12)]))
    assert torch.equal(acted[0], acted[1])


def test_model_card_names_hulc_the_setting_and_the_evaluation_row(tmp_path):
    import json

    from lerobot_spil.envs.calvin.report import LH_MTLC

    eval_info = tmp_path / "eval_info.json"
    eval_info.write_text(json.dumps({"per_task": [{"task_group": LH_MTLC, "task_id": 0,
                                                   "metrics": {"sum_rewards": [3, 1]}}]}))  # fmt: skip
    policy = make_hulc(state=True, eval_info_path=str(eval_info))
    with mock.patch("huggingface_hub.ModelCard.validate"):  # the one network call: a YAML check on the Hub
        card = policy.generate_model_card("local/calvin_d_state", "hulc", None, None).text
    assert "## HULC" in card and "Observation setting: state" in card and "local/calvin_d_state" in card
    assert "| 100.0% | 50.0% | 50.0% | 0.0% | 0.0% | 2.00 | 2 |" in card


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"action_bins": 1}, "action_bins"),
        ({"decoder_perception": "static"}, "decoder_perception"),
        ({"action_frame": "base"}, "action_frame"),
        ({"n_mixtures": 0}, "n_mixtures"),
        ({"state_obs_features": 30, "plan_transformer_heads": 8}, "state_obs_features"),
    ],
)
def test_config_validation(overrides, message):
    with pytest.raises(ValueError, match=message):
        HULCConfig(**overrides)


def test_non_finite_actions_name_the_step_and_sub_env():
    from lerobot_spil.policies.rollout_state import NonFiniteOutputError

    policy = make_hulc(state=True)
    policy.eval()
    with torch.no_grad():
        policy.model.action_decoder.mean_fc.bias.fill_(float("nan"))
    with pytest.raises(NonFiniteOutputError, match=r"hulc produced non-finite values .* rollout step 0 for sub-env 0"):
        policy.select_action(state_observation(batch=2))


def test_hulc_asks_lerobot_train_for_spils_batches(tmp_path):
    """Built with dataset metadata (as lerobot-train builds it), hulc registers the same play + language batch
    recipe as spil: a dataset without language episodes is refused, and so is a batch of another make-up."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from _state_helpers import make_state_dataset

    make_state_dataset(tmp_path / "play", num_episodes=1, episode_len=10, language_fraction=0.0)
    meta = LeRobotDatasetMetadata("local/state_synthetic", root=tmp_path / "play")
    config = HULCConfig(device="cpu", plan_transformer_heads=2, state_obs_features=16, play_batch_size=2,
                        language_batch_size=2)  # fmt: skip
    with pytest.raises(ValueError, match="0 language episodes .*language_batch_size=2 per batch"):
        make_policy(config, ds_meta=meta)
    config = HULCConfig(device="cpu", plan_transformer_heads=2, state_obs_features=16, play_batch_size=2,
                        language_batch_size=0)  # fmt: skip
    policy = make_policy(config, ds_meta=meta)
    assert policy._batch_recipe is not None and policy._batch_recipe.needs == {"play": 2}
    policy._batch_recipe.sampler = object()  # as once lerobot-train has built its sampler
    with pytest.raises(ValueError, match="holds 1 play and 1 language windows.*--batch_size=2"):
        policy._batch_recipe.check_batch([NO_INSTRUCTION, "open the drawer"])
