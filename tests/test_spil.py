"""SPIL stage 2 (policy type ``spil``): losses, frozen prior, inference queue, checkpoints, errors, Hub folder."""

import json
import math
import shutil
from unittest import mock

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.policies.factory import get_policy_class

from _spil_helpers import WINDOW, observation, one_thread, save_prior, tiny_spil_config, window_batch  # noqa: F401
from lerobot_spil.action_frames import tcp_to_world
from lerobot_spil.datasets.schema import NO_INSTRUCTION
from lerobot_spil.language import OBS_LANGUAGE_EMBEDDING
from lerobot_spil.policies.spil.configuration_spil import SPILAdamConfig, SPILConfig
from lerobot_spil.policies.spil.modeling_spil import SPILPolicy, base_skill_regularizer, categorical_regularizer


@pytest.fixture(scope="module")
def prior_dir(tmp_path_factory):
    return save_prior(tmp_path_factory.mktemp("prior") / "pretrained_model")


def make_policy(prior_dir, **overrides) -> SPILPolicy:
    torch.manual_seed(0)
    return SPILPolicy(tiny_spil_config(prior_dir, **overrides))


def test_factory_finds_spil_by_convention():
    assert get_policy_class("spil") is SPILPolicy
    assert isinstance(SPILConfig().get_optimizer_preset(), SPILAdamConfig)


def test_lr_schedule_constant_or_cosine_over_the_run():
    assert SPILConfig().get_scheduler_preset() is None  # the original code's constant LR
    config = SPILConfig(optimizer_lr=1e-3, lr_schedule="cosine", lr_final_ratio=0.01)
    parameter = torch.nn.Parameter(torch.zeros(1))
    optimizer = torch.optim.Adam([parameter], lr=config.optimizer_lr)
    scheduler = config.get_scheduler_preset().build(optimizer, num_training_steps=200)
    lrs = []
    for _ in range(200):
        lrs.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    assert lrs[0] == pytest.approx(1e-3)
    assert lrs[100] == pytest.approx(0.5 * (1e-3 + 1e-5), rel=0.02)  # half-way down the cosine
    assert lrs[-1] == pytest.approx(1e-5, rel=0.05)  # reaches the final LR at the run's last step
    assert all(a >= b for a, b in zip(lrs[:-1], lrs[1:], strict=True))
    for bad in ({"lr_schedule": "linear"}, {"lr_final_ratio": 0.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            SPILConfig(**bad)


def test_no_gradient_reaches_frozen_generator_and_locator(prior_dir):
    policy = make_policy(prior_dir)
    policy.train()
    frozen = list(policy.model.skill_generator.parameters()) + list(policy.model.base_skill_locator.parameters())
    assert frozen and all(not p.requires_grad for p in frozen)
    assert not policy.model.skill_generator.training and not policy.model.base_skill_locator.training
    before = [p.clone() for p in frozen]
    optimizer = policy.config.get_optimizer_preset().build(policy.get_optim_params())
    loss, logs = policy.forward(window_batch(2, 2))
    loss.backward()
    optimizer.step()
    assert all(p.grad is None for p in frozen)
    assert all(torch.equal(a, b) for a, b in zip(before, frozen, strict=True))
    # ...while the trainable networks, f_λ and f_ω included, do get gradients.
    assert policy.model.skill_embedding_selector.head.weight.grad.abs().sum() > 0
    assert policy.model.base_skill_selector.head.weight.grad.abs().sum() > 0
    assert {"skill_loss", "cat_loss", "clip_loss", "plan_kl", "action_loss"} <= set(logs)
    ids = {id(p) for p in policy.get_optim_params()}
    assert not any(id(p) in ids for p in frozen)


def test_forward_does_not_modify_the_batch(prior_dir):
    policy = make_policy(prior_dir)
    policy.train()
    batch = window_batch(2, 1)
    copy = {k: v.clone() if isinstance(v, torch.Tensor) else list(v) for k, v in batch.items()}
    policy.forward(batch)
    assert batch.keys() == copy.keys()
    for k, v in batch.items():
        assert torch.equal(v, copy[k]) if isinstance(v, torch.Tensor) else v == copy[k]


def test_batches_without_language_windows_train_every_parameter(prior_dir):
    """Play-only batches (no sentence embedding at all) train, and every trainable parameter joins the
    graph, so DistributedDataParallel never meets an unused parameter."""
    policy = make_policy(prior_dir)
    policy.train()
    batch = window_batch(3, 0)
    del batch[OBS_LANGUAGE_EMBEDDING]
    loss, logs = policy.forward(batch)
    assert torch.isfinite(loss) and logs["lang_share"] == 0 and logs["clip_windows"] == 0 and "skill_loss" not in logs
    loss.backward()
    missing = [n for n, p in policy.named_parameters() if p.requires_grad and p.grad is None]
    assert missing == []
    # Language-only batches likewise (the visual goal encoder joins with zero gradient).
    policy.zero_grad(set_to_none=True)
    loss, _ = policy.forward(window_batch(0, 3))
    loss.backward()
    assert [n for n, p in policy.named_parameters() if p.requires_grad and p.grad is None] == []


def test_pooled_weighting_adds_the_base_skill_terms_and_the_ablation_removes_them(prior_dir):
    """loss_weighting="pooled": one mean over all windows + γ1·L_skill + γ2·L_cat (the full KL) on top."""
    batch = window_batch(2, 2)
    policy = make_policy(prior_dir, gamma_1=0.5, gamma_2=0.25, loss_weighting="pooled")
    policy.eval()  # no random truncation or augmentation: the loss is a deterministic function of the batch
    loss, logs = policy.forward(batch)
    c = policy.config
    rest = logs["action_loss"] + c.plan_kl_beta * logs["plan_kl"] + c.clip_beta * logs["clip_loss"]
    assert logs["skill_loss"] > 0 and logs["cat_loss"] >= 0
    assert loss.item() == pytest.approx(rest + 0.5 * logs["skill_loss"] + 0.25 * logs["cat_loss"], rel=1e-5)

    ablated = make_policy(prior_dir, use_base_skills=False, gamma_1=0.5, gamma_2=0.25, loss_weighting="pooled")
    ablated.eval()
    assert ablated.model.base_skill_selector is None
    assert not any("base_skill_selector" in k for k in ablated.state_dict())
    loss_a, logs_a = ablated.forward(batch)
    assert "skill_loss" not in logs_a and "cat_loss" not in logs_a
    rest_a = (
        logs_a["action_loss"]
        + ablated.config.plan_kl_beta * logs_a["plan_kl"]
        + ablated.config.clip_beta * logs_a["clip_loss"]
    )
    assert loss_a.item() == pytest.approx(rest_a, rel=1e-5)


def test_code_weighting_averages_the_play_and_language_losses(prior_dir):
    """loss_weighting="code" (default), as the original's training step: (L_play + L_lang) / 2, each the mean over
    its own windows, γ1·L_skill + γ2·L_cat inside L_lang, the contrastive term outside the average; L_cat at the
    code's scale (mean over the 3 classes, about a third of the KL)."""
    batch = window_batch(1, 3)  # unequal groups: a pooled mean would weigh the language windows 3:1
    policy = make_policy(prior_dir, gamma_1=0.5, gamma_2=0.25)
    assert policy.config.loss_weighting == "code"
    policy.eval()

    def sub(rows):
        return {k: v[rows] if isinstance(v, torch.Tensor) else [v[i] for i in rows] for k, v in batch.items()}

    loss, logs = policy.forward(batch)
    play_loss, _ = policy.forward(sub([0]))  # a batch of one group is that group's loss
    lang_loss, lang_logs = policy.forward(sub([1, 2, 3]))
    clip = policy.config.clip_beta * lang_logs["clip_loss"]
    assert lang_logs["skill_loss"] > 0
    assert loss.item() == pytest.approx((play_loss.item() + lang_loss.item() - clip) / 2 + clip, rel=1e-5)
    # The γ terms enter at half weight: L_lang holds them and is averaged with L_play.
    plain, _ = make_policy(prior_dir, gamma_1=0.0, gamma_2=0.0).eval().forward(batch)
    gammas = 0.5 * logs["skill_loss"] + 0.25 * logs["cat_loss"]
    assert (loss - plain).item() == pytest.approx(gammas / 2, rel=1e-4)
    # The categorical term: the code's mean over classes is a third of the KL (q is far from the 1e-3 clip).
    _, pooled_logs = make_policy(prior_dir, loss_weighting="pooled").eval().forward(batch)
    assert logs["cat_loss"] == pytest.approx(pooled_logs["cat_loss"] / 3, rel=1e-4)


def _captured_outputs(policy, batch: dict) -> tuple[dict, dict]:
    """The eval-mode logs of a batch and what f_λ, f_ω and f_κ returned in that forward."""
    seen = {}
    model = policy.model
    hooks = [
        module.register_forward_hook(lambda _m, _i, out, name=name: seen.__setitem__(name, out))
        for name, module in (("selector", model.skill_embedding_selector), ("base", model.base_skill_selector),
                             ("locator", model.base_skill_locator))
    ]  # fmt: skip
    policy.eval()
    with torch.no_grad():
        _, logs = policy.forward(batch)
    for hook in hooks:
        hook.remove()
    return logs, seen


@pytest.mark.parametrize(("regularizer", "weighting"), [("nll", "code"), ("nll", "pooled"), ("kl", "pooled")])
def test_eq4_base_skill_and_categorical_terms_from_the_known_gaussians_and_categoricals(
    prior_dir, regularizer, weighting
):
    """L_skill and L_cat of eq. 4 computed here in float64 from the networks' outputs: the skill embeddings z of
    f_λ (a point, or the paper's Gaussian), the categorical q_ω(y|c) of f_ω's logits and the Gaussians p_κ(z|y=k)
    of f_κ; mean over the language windows' skills (all take part with "repeat" padding)."""
    n_play, n_lang = 2, 3
    policy = make_policy(prior_dir, skill_regularizer=regularizer, loss_weighting=weighting)
    logs, seen = _captured_outputs(policy, window_batch(n_play, n_lang))
    z_mu, z_scale, _ = seen["selector"]
    z_mu = z_mu[n_play:].double()  # (lang windows, S, N_z); in eval mode z is the mean
    q = seen["base"].double().softmax(-1)  # (lang windows, S, 3)
    p_mu, p_scale = (t.double() for t in seen["locator"])  # (3, N_z)
    per_class = []
    for k in range(3):
        if regularizer == "nll":  # -log N(z; μ_k, σ_k²), mean over the latent dims
            nll = 0.5 * math.log(2 * math.pi) + p_scale[k].log() + (z_mu - p_mu[k]) ** 2 / (2 * p_scale[k] ** 2)
            per_class.append(nll.mean(-1))
        else:  # D_KL(N(z_mu, z_scale²) ‖ N(μ_k, σ_k²)), summed over the latent dims
            s = z_scale[n_play:].double()
            kl = torch.log(p_scale[k] / s) + (s**2 + (z_mu - p_mu[k]) ** 2) / (2 * p_scale[k] ** 2) - 0.5
            per_class.append(kl.sum(-1))
    l_skill = (q * torch.stack(per_class, -1)).sum(-1).mean()
    p_y = torch.tensor(policy.config.base_skill_prior, dtype=torch.float64)
    if weighting == "pooled":  # D_KL(q_ω(y|c) ‖ p(y))
        l_cat = (q * (q / p_y).log()).sum(-1).mean()
    else:  # the released code's scale: mean over the classes, q clipped at 1e-3
        qc = q.clamp_min(1e-3)
        l_cat = (qc * (qc / p_y).log()).mean(-1).mean()
    assert logs["skill_loss"] == pytest.approx(l_skill.item(), rel=1e-5)
    # q is near p(y) here: L_cat is a small difference of float32 logs, so it agrees to their rounding (abs).
    assert logs["cat_loss"] == pytest.approx(l_cat.item(), rel=1e-5, abs=1e-6)


def test_the_regularisers_of_known_distributions():
    """One-hot q picks its class's Gaussian; q = p(y) has no categorical cost; a one-hot q costs log 3 (the KL to
    the uniform prior) or, at the code's scale, a third of (1·log(1/(1/3))) + 2·1e-3·log(1e-3/(1/3))."""
    z = torch.tensor([[[0.5, -1.0]]])  # (B=1, S=1, N_z=2)
    mu, scale = torch.tensor([[0.0, 0.0], [0.5, -1.0], [2.0, 2.0]]), torch.tensor([[1.0, 1.0], [0.5, 0.5], [1.0, 2.0]])
    valid = torch.ones(1, 1, dtype=torch.bool)
    one_hot = torch.tensor([[[0.0, 1.0, 0.0]]])
    nll = base_skill_regularizer(one_hot, z, None, z, mu, scale, valid)
    assert nll.item() == pytest.approx(0.5 * math.log(2 * math.pi) + math.log(0.5), rel=1e-6)  # z at the mean of k=1
    uniform = (1 / 3, 1 / 3, 1 / 3)
    assert categorical_regularizer(torch.zeros(1, 1, 3), uniform, valid, code_scale=False).item() == pytest.approx(
        0.0, abs=1e-7
    )
    confident = torch.tensor([[[30.0, 0.0, 0.0]]])  # q ≈ (1, 0, 0)
    assert categorical_regularizer(confident, uniform, valid, code_scale=False).item() == pytest.approx(
        math.log(3), rel=1e-5
    )
    code = (math.log(3) + 2 * 1e-3 * math.log(3e-3)) / 3
    assert categorical_regularizer(confident, uniform, valid, code_scale=True).item() == pytest.approx(code, rel=1e-5)


def _pad_as_the_original(batch: dict, real: torch.Tensor) -> dict:
    """The original dataset's padding, written into the batch: frames past ``real`` repeat the last real
    observation and state, actions past it are zero with the last gripper action held; nothing is flagged."""
    out = dict(batch)
    t = batch["action"].shape[1]
    source = torch.minimum(torch.arange(t)[None], (real - 1)[:, None])
    for key in ("observation.images.static", "observation.images.gripper", "observation.state"):
        x = batch[key]
        out[key] = x[torch.arange(len(x))[:, None], source]
    action = batch["action"].clone()
    past = torch.arange(t)[None] >= real[:, None]
    held = action[torch.arange(len(action)), real - 1, 6]
    action[past] = 0.0
    action[..., 6] = torch.where(past, held[:, None], action[..., 6])
    out["action"] = action
    out["action_is_pad"] = torch.zeros_like(batch["action_is_pad"])
    return out


def test_short_windows_are_padded_and_trained_on_as_the_original(prior_dir):
    """window_padding="repeat" (default): a window cut by its episode's end (LeRobot's ``action_is_pad``) has the
    same loss as the original dataset's padded window (last observation repeated, zero motion, gripper held,
    all frames trained on); "mask" leaves the padded frames out. Neither reads the padded frames' own data."""
    batch = window_batch(2, 2)
    real = torch.tensor([WINDOW, 7, WINDOW, 6])
    batch["action_is_pad"] = torch.arange(WINDOW)[None] >= real[:, None]
    noisy = dict(batch)  # what LeRobot puts into the padded frames must not matter
    noisy["action"] = torch.where(batch["action_is_pad"][..., None], torch.rand_like(batch["action"]), batch["action"])
    losses = {}
    for padding in ("repeat", "mask"):
        policy = make_policy(prior_dir, window_padding=padding, clip_last_windows=0).eval()
        losses[padding] = policy.forward(batch)[0].item()
        assert policy.forward(noisy)[0].item() == pytest.approx(losses[padding], rel=1e-6)
    original = make_policy(prior_dir, clip_last_windows=0).eval().forward(_pad_as_the_original(batch, real))[0]
    assert losses["repeat"] == pytest.approx(original.item(), rel=1e-5)
    assert losses["mask"] != pytest.approx(losses["repeat"], rel=1e-3)


def test_training_truncation_draws_lengths_as_the_original(prior_dir):
    """In training a window keeps L ~ U{min_window_size … frames left in its episode} real frames (the original's
    window-size draw), and the real frames are always a prefix."""
    policy = make_policy(prior_dir, min_window_size=6).train()
    n = 4000
    available = torch.where(torch.arange(n) < n // 2, WINDOW, 8)  # half the windows end their episode at 8 frames
    batch = {"action_is_pad": torch.arange(WINDOW)[None] >= available[:, None]}
    torch.manual_seed(0)
    valid = policy.model.window_mask(batch, n, WINDOW, "cpu")
    lengths = valid.sum(1)
    assert torch.equal(valid, torch.arange(WINDOW)[None] < lengths[:, None])
    for avail, support in ((WINDOW, range(6, WINDOW + 1)), (8, range(6, 9))):
        counts = torch.bincount(lengths[available == avail], minlength=WINDOW + 1)
        assert set(counts.nonzero().squeeze(1).tolist()) == set(support)
        share = counts[list(support)].float() / (n // 2)
        assert (share - 1 / len(support)).abs().max() < 0.04, share


def test_kl_form_of_the_base_skill_regulariser(prior_dir):
    policy = make_policy(prior_dir, skill_regularizer="kl")
    policy.train()
    loss, logs = policy.forward(window_batch(1, 2))
    loss.backward()
    assert logs["skill_loss"] > 0
    assert policy.model.skill_embedding_selector.head.out_features == 2 * policy.config.latent_dim


def test_one_network_pass_per_skill_and_replanning_schedule(prior_dir):
    policy = make_policy(prior_dir, replan_every=10)
    policy.eval()
    n_h = policy.config.skill_horizon
    obs = observation()
    with (
        mock.patch.object(policy.model, "encode_observations", wraps=policy.model.encode_observations) as enc,
        mock.patch.object(policy.model.plan_proposal, "forward", wraps=policy.model.plan_proposal.forward) as plan,
        mock.patch.object(policy.model, "decode_skills", wraps=policy.model.decode_skills) as dec,
    ):
        actions = [policy.select_action(obs) for _ in range(4 * n_h)]
    assert enc.call_count == 4 and dec.call_count == 4  # one forward pass per N_h actions
    assert plan.call_count == 2  # replan every 10 steps: at steps 0 and 10
    actions = torch.stack(actions)
    assert actions.shape == (4 * n_h, 1, 7)
    assert set(actions[..., 6].unique().tolist()) <= {-1.0, 1.0}


def test_actions_are_the_generator_output_in_the_world_frame(prior_dir):
    policy = make_policy(prior_dir)
    policy.eval()
    obs = observation(batch=2)
    captured = {}
    decode = policy.model.decode_skills

    def spy(z):
        captured["tcp"] = decode(z)
        return captured["tcp"]

    with mock.patch.object(policy.model, "decode_skills", side_effect=spy):
        first = policy.select_action(obs)
    world = tcp_to_world(captured["tcp"], obs["observation.state"][:, None])
    assert torch.allclose(first[:, :6], world[:, 0, :6], atol=1e-5)
    assert torch.equal(first[:, 6], torch.where(world[:, 0, 6] > 0, 1.0, -1.0))


def test_instruction_change_and_reset_clear_queue_and_plan(prior_dir):
    policy = make_policy(prior_dir)
    policy.eval()
    n_h = policy.config.skill_horizon
    with mock.patch.object(policy.model.plan_proposal, "forward", wraps=policy.model.plan_proposal.forward) as plan:
        policy.select_action(observation("open the drawer"))
        policy.select_action(observation("open the drawer"))
        assert policy._rollout.queued().tolist() == [n_h - 2] and plan.call_count == 1
        policy.select_action(observation("push the sliding door to the left side"))  # the next subtask
        assert policy._rollout.queued().tolist() == [n_h - 1] and plan.call_count == 2
        policy.reset()
        assert policy._rollout.num_envs == 0 and policy._rollout.get("plan") is None
        policy.select_action(observation("push the sliding door to the left side"))
        assert plan.call_count == 3
    with pytest.raises(ValueError, match="language instructions"):
        policy.select_action(observation(NO_INSTRUCTION))


def test_save_load_round_trip_is_self_contained_and_acts_identically(prior_dir, tmp_path):
    prior_copy = shutil.copytree(prior_dir, tmp_path / "prior")
    policy = make_policy(prior_copy)
    policy.train()
    optimizer = policy.config.get_optimizer_preset().build(policy.get_optim_params())
    loss, _ = policy.forward(window_batch(2, 2))
    loss.backward()
    optimizer.step()  # weights differ from the initialisation
    policy.save_pretrained(tmp_path / "spil")
    shutil.rmtree(prior_copy)  # a SPIL checkpoint must not need the stage-1 folder any more

    loaded = SPILPolicy.from_pretrained(tmp_path / "spil")
    assert loaded.config.skill_prior_config["type"] == "spil_skill_prior"
    state, state_loaded = policy.state_dict(), loaded.state_dict()
    assert state.keys() == state_loaded.keys()
    assert all(torch.equal(state[k], state_loaded[k]) for k in state)
    policy.eval()
    runs = []
    for p in (policy, loaded):
        p.reset()
        torch.manual_seed(3)  # plans are sampled
        runs.append(torch.stack([p.select_action(observation(seed=i)) for i in range(12)]))
    assert torch.equal(runs[0], runs[1])


def test_bad_priors_give_clear_errors(prior_dir, tmp_path):
    """A missing or incompatible stage-1 prior (the checkpoint's own file errors: test_skill_prior_checkpoint.py)."""
    with pytest.raises(ValueError, match="skill_prior_path"):
        make_policy(None)
    with pytest.raises(FileNotFoundError, match="no such folder"):
        make_policy(tmp_path / "does_not_exist")
    with pytest.raises(ValueError, match="skill_horizon .N_h. is 5 but the spil policy asks for 6"):
        make_policy(prior_dir, skill_horizon=6)
    with pytest.raises(ValueError, match="latent_dim .N_z. is 8 but the spil policy asks for 20"):
        make_policy(prior_dir, latent_dim=20)
    world = save_prior(tmp_path / "world", action_frame="world")
    with pytest.raises(ValueError, match="action_frame is 'world' but the spil policy uses 'tcp'"):
        make_policy(world)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"min_window_size": 40}, "min_window_size=40, max_window_size=32"),
        ({"base_skill_prior": (0.5, 0.5, 0.5)}, "base_skill_prior"),
        ({"skill_regularizer": "l2"}, "skill_regularizer"),
        ({"loss_weighting": "sum"}, r"`loss_weighting` must be one of \('code', 'pooled'\), got 'sum'"),
        ({"window_padding": "zeros"}, r"`window_padding` must be one of \('repeat', 'mask'\), got 'zeros'"),
        ({"gamma_1": -1.0}, "gamma_1"),
        ({"plan_transformer_heads": 7}, "divisible by plan_transformer_heads=7"),
        ({"clip_last_windows": -1}, "clip_last_windows must be >= 0"),
        ({"state_features": -2}, "state_features"),
        ({"state_features": 4}, r"132-d perceptual embedding \(2 × visual_features \+ state_features\)"),
    ],
)
def test_config_validation(overrides, message):
    with pytest.raises(ValueError, match=message):
        SPILConfig(**overrides)


def test_missing_camera_is_a_clear_error(prior_dir):
    config = tiny_spil_config(prior_dir)
    del config.input_features["observation.images.gripper"]
    with pytest.raises(ValueError, match="observation.images.gripper"):
        SPILPolicy(config)


def test_windows_are_the_configured_delta_indices():
    config = SPILConfig(max_window_size=32, min_window_size=20)
    assert config.observation_delta_indices == list(range(32)) == config.action_delta_indices
    assert config.drop_n_last_frames == 19  # every sampled window has at least 20 real frames


def test_hub_folder_and_upload_call_offline(prior_dir, tmp_path):
    """push_model_to_hub writes config, weights, train config and a SPIL model card; HfApi is mocked."""
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig

    eval_info = tmp_path / "eval_info.json"
    from lerobot_spil.envs.calvin.report import LH_MTLC

    eval_info.write_text(json.dumps({"per_task": [{"task_group": LH_MTLC, "task_id": 0,
                                                   "metrics": {"sum_rewards": [5, 2, 0, 1]}}]}))  # fmt: skip
    policy = make_policy(prior_dir, repo_id="me/spil_test", eval_info_path=str(eval_info))
    cfg = TrainPipelineConfig(dataset=DatasetConfig(repo_id="local/calvin_d"), policy=policy.config)
    uploaded = {}

    def upload_folder(**kwargs):
        folder = kwargs["folder_path"]
        uploaded.update({p.name: p.read_bytes() for p in folder.iterdir()})
        return mock.Mock(repo_url=mock.Mock(url="https://huggingface.co/me/spil_test"))

    # ModelCard.validate posts the card's YAML to the Hub: the one other network call of a push.
    with mock.patch("lerobot.policies.pretrained.HfApi") as api_cls, mock.patch("huggingface_hub.ModelCard.validate"):
        api = api_cls.return_value
        api.create_repo.return_value = mock.Mock(repo_id="me/spil_test")
        api.upload_folder.side_effect = upload_folder
        policy.push_model_to_hub(cfg)
    assert api.create_repo.call_args.kwargs["repo_id"] == "me/spil_test"
    assert {"config.json", "model.safetensors", "train_config.json", "README.md"} <= set(uploaded)
    card = uploaded["README.md"].decode()
    assert "local/calvin_d" in card and str(prior_dir) in card
    assert "| 75.0% | 50.0% | 25.0% | 25.0% | 25.0% | 2.00 | 4 |" in card
    saved = json.loads(uploaded["config.json"])
    assert saved["type"] == "spil" and saved["skill_prior_config"]["type"] == "spil_skill_prior"


def test_inference_step_of_the_skill_embedding_selector_equals_its_training_forward():
    """select_action's per-skill ``step`` (goal/plan projection once per plan) is the same function as ``forward``."""
    from lerobot_spil.policies.spil.modeling_spil import SkillEmbeddingSelector

    torch.manual_seed(0)
    config = SPILConfig(visual_features=8, latent_goal_dim=4, plan_categoricals=3, plan_classes=4,
                        skill_selector_hidden_dim=16, skill_selector_layers=2)  # fmt: skip
    selector = SkillEmbeddingSelector(config, latent_dim=5)
    assert selector.fast_step
    batch, skills, emb_dim = 2, 4, 2 * config.visual_features
    emb = torch.randn(batch, skills, emb_dim)
    goal_plan = torch.randn(batch, config.latent_goal_dim + config.plan_categoricals * config.plan_classes)
    expected, _, _ = selector(torch.cat([emb, goal_plan[:, None].expand(-1, skills, -1)], dim=-1))
    constant, hidden, steps = selector.plan_constant(goal_plan), None, []
    for k in range(skills):
        z, hidden = selector.step(emb[:, k], constant, hidden)
        steps.append(z)
    torch.testing.assert_close(torch.stack(steps, dim=1), expected, rtol=1e-5, atol=1e-5)


def test_bf16_autocast_trains_and_acts_in_float32(prior_dir):
    """--policy.use_amp=true on CPU: lerobot-train and lerobot-eval wrap the policy in bf16 autocast."""
    policy = make_policy(prior_dir)
    batch = window_batch(2, 2)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss, logs = policy.forward(batch)
    loss.backward()
    assert torch.isfinite(loss) and loss.dtype == torch.float32
    grads = [p.grad for p in policy.get_optim_params()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert any(g.abs().sum() > 0 for g in grads)
    policy.eval()
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        actions = torch.stack([policy.select_action(observation()) for _ in range(3 * policy.model.skill_horizon)])
    assert actions.dtype == torch.float32 and set(actions[..., 6].flatten().tolist()) <= {-1.0, 1.0}


def test_contrastive_loss_uses_the_last_windows_of_each_language_episode(prior_dir):
    """clip_last_windows = N: only language windows among their episode's last N starts (≤ min + N − 1 real
    frames before the padding) join the contrastive loss, as the code's aux_lang_loss_window; 0 takes all."""
    batch = window_batch(1, 4)
    real = torch.tensor([WINDOW, WINDOW, 7, 6, 8])  # play window, then four language windows
    batch["action_is_pad"] = torch.arange(WINDOW)[None] >= real[:, None]
    counts = {}
    for n in (0, 2):
        policy = make_policy(prior_dir, min_window_size=6, clip_last_windows=n)
        _, logs = policy.forward(batch)
        counts[n] = logs["clip_windows"]
    assert counts == {0: 4, 2: 2}  # 7 and 6 real frames are within min + 2 − 1 = 7; 10 and 8 are not
    batch["action_is_pad"][1:] = False  # no language window near its episode's end: loss 0, still trains
    policy = make_policy(prior_dir, min_window_size=6, clip_last_windows=2)
    loss, logs = policy.forward(batch)
    loss.backward()
    assert logs["clip_windows"] == 0 and logs["clip_loss"] == 0.0
    assert all(p.grad is not None for p in policy.model.vision_language.parameters())


def test_state_input_is_normalised_with_the_dataset_stats_and_steers_the_actions(prior_dir, tmp_path):
    mean, std = torch.arange(15.0) / 10, torch.full((15,), 0.5)
    torch.manual_seed(0)
    policy = SPILPolicy(
        tiny_spil_config(prior_dir, state_features=8), dataset_stats={"observation.state": {"mean": mean, "std": std}}
    )
    assert policy.config.perceptual_dim == 24
    encoder = policy.model.state_encoder
    assert torch.equal(encoder.mean, mean[[0, 1, 2, 6]]) and torch.equal(encoder.std, std[[0, 1, 2, 6]])
    # Training: the state reaches the encoder (gradients) and the loss depends on it.
    batch = window_batch(2, 2)
    policy.train()
    loss, _ = policy.forward(batch)
    loss.backward()
    assert encoder.head[0].weight.grad.abs().sum() > 0
    policy.eval()
    moved = dict(batch, **{"observation.state": batch["observation.state"] + 0.3})
    assert policy.forward(batch)[0] != policy.forward(moved)[0]
    # Inference: same images, another TCP pose → only the state part of the embedding moves; a checkpoint keeps
    # the normalisation and acts identically.
    obs = observation()
    far = dict(
        obs, **{"observation.state": obs["observation.state"] + torch.tensor([0.2, -0.2, 0.1, 0, 0, 0, 0.04] + [0] * 8)}
    )
    with torch.no_grad():
        (near_emb, _), (far_emb, _) = policy.model.observe(obs), policy.model.observe(far)
    assert torch.equal(near_emb[:, :16], far_emb[:, :16])
    assert (near_emb[:, 16:] - far_emb[:, 16:]).abs().max() > 0.05
    policy.save_pretrained(tmp_path / "spil")
    loaded = SPILPolicy.from_pretrained(tmp_path / "spil")
    assert torch.equal(loaded.model.state_encoder.mean, encoder.mean)
    actions = []
    for p in (policy, loaded):
        p.reset()
        torch.manual_seed(1)
        actions.append(p.select_action(far))
    assert torch.equal(actions[0], actions[1])


def test_state_input_needs_the_gripper_width(prior_dir):
    features = tiny_spil_config(None)
    short = {**features.input_features, "observation.state": PolicyFeature(FeatureType.STATE, (6,))}
    with pytest.raises(ValueError, match=r"state_features=8 reads the gripper width at observation.state\[6\]"):
        SPILPolicy(tiny_spil_config(prior_dir, state_features=8, input_features=short))


def test_plan_recognition_sequence_feature_is_the_mean_over_real_frames():
    """The window feature (plan logits' input, CLIP's vision side) = mean of to_sequence over the real frames."""
    from lerobot_spil.policies.hulc_encoder import PlanRecognitionNetwork

    torch.manual_seed(0)
    net = PlanRecognitionNetwork(tiny_spil_config(None)).eval()
    emb = torch.randn(3, WINDOW, 16)
    valid = torch.arange(WINDOW)[None] < torch.tensor([[WINDOW], [7], [6]])
    logits, seq_feat = net(emb, valid)
    x = net.transformer(emb + net.position, src_key_padding_mask=~valid)
    expected = torch.stack([net.to_sequence(x[i, valid[i]]).mean(0) for i in range(3)])
    torch.testing.assert_close(seq_feat, expected, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(logits, net.to_plan(expected), rtol=1e-5, atol=1e-6)
    emb[2, 6:] = 100.0  # padding frames do not change the feature
    torch.testing.assert_close(net(emb, valid)[1][2], seq_feat[2], rtol=1e-5, atol=1e-6)
