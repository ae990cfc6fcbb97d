"""SPIL stage 2: imitation learning with base skill priors (paper section "Imitation Learning with Base Skill
Priors", eq. 4, Algorithm 2, Figure 4) as a LeRobot policy.

Networks (paper names; Figure 4):

- encoder f_Φ (HULC, shared with the ``hulc`` policy: ``lerobot_spil.policies.hulc_encoder``): the perceptual
  encoder (two CNNs on the cameras, or an MLP on robot_obs + scene_obs in CALVIN's state setting, chosen by the
  dataset's features), ``GoalEncoder`` for language goals and visual goals (a play window's last frame),
  ``PlanRecognitionNetwork`` over the window and ``PlanProposalNetwork`` from the first frame and the goal,
  ``VisionLanguageProjection`` for HULC's contrastive loss;
- ``SkillEmbeddingSelector`` f_λ: one skill embedding z per N_h frames;
- ``BaseSkillSelector`` f_ω: q(y|c) over (translation, rotation, grasp) on language windows;
- frozen ``SkillGenerator`` f_θ and ``BaseSkillLocator`` f_κ from the stage-1 checkpoint.

``SPILPolicy`` is the thin LeRobot wrapper: ``forward`` computes the loss, ``select_action`` decodes one skill
(N_h actions) per network pass and queues it.
"""

import contextvars
import json
import logging
import re
from pathlib import Path

import draccus
import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.configs import PreTrainedConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION
from safetensors import safe_open
from safetensors.torch import load_file
from torch import Tensor, nn
from torch.distributions import Normal, kl_divergence

from lerobot_spil.action_frames import frame_to_world, world_to_frame
from lerobot_spil.datasets.sampler import BatchRecipe, register_batch_recipe
from lerobot_spil.datasets.schema import NO_INSTRUCTION, STATE
from lerobot_spil.language import OBS_LANGUAGE_EMBEDDING
from lerobot_spil.policies.hulc_encoder import HULCEncoder, masked_mean, plan_distribution, plan_mode
from lerobot_spil.policies.layers import make_mlp, make_rnn
from lerobot_spil.policies.rollout_state import RolloutState
from lerobot_spil.policies.skill_prior.configuration_skill_prior import SkillPriorConfig
from lerobot_spil.policies.skill_prior.modeling_skill_prior import BaseSkillLocator, SkillGenerator
from lerobot_spil.policies.skill_prior.windows import pad_after
from lerobot_spil.skills import BASE_SKILLS

from .configuration_spil import SPILConfig

logger = logging.getLogger(__name__)

SKILL_PRIOR_TYPE = "spil_skill_prior"
# Set while SPILPolicy.from_pretrained builds a policy: f_θ/f_κ then come from the SPIL checkpoint itself.
_BUILDING_FROM_CHECKPOINT = contextvars.ContextVar("spil_building_from_checkpoint", default=False)
_HUB_ID = re.compile(r"^[A-Za-z0-9][\w.-]*/[\w.-]+$")


# --------------------------------------------------------------------------------------------------------
# Stage-1 checkpoint loading.


def _resolve_prior_folder(path: str, revision: str | None) -> Path:
    folder = Path(path).expanduser()
    if folder.is_dir():
        return folder
    if folder.exists():
        raise ValueError(f"skill_prior_path={path!r} is a file; expected a spil_skill_prior checkpoint folder")
    if not _HUB_ID.match(path):
        raise FileNotFoundError(
            f"skill_prior_path={path!r}: no such folder. Expected a stage-1 checkpoint folder holding config.json "
            "and model.safetensors (e.g. outputs/prior/checkpoints/last/pretrained_model) or a Hub id 'owner/name'"
        )
    from huggingface_hub import snapshot_download

    try:
        return Path(snapshot_download(path, revision=revision, allow_patterns=["config.json", "model.safetensors"]))
    except Exception as e:  # offline, missing repo, auth: all mean the same thing to the user
        raise FileNotFoundError(
            f"skill_prior_path={path!r}: not a local folder, and downloading it from the Hub failed ({e})"
        ) from e


def read_skill_prior_config(folder: Path) -> SkillPriorConfig:
    """The stage-1 config of a checkpoint folder; a clear error for a missing file or another policy type."""
    config_file = folder / "config.json"
    if not config_file.is_file():
        raise FileNotFoundError(f"{config_file}: missing; a spil_skill_prior checkpoint folder holds config.json")
    with open(config_file, encoding="utf-8") as f:
        raw = json.load(f)
    if raw.get("type") != SKILL_PRIOR_TYPE:
        raise ValueError(
            f"{config_file}: policy type {raw.get('type')!r}, expected {SKILL_PRIOR_TYPE!r} (a SPIL stage-1 "
            "checkpoint, trained with lerobot-train --policy.type=spil_skill_prior)"
        )
    return skill_prior_config_from_dict(raw)


def skill_prior_config_from_dict(raw: dict) -> SkillPriorConfig:
    config = draccus.decode(PreTrainedConfig, raw)
    if not isinstance(config, SkillPriorConfig):
        raise ValueError(f"stored skill prior config has type {raw.get('type')!r}, expected {SKILL_PRIOR_TYPE!r}")
    return config


def check_prior_compatible(config: SPILConfig, prior: SkillPriorConfig, where: str) -> None:
    """Raise if the stage-1 prior cannot serve this SPIL config (frame, N_h, N_z, action size)."""
    problems = []
    if prior.action_frame != config.action_frame:
        problems.append(f"action_frame is {prior.action_frame!r} but the spil policy uses {config.action_frame!r}")
    if config.skill_horizon is not None and prior.skill_horizon != config.skill_horizon:
        problems.append(f"skill_horizon (N_h) is {prior.skill_horizon} but the spil policy asks for {config.skill_horizon}")
    if config.latent_dim is not None and prior.latent_dim != config.latent_dim:
        problems.append(f"latent_dim (N_z) is {prior.latent_dim} but the spil policy asks for {config.latent_dim}")
    if prior.action_dim != 7:
        problems.append(f"action_dim is {prior.action_dim}, expected 7")
    if problems:
        raise ValueError(f"incompatible skill prior {where}: " + "; ".join(problems))


def load_skill_prior(config: SPILConfig) -> tuple[SkillPriorConfig, SkillGenerator, BaseSkillLocator]:
    """Load f_θ and f_κ from ``config.skill_prior_path`` (strictly: every weight must be present)."""
    if config.skill_prior_path is None:
        raise ValueError(
            "spil needs a stage-1 checkpoint: pass --policy.skill_prior_path=<folder or Hub id> (the "
            "pretrained_model folder of a lerobot-train --policy.type=spil_skill_prior run)"
        )
    folder = _resolve_prior_folder(config.skill_prior_path, config.skill_prior_revision)
    prior_cfg = read_skill_prior_config(folder)
    check_prior_compatible(config, prior_cfg, f"{folder}")
    weights_file = folder / "model.safetensors"
    if not weights_file.is_file():
        raise FileNotFoundError(f"{weights_file}: missing; the stage-1 checkpoint has no weights")
    from safetensors import SafetensorError

    try:
        state = load_file(str(weights_file))
    except (SafetensorError, OSError) as e:
        raise ValueError(
            f"{weights_file}: cannot be read as safetensors ({e}); expected the weights of the stage-1 checkpoint "
            "(the file is truncated or corrupt: copy it again, or retrain stage 1)"
        ) from e
    generator, locator = SkillGenerator(prior_cfg), BaseSkillLocator(prior_cfg)
    for module, prefix in ((generator, "model.generator."), (locator, "model.locator.")):
        sub = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
        try:
            module.load_state_dict(sub, strict=True)
        except RuntimeError as e:
            raise ValueError(f"{weights_file}: weights under {prefix!r} do not fit the stage-1 config: {e}") from e
    return prior_cfg, generator, locator


# --------------------------------------------------------------------------------------------------------
# Building blocks.


class SkillEmbeddingSelector(nn.Module):
    """f_λ: (perceptual embedding, latent goal, plan) at each skill's first frame → skill embedding z.

    A recurrent net over the skill sequence (one step per skill), so inference runs one step per skill with the
    hidden state carried over. With ``skill_regularizer="kl"`` it predicts a Gaussian q(z|x,c) instead.
    """

    def __init__(self, config: SPILConfig, latent_dim: int):
        super().__init__()
        in_dim = config.perceptual_dim + config.latent_goal_dim + config.plan_categoricals * config.plan_classes
        self.rnn = make_rnn(config.selector_rnn_type, in_dim, config.skill_selector_hidden_dim, config.skill_selector_layers)
        self.gaussian = config.skill_regularizer == "kl"
        self.head = nn.Linear(config.skill_selector_hidden_dim, latent_dim * (2 if self.gaussian else 1))

    def forward(self, x: Tensor, hidden=None) -> tuple[Tensor, Tensor | None, object]:
        """x (B, S, in) → mean (B, S, N_z), scale (B, S, N_z) or None, new hidden state."""
        out, hidden = self.rnn(x, hidden)
        y = self.head(out)
        if not self.gaussian:
            return y, None, hidden
        mu, scale = y.chunk(2, dim=-1)
        return mu, F.softplus(scale) + 1e-4, hidden

    @property
    def fast_step(self) -> bool:
        """Whether :meth:`step` may split the first layer's input projection (the ReLU Elman RNN)."""
        return isinstance(self.rnn, nn.RNN) and self.rnn.nonlinearity == "relu" and self.rnn.bias

    def plan_constant(self, goal_plan: Tensor) -> Tensor:
        """The first layer's pre-activation from the (latent goal, plan) part of the input plus both biases,
        (B, H): constant between replans, so inference computes it once per plan instead of once per skill.
        The first layer's input-to-hidden matmul splits exactly: W_ih·[e; g; p] = W_ih[:, :E]·e + W_ih[:, E:]·[g; p]."""
        w = self.rnn.weight_ih_l0
        e = w.shape[1] - goal_plan.shape[-1]
        return torch.addmm(self.rnn.bias_ih_l0 + self.rnn.bias_hh_l0, goal_plan, w[:, e:].T)

    def step(self, emb: Tensor, constant: Tensor, hidden: Tensor | None) -> tuple[Tensor, Tensor]:
        """One inference step of the ReLU RNN, the same function as :meth:`forward` on ``[emb; goal; plan]``
        (up to float rounding): emb (B, E), ``constant`` from :meth:`plan_constant`, hidden (layers, B, H) or
        None (zeros: the hidden-to-hidden matmuls are skipped) → (mean z (B, N_z), new hidden)."""
        rnn = self.rnn
        w0 = rnn.weight_ih_l0
        x = torch.addmm(constant, emb, w0[:, : emb.shape[-1]].T)
        out = []
        for layer in range(rnn.num_layers):
            if layer:
                x = torch.addmm(
                    getattr(rnn, f"bias_ih_l{layer}") + getattr(rnn, f"bias_hh_l{layer}"),
                    x, getattr(rnn, f"weight_ih_l{layer}").T,
                )  # fmt: skip
            if hidden is not None:  # out of place, so that autocast (use_amp) sees it
                x = torch.addmm(x, hidden[layer], getattr(rnn, f"weight_hh_l{layer}").T)
            x = x.relu_()
            out.append(x)
        y = self.head(x)
        return (y.chunk(2, dim=-1)[0] if self.gaussian else y), torch.stack(out)


class BaseSkillSelector(nn.Module):
    """f_ω = q_ω(y|c): its own language embedding (MLP on the sentence embedding) and the perceptual embedding
    at each skill's first frame → a recurrent net → logits over (translation, rotation, grasp)."""

    def __init__(self, config: SPILConfig):
        super().__init__()
        self.language_encoder = make_mlp(
            config.language_embedding_dim, config.language_encoder_hidden_dim, 2, config.language_encoder_dim
        )
        in_dim = config.perceptual_dim + config.language_encoder_dim
        self.rnn = make_rnn(
            config.selector_rnn_type, in_dim, config.base_skill_selector_hidden_dim, config.base_skill_selector_layers
        )
        self.head = nn.Linear(config.base_skill_selector_hidden_dim, len(BASE_SKILLS))

    def forward(self, skill_emb: Tensor, sentence_emb: Tensor) -> Tensor:
        """skill_emb (B, S, 128), sentence_emb (B, 384) → logits (B, S, 3)."""
        lang = self.language_encoder(sentence_emb)[:, None].expand(-1, skill_emb.shape[1], -1)
        return self.head(self.rnn(torch.cat([skill_emb, lang], dim=-1))[0])


class SPIL(HULCEncoder):
    """All networks of Algorithm 2: HULC's f_Φ (the base class) plus f_λ, f_ω and the frozen f_θ and f_κ (no
    gradient, always in eval mode)."""

    def __init__(
        self,
        config: SPILConfig,
        prior_config: SkillPriorConfig,
        generator: SkillGenerator,
        locator: BaseSkillLocator,
    ):
        super().__init__(config)
        self.skill_embedding_selector = SkillEmbeddingSelector(config, prior_config.latent_dim)
        self.base_skill_selector = BaseSkillSelector(config) if config.use_base_skills else None
        self.skill_generator = generator.requires_grad_(False).eval()
        self.base_skill_locator = locator.requires_grad_(False).eval()
        # Training randomness (truncation, shifts, plan samples, dropout) is drawn from a stream seeded by
        # (rng_seed, training_forwards), both saved in the weights: a resumed run continues it exactly, however
        # the trainer's own RNG was consumed in between (e.g. by a new DataLoader iterator).
        self.register_buffer("rng_seed", torch.tensor(torch.initial_seed() % (2**31), dtype=torch.int64))
        self.register_buffer("training_forwards", torch.zeros((), dtype=torch.int64))

    def train(self, mode: bool = True) -> "SPIL":
        super().train(mode)
        self.skill_generator.eval()  # frozen parts never switch to training behaviour
        self.base_skill_locator.eval()
        return self

    def language_only_modules(self) -> list[nn.Module]:
        mods = [self.language_goal_encoder, self.vision_language]
        return mods + ([self.base_skill_selector] if self.base_skill_selector is not None else [])

    def decode_skills(self, z: Tensor) -> Tensor:
        """Frozen f_θ: z (…, N_z) → actions (…, N_h, 7) in the prior's frame (gradients flow to z only)."""
        lead = z.shape[:-1]
        # cuDNN refuses RNN backward in eval mode; f_θ must stay in eval mode, so use the native kernel.
        with torch.backends.cudnn.flags(enabled=not (z.is_cuda and torch.is_grad_enabled())):
            actions = self.skill_generator(z.reshape(-1, z.shape[-1]))
        return actions.reshape(*lead, *actions.shape[-2:])


class SPILPolicy(PreTrainedPolicy):
    """SPIL (stage 2), trained with ``lerobot-train --policy.type=spil --policy.skill_prior_path=…`` and
    evaluated with ``lerobot-eval --policy.path=…``."""

    config_class = SPILConfig
    name = "spil"

    def __init__(self, config: SPILConfig, **kwargs):
        super().__init__(config)
        config.validate_features()
        # lerobot-train builds the policy with its dataset's metadata, before its sampler: ask for Algorithm 2's
        # batches (and refuse a dataset without the episodes they need, before any step).
        meta = kwargs.get("dataset_meta")
        self._batch_recipe = None if meta is None else register_batch_recipe(
            BatchRecipe.for_dataset(meta, "spil", config.play_batch_size, config.language_batch_size)
        )
        if _BUILDING_FROM_CHECKPOINT.get():
            if config.skill_prior_config is None:
                raise ValueError(
                    "this spil checkpoint's config.json has no 'skill_prior_config' (the stage-1 config recorded at "
                    "training time), so its frozen skill generator cannot be rebuilt"
                )
            prior_cfg = skill_prior_config_from_dict(config.skill_prior_config)
            check_prior_compatible(config, prior_cfg, "recorded in this spil checkpoint")
            generator, locator = SkillGenerator(prior_cfg), BaseSkillLocator(prior_cfg)  # weights: checkpoint
        else:
            prior_cfg, generator, locator = load_skill_prior(config)
            config.skill_prior_config = draccus.encode(prior_cfg, PreTrainedConfig)
        config.skill_horizon, config.latent_dim = prior_cfg.skill_horizon, prior_cfg.latent_dim
        self.prior_config = prior_cfg
        self.euler_convention = getattr(prior_cfg, "euler_convention", "xyz")
        self.frame_reference = getattr(prior_cfg, "frame_reference", "first")
        self.model = SPIL(config, prior_cfg, generator, locator)
        # lerobot-train passes the dataset's statistics; a checkpoint brings its own buffers.
        self.model.set_dataset_stats(kwargs.get("dataset_stats"), warn=not _BUILDING_FROM_CHECKPOINT.get())
        self.reset()

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, **kwargs) -> "SPILPolicy":
        """Load a SPIL checkpoint; it is self-contained (the stage-1 prior path is never read)."""
        token = _BUILDING_FROM_CHECKPOINT.set(True)
        try:
            return super().from_pretrained(pretrained_name_or_path, **kwargs)
        finally:
            _BUILDING_FROM_CHECKPOINT.reset(token)

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        """Like LeRobot's, but a checkpoint lacking weights (e.g. the frozen f_θ/f_κ) is an error, not a log."""
        with safe_open(model_file, framework="pt") as f:
            stored = set(f.keys())
        missing = sorted(set(model.state_dict()) - stored)
        if missing:
            raise ValueError(f"{model_file}: lacks {len(missing)} spil weights, e.g. {missing[:3]}")
        return super()._load_as_safetensor(model, model_file, map_location, strict)

    def get_optim_params(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        """Forget every sub-env's queued actions, plan, latent goal and selector state (lerobot-eval calls it at
        the start of each batch of episodes)."""
        self._rollout = RolloutState()

    # ---------------------------------------------------------------------------------------------- training

    @property
    def skill_horizon(self) -> int:
        return self.prior_config.skill_horizon

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        """Loss of one batch of windows (eq. 4 + plan KL + contrastive loss); the batch is not modified."""
        if not self.training:
            return self._loss(batch)
        if self._batch_recipe is not None:
            self._batch_recipe.check_batch(self.model.tasks_of(batch, batch[ACTION].shape[0]))
        with self.model.training_rng():
            return self._loss(batch)

    def _loss(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        cfg, model, n_h = self.config, self.model, self.skill_horizon
        b, t = model.window_shape(batch)
        device = batch[ACTION].device
        valid = model.window_mask(batch, b, t, device)
        tasks = model.tasks_of(batch, b)
        is_lang = torch.tensor([task != NO_INSTRUCTION for task in tasks], device=device)

        # f_Φ: perceptual embeddings of the real frames only (padding and truncated tails are never encoded).
        emb = model.encode_windows(batch, valid, augment=self.training)

        # Padding of windows shorter than T (``window_padding``: "repeat" as the original, or "mask").
        lengths = valid.sum(1)
        emb, state, frames = model.pad_windows(emb, batch[STATE], valid)

        # Goals: the instruction (language windows) or the window's last real frame (play windows). Plans:
        # recognition over the window (sampled straight-through in training, its mode in evaluation), and
        # proposal from the first frame and the goal.
        sentence = model.sentence_embeddings(batch) if bool(is_lang.any()) else None
        goal, lang_goal = model.latent_goals(emb, valid, is_lang, sentence)
        plan, rec_logits, prop_logits, seq_feat = model.latent_plans(emb, frames, goal)

        # f_λ: one skill embedding per N_h frames (n + 1 = ceil(T / N_h) skills), decoded by the frozen f_θ.
        starts = torch.arange(0, t, n_h, device=device)
        skill_valid = frames[:, starts]
        selector_in = torch.cat([emb[:, starts], goal[:, None].expand(-1, len(starts), -1),
                                 plan[:, None].expand(-1, len(starts), -1)], dim=-1)  # fmt: skip
        z_mu, z_scale, _ = model.skill_embedding_selector(selector_in)
        z = z_mu if z_scale is None else Normal(z_mu, z_scale).rsample()
        pred = model.decode_skills(z).flatten(1, 2)[:, :t]  # (B, T, 7) in the prior's frame

        # Targets: the dataset's world-frame rel actions in the skills' frame (one shared conversion).
        if self.frame_reference == "first":  # each skill's actions relative to its first frame's pose
            state = state[:, (torch.arange(t, device=device) // n_h) * n_h]
        target = world_to_frame(batch[ACTION], state, cfg.action_frame, self.euler_convention).to(pred.dtype)
        if cfg.window_padding == "repeat":  # the original's padding of relative actions: no motion, gripper held
            target = pad_after(target, lengths)

        # eq. 4, reconstruction term (L_huber): Huber loss on the 6 pose dims + the code's gripper hinge loss; with
        # HULC's plan KL, per group of windows (rows).
        pose_error = F.huber_loss(pred[..., :6], target[..., :6], reduction="none", delta=cfg.huber_delta)
        gripper_error = (1 - pred[..., 6] * target[..., 6]).clamp_min(0.0)

        def reconstruction_and_kl(rows) -> tuple[Tensor, Tensor, Tensor]:
            return (masked_mean(pose_error[rows], frames[rows]), masked_mean(gripper_error[rows], frames[rows]),
                    model.plan_kl(rec_logits, prop_logits, rows))  # fmt: skip

        pose_loss, gripper_loss, plan_kl = reconstruction_and_kl(slice(None))
        action_loss = cfg.pose_loss_weight * pose_loss + cfg.gripper_loss_weight * gripper_loss
        lang = is_lang.nonzero().squeeze(1)
        # "code": the original's training step, (L_play + L_lang) / 2, each the mean over its own windows, and the
        # γ terms below inside L_lang (so they weigh half as much against the action loss as in one pooled mean).
        parts = {}
        for name, rows in model.loss_groups(is_lang).items():
            pose, grip, kl = reconstruction_and_kl(rows)
            parts[name] = cfg.pose_loss_weight * pose + cfg.gripper_loss_weight * grip + cfg.kl_beta * kl
        logs = {"action_loss": action_loss.item(), "pose_loss": pose_loss.item(), "gripper_loss": gripper_loss.item(),
                "plan_kl": plan_kl.item(), "lang_share": len(lang) / b, "clip_windows": 0}  # fmt: skip

        clip_term = None
        if lang_goal is not None:
            # HULC's contrastive vision–language loss on the language windows (by default the last ones of each
            # language episode only, as the code's aux_lang_loss_window); outside the average, as in the code.
            for_clip = model.clip_windows(batch, is_lang, b, t)
            clip_loss = model.vision_language(seq_feat[is_lang][for_clip], lang_goal[for_clip])
            clip_term = cfg.clip_beta * clip_loss
            logs["clip_loss"], logs["clip_windows"] = clip_loss.item(), int(for_clip.sum())
            if model.base_skill_selector is not None:
                skill_loss, cat_loss = self._base_skill_terms(
                    emb[lang][:, starts], sentence[lang].to(emb.dtype), z_mu[lang],
                    None if z_scale is None else z_scale[lang], z[lang], skill_valid[lang],
                )  # fmt: skip
                # eq. 4: L = L_huber + γ1·Σ_k q_ω(y=k|c)·L_skill,k + γ2·D_KL(q_ω(y|c) ‖ p(y)) (as a loss to minimise)
                key = "lang" if cfg.loss_weighting == "code" else "all"
                parts[key] = parts[key] + cfg.gamma_1 * skill_loss + cfg.gamma_2 * cat_loss
                logs["skill_loss"], logs["cat_loss"] = skill_loss.item(), cat_loss.item()
        loss = sum(parts.values()) / len(parts)
        if clip_term is not None:
            loss = loss + clip_term

        # Parameters this batch did not use still join the graph with zero gradient (DDP).
        loss = loss + model.unused_parameters(lang_goal is not None, bool(is_lang.all()))
        logs["loss"] = loss.item()
        return loss, logs

    def _base_skill_terms(
        self, skill_emb: Tensor, sentence: Tensor, z_mu: Tensor, z_scale: Tensor | None, z: Tensor, skill_valid: Tensor
    ) -> tuple[Tensor, Tensor]:
        """γ1 and γ2 terms of eq. 4 on language windows: (L_skill, L_cat), averaged over the skills that take
        part (all of them with ``window_padding="repeat"``)."""
        logits = self.model.base_skill_selector(skill_emb, sentence)  # f_ω: (B, S, 3)
        q = logits.softmax(-1)
        log_q = logits.log_softmax(-1)
        p_mu, p_scale = self.model.base_skill_locator()  # f_κ: (3, N_z) each, frozen
        prior = Normal(p_mu.to(z.dtype), p_scale.to(z.dtype))
        if z_scale is None:
            # Base skill regulariser, code form: NLL of the selected z under p_κ(z|y=k), mean over latent dims.
            per_skill = -prior.log_prob(z.unsqueeze(-2)).mean(-1)  # (B, S, 3)
        else:
            # Base skill regulariser, paper form: D_KL(q_Φ,λ(z|x,c) ‖ p_κ(z|y=k)), summed over latent dims.
            per_skill = kl_divergence(Normal(z_mu.unsqueeze(-2), z_scale.unsqueeze(-2)), prior).sum(-1)
        skill_loss = masked_mean((q * per_skill).sum(-1), skill_valid)
        # Categorical regulariser D_KL(q_ω(y|c) ‖ p(y)). The code's scale ("code" weighting): the mean over the 3
        # classes of q·log(q/p) with q clipped at 1e-3, i.e. about a third of the KL.
        log_p = torch.tensor(self.config.base_skill_prior, device=q.device, dtype=q.dtype).log()
        if self.config.loss_weighting == "code":
            q_clipped = q.clamp_min(1e-3)
            per_skill_cat = (q_clipped * (q_clipped.log() - log_p)).mean(-1)
        else:
            per_skill_cat = (q * (log_q - log_p)).sum(-1)
        cat_loss = masked_mean(per_skill_cat, skill_valid)
        return skill_loss, cat_loss

    # --------------------------------------------------------------------------------------------- inference

    def _observation_step(self, batch: dict[str, Tensor], envs: np.ndarray | None = None) -> tuple[Tensor, Tensor]:
        """Perceptual embeddings and robot states (n, 15) of the current frame of the sub-envs ``envs`` (all
        when None): only those frames are encoded."""
        frames = self.model.current_frames(batch)
        state = batch[STATE]
        frames[STATE] = state = state[:, -1] if state.ndim == 3 else state
        if envs is not None:
            rows = torch.from_numpy(envs).to(state.device)
            frames = {key: x.index_select(0, rows) for key, x in frames.items()}
            state = frames[STATE]
        return self.model.encode_observations(frames), state

    def _next_skills(self, batch: dict[str, Tensor], envs: np.ndarray | None) -> Tensor:
        """The next skill of the sub-envs ``envs`` (all when None), (n, N_h, 7) world-frame rel actions with the
        gripper ±1, in one network pass; advances their selector hidden state and replans those whose plan is
        due (none yet, or ``replan_every`` actions since the last plan)."""
        cfg, model, rollout = self.config, self.model, self._rollout
        idx = rollout.indices(envs)
        emb, state = self._observation_step(batch, envs)
        selector = model.skill_embedding_selector
        age = rollout.steps_since("plan", idx)
        due = (age < 0) | (age >= cfg.replan_every)
        if due.any():
            replan = idx[due]
            sentences = self.model.sentence_embeddings(batch)
            no_goal = replan[~rollout.holds("goal", replan)]
            if len(no_goal):  # the latent goal depends on the instruction only: once per instruction and sub-env
                own = sentences.index_select(0, torch.from_numpy(no_goal).to(sentences.device)).to(emb.dtype)
                rollout.put("goal", model.language_goal_encoder(own), no_goal)
            goal = rollout.get("goal", replan)
            first = emb if due.all() else emb[torch.from_numpy(due).to(emb.device)]
            logits = model.plan_proposal(first, goal)
            rollout.check_finite(
                logits, "plan proposal logits", replan, self.name, lambda: self._inputs_of(batch, replan)
            )
            proposal = plan_distribution(logits, cfg.plan_categoricals, cfg.plan_classes)
            plan = proposal.sample() if cfg.plan_sampling == "sample" else plan_mode(proposal, cfg.plan_classes)
            goal_plan = torch.cat([goal, plan.flatten(1).to(emb.dtype)], dim=-1)
            constant = selector.plan_constant(goal_plan) if selector.fast_step else goal_plan
            rollout.put("plan_constant", constant, replan)
            rollout.put("plan", goal_plan[:, goal.shape[-1] :], replan)
            rollout.mark("plan", replan)  # replan_every counts actions handed out from here
            rollout.forget("hidden", replan)  # the selector starts afresh with each plan
        constant, hidden = rollout.get("plan_constant", idx), rollout.get("hidden", idx)
        if selector.fast_step:  # goal and plan enter through a per-plan constant (same function, less work)
            z, hidden = selector.step(emb, constant, hidden)
        else:
            z, _, hidden = selector(torch.cat([emb, constant], dim=-1)[:, None], hidden)
            z = z[:, 0]
        rollout.put("hidden", hidden, idx, batch_dim=1)  # (layers, n, H), or an LSTM's (h, c)
        skill = model.decode_skills(z).float()  # (n, N_h, 7) in the prior's frame, relative to the current pose
        # float32 actions even under autocast (--policy.use_amp): envs and robots take float32 arrays.
        actions = frame_to_world(skill, state[:, None], cfg.action_frame, self.euler_convention).float()
        rollout.check_finite(actions, "actions", idx, self.name, lambda: self._inputs_of(batch, idx))
        gripper = torch.where(actions[..., 6:] > 0, 1.0, -1.0).to(actions.dtype)  # the code's wrapper: ±1
        return torch.cat([actions[..., :6], gripper], dim=-1)

    def _inputs_of(self, batch: dict[str, Tensor], envs: np.ndarray) -> dict[str, Tensor]:
        """The observation tensors of some sub-envs, for the non-finite-output error to say where NaN came from."""
        cfg = self.config
        keys = (cfg.static_image_key, cfg.gripper_image_key, STATE, OBS_LANGUAGE_EMBEDDING)
        present = [k for k in keys if isinstance(batch.get(k), Tensor)]
        return {k: batch[k].index_select(0, torch.from_numpy(envs).to(batch[k].device)) for k in present}

    def _begin_step(self, batch: dict) -> None:
        """Read the sub-envs' instructions; reset the state of those whose instruction changed."""
        tasks = self.model.tasks_of(batch, batch[STATE].shape[0])
        if NO_INSTRUCTION in tasks:
            raise ValueError(
                f"spil acts on language instructions; got task {NO_INSTRUCTION!r} (play, no instruction) at inference"
            )
        self._rollout.begin_step(tasks)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The next skill of every sub-env: (B, N_h, 7) world-frame rel actions, gripper ±1.

        Stateful like the original rollout: each call advances every sub-env's skill selector hidden state by one
        skill and replans a sub-env every ``replan_every`` actions; a sub-env whose instruction changed starts
        afresh. :meth:`select_action` queues these chunks.
        """
        self._begin_step(batch)
        actions = self._next_skills(batch, None)
        self._rollout.end_step(actions.shape[1])
        return actions

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """One world-frame rel action per sub-env (B, 7).

        Networks run once per skill, on all the sub-envs whose queue ran dry at this step together (all of them
        while they stay in step). Queue, plan, latent goal and selector state are kept per sub-env and reset
        only for the sub-env whose instruction changed (lerobot-eval moves that chain to its next subtask).
        """
        self._begin_step(batch)
        rollout = self._rollout
        envs = rollout.envs_needing_actions()
        if len(envs):
            rollout.push_actions(envs, self._next_skills(batch, None if len(envs) == rollout.num_envs else envs))
        action = rollout.pop_actions()
        rollout.end_step()
        return action

    # ------------------------------------------------------------------------------------------------- Hub

    def generate_model_card(self, dataset_repo_id, model_type, license, tags, cfg=None, dataset_meta=None):
        """LeRobot's card plus what a SPIL user needs: training data, stage-1 source, CALVIN evaluation row."""
        from .hub import spil_card_section

        card = super().generate_model_card(dataset_repo_id, model_type, license, tags, cfg=cfg, dataset_meta=dataset_meta)
        card.text = card.text + "\n" + spil_card_section(self.config, dataset_repo_id, dataset_meta)
        return card
