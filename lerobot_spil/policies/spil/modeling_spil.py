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

``SPIL`` (the network) computes: ``compute_loss`` gives the terms of the stage-2 objective, which
:func:`spil_objective` weighs in one expression (eq. 4 plus HULC's plan KL and contrastive loss);
``observe``, ``plan_input`` and ``next_skill`` are the inference step. ``SPILPolicy`` is the thin LeRobot wrapper:
the stage-1 prior, the per-sub-env rollout state (queue, plan, goal, selector state), reset and the model card.
"""

import copy
import logging

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.configs import PreTrainedConfig
from torch import Tensor, nn
from torch.distributions import Normal, kl_divergence

from lerobot_spil.action_frames import frame_to_world
from lerobot_spil.datasets.schema import ACTION, NO_INSTRUCTION, STATE
from lerobot_spil.language import OBS_LANGUAGE_EMBEDDING
from lerobot_spil.policies.hulc_encoder import HULCEncoder, masked_mean, plan_distribution, plan_mode
from lerobot_spil.policies.layers import make_mlp, make_rnn
from lerobot_spil.policies.pretrained_hulc_encoder import HULCEncoderPolicy
from lerobot_spil.policies.skill_prior.checkpoint import (
    load_skill_networks,
    read_skill_prior_config,
    resolve_skill_prior_folder,
    skill_prior_config_from_dict,
    skill_prior_config_to_dict,
)
from lerobot_spil.policies.skill_prior.configuration_skill_prior import SkillPriorConfig
from lerobot_spil.policies.skill_prior.modeling_skill_prior import BaseSkillLocator, SkillGenerator
from lerobot_spil.policies.skill_prior.windows import skill_frame_states, to_skill_frame
from lerobot_spil.skills import BASE_SKILLS

from .configuration_spil import SPILConfig

logger = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------------------------
# The stage-1 prior of a spil config.


def check_prior_compatible(config: SPILConfig, prior: SkillPriorConfig, where: str) -> None:
    """Raise if the stage-1 prior cannot serve this SPIL config (frame, N_h, N_z, action size)."""
    problems = []
    if prior.action_frame != config.action_frame:
        problems.append(f"action_frame is {prior.action_frame!r} but the spil policy uses {config.action_frame!r}")
    if config.skill_horizon is not None and prior.skill_horizon != config.skill_horizon:
        problems.append(
            f"skill_horizon (N_h) is {prior.skill_horizon} but the spil policy asks for {config.skill_horizon}"
        )
    if config.latent_dim is not None and prior.latent_dim != config.latent_dim:
        problems.append(f"latent_dim (N_z) is {prior.latent_dim} but the spil policy asks for {config.latent_dim}")
    if prior.action_dim != 7:
        problems.append(f"action_dim is {prior.action_dim}, expected 7")
    if problems:
        raise ValueError(f"incompatible skill prior {where}: " + "; ".join(problems))


def load_skill_prior(config: SPILConfig) -> tuple[SkillPriorConfig, SkillGenerator, BaseSkillLocator]:
    """The stage-1 config and f_θ, f_κ of ``config.skill_prior_path``, checked against the spil config before
    any weight is read."""
    if config.skill_prior_path is None:
        raise ValueError(
            "spil needs a stage-1 checkpoint: pass --policy.skill_prior_path=<folder or Hub id> (the "
            "pretrained_model folder of a lerobot-train --policy.type=spil_skill_prior run)"
        )
    folder = resolve_skill_prior_folder(config.skill_prior_path, config.skill_prior_revision)
    prior_cfg = read_skill_prior_config(folder)
    check_prior_compatible(config, prior_cfg, f"{folder}")
    return (prior_cfg, *load_skill_networks(folder, prior_cfg))


def recorded_skill_prior(config: SPILConfig) -> SkillPriorConfig:
    """The stage-1 config a SPIL checkpoint recorded at training time (its f_θ/f_κ are in its own weights)."""
    if config.skill_prior_config is None:
        raise ValueError(
            "this spil checkpoint's config.json has no 'skill_prior_config' (the stage-1 config recorded at "
            "training time), so its frozen skill generator cannot be rebuilt"
        )
    prior_cfg = skill_prior_config_from_dict(config.skill_prior_config)
    check_prior_compatible(config, prior_cfg, "recorded in this spil checkpoint")
    return prior_cfg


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
        self.rnn = make_rnn(
            config.selector_rnn_type, in_dim, config.skill_selector_hidden_dim, config.skill_selector_layers
        )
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


# --------------------------------------------------------------------------------------------------------
# The terms of eq. 4 and the stage-2 objective.


def base_skill_regularizer(
    q: Tensor, z_mu: Tensor, z_scale: Tensor | None, z: Tensor, p_mu: Tensor, p_scale: Tensor, skill_valid: Tensor
) -> Tensor:
    """L_skill of eq. 4: Σ_k q_ω(y=k|c)·L_skill,k, mean over the skills that take part (``skill_valid`` (B, S)).

    q (B, S, 3) from f_ω; the selected skill embeddings z (B, S, N_z) (with mean ``z_mu`` and, for the paper's
    Gaussian f_λ, scale ``z_scale``); p_κ(z|y=k) = N(p_mu[k], p_scale[k]) (3, N_z) from the frozen f_κ.
    """
    prior = Normal(p_mu.to(z.dtype), p_scale.to(z.dtype))
    if z_scale is None:
        # Code form: NLL of the selected z under p_κ(z|y=k), mean over latent dims.
        per_skill = -prior.log_prob(z.unsqueeze(-2)).mean(-1)  # (B, S, 3)
    else:
        # Paper form: D_KL(q_Φ,λ(z|x,c) ‖ p_κ(z|y=k)), summed over latent dims.
        per_skill = kl_divergence(Normal(z_mu.unsqueeze(-2), z_scale.unsqueeze(-2)), prior).sum(-1)
    return masked_mean((q * per_skill).sum(-1), skill_valid)


def categorical_regularizer(
    logits: Tensor, base_skill_prior: tuple[float, ...], skill_valid: Tensor, code_scale: bool
) -> Tensor:
    """L_cat of eq. 4: D_KL(q_ω(y|c) ‖ p(y)) of f_ω's logits (B, S, 3), mean over the skills that take part.

    ``code_scale`` (``loss_weighting="code"``): the released code's form, the mean over the 3 classes of
    q·log(q/p) with q clipped at 1e-3, i.e. about a third of the KL."""
    q = logits.softmax(-1)
    log_p = torch.tensor(base_skill_prior, device=q.device, dtype=q.dtype).log()
    if code_scale:
        q_clipped = q.clamp_min(1e-3)
        per_skill = (q_clipped * (q_clipped.log() - log_p)).mean(-1)
    else:
        per_skill = (q * (logits.log_softmax(-1) - log_p)).sum(-1)
    return masked_mean(per_skill, skill_valid)


def spil_objective(terms: dict[str, Tensor], config: SPILConfig) -> Tensor:
    """The stage-2 objective from :meth:`SPIL.compute_loss`'s terms, each already weighed over the windows as
    ``loss_weighting`` says (so ``"code"`` gives the original's (L_play + L_lang) / 2 with the γ terms in L_lang).
    """
    # eq. 4 + HULC: L = L_huber + γ1·L_skill + γ2·L_cat + β·KL_plan + β_clip·L_clip
    return (
        terms["huber"] + config.gamma_1 * terms["skill"] + config.gamma_2 * terms["cat"]
        + config.plan_kl_beta * terms["plan_kl"] + config.clip_beta * terms["clip"]
    )  # fmt: skip


# --------------------------------------------------------------------------------------------------------
# The network.


class SPIL(HULCEncoder):
    """All networks of Algorithm 2: HULC's f_Φ (the base class) plus f_λ, f_ω and the frozen f_θ and f_κ (no
    gradient, always in eval mode); the stage-2 loss terms and the inference step."""

    def __init__(
        self,
        config: SPILConfig,
        prior_config: SkillPriorConfig,
        generator: SkillGenerator,
        locator: BaseSkillLocator,
    ):
        super().__init__(config)
        self.prior_config = prior_config
        self.skill_horizon = prior_config.skill_horizon  # N_h
        # The prior's skill frame: skills are decoded, and targets converted, as stage 1 learnt them.
        self.euler_convention = getattr(prior_config, "euler_convention", "xyz")
        self.frame_reference = getattr(prior_config, "frame_reference", "first")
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

    # ---------------------------------------------------------------------------------------------- training

    def compute_loss(
        self, batch: dict[str, Tensor], plan_source: str = "recognition"
    ) -> tuple[dict[str, Tensor], dict[str, float]]:
        """The terms of :func:`spil_objective` on a batch of windows (play and language), and the logs.

        Terms, each weighed over the windows as ``loss_weighting`` says: ``huber`` (L_huber: Huber loss on the 6
        pose dims + the code's gripper hinge loss), ``skill`` and ``cat`` (L_skill, L_cat on the language
        windows), ``plan_kl`` (HULC's balanced plan KL) and ``clip`` (HULC's contrastive loss). Logs: plain
        floats, the action loss and plan KL over all windows. The batch is not modified.
        ``plan_source`` picks the plan the decoder gets (:meth:`latent_plans`; diagnostics only).
        """
        cfg, n_h = self.config, self.skill_horizon
        b, t = self.window_shape(batch)
        device = batch[ACTION].device
        valid = self.window_mask(batch, b, t, device)
        tasks = self.tasks_of(batch, b)
        is_lang = torch.tensor([task != NO_INSTRUCTION for task in tasks], device=device)

        # f_Φ: perceptual embeddings of the real frames only (padding and truncated tails are never encoded).
        emb = self.encode_windows(batch, valid, augment=self.training)

        # Padding of windows shorter than T (``window_padding``: "repeat" as the original, or "mask").
        lengths = valid.sum(1)
        emb, state, frames = self.pad_windows(emb, batch[STATE], valid)

        # Goals: the instruction (language windows) or the window's last real frame (play windows). Plans:
        # recognition over the window (sampled straight-through in training, its mode in evaluation), and
        # proposal from the first frame and the goal.
        sentence = self.sentence_embeddings(batch) if bool(is_lang.any()) else None
        goal, lang_goal = self.latent_goals(emb, valid, is_lang, sentence)
        plan, rec_logits, prop_logits, seq_feat = self.latent_plans(emb, frames, goal, plan_source)

        # f_λ: one skill embedding per N_h frames (n + 1 = ceil(T / N_h) skills), decoded by the frozen f_θ.
        starts = torch.arange(0, t, n_h, device=device)
        skill_valid = frames[:, starts]
        selector_in = torch.cat([emb[:, starts], goal[:, None].expand(-1, len(starts), -1),
                                 plan[:, None].expand(-1, len(starts), -1)], dim=-1)  # fmt: skip
        z_mu, z_scale, _ = self.skill_embedding_selector(selector_in)
        z = z_mu if z_scale is None else Normal(z_mu, z_scale).rsample()
        pred = self.decode_skills(z).flatten(1, 2)[:, :t]  # (B, T, 7) in the prior's frame

        # Targets: the dataset's world-frame rel actions in the skills' frame (the conversion stage 1 trains with);
        # "repeat" padding: the original's padding of relative actions, no motion, gripper held.
        target = to_skill_frame(
            batch[ACTION], skill_frame_states(state, t, n_h, self.frame_reference), cfg.action_frame,
            self.euler_convention, lengths if cfg.window_padding == "repeat" else None,
        ).to(pred.dtype)  # fmt: skip

        # eq. 4, reconstruction term (L_huber): Huber loss on the 6 pose dims + the code's gripper hinge loss; with
        # HULC's plan KL, per group of windows (rows).
        pose_error = F.huber_loss(pred[..., :6], target[..., :6], reduction="none", delta=cfg.huber_delta)
        gripper_error = (1 - pred[..., 6] * target[..., 6]).clamp_min(0.0)

        def action_loss_and_kl(rows) -> tuple[Tensor, Tensor, Tensor]:
            pose, grip = masked_mean(pose_error[rows], frames[rows]), masked_mean(gripper_error[rows], frames[rows])
            return (
                pose,
                grip,
                cfg.pose_loss_weight * pose + cfg.gripper_loss_weight * grip,
                self.plan_kl(rec_logits, prop_logits, rows),
            )

        pose_loss, gripper_loss, action_loss, plan_kl = action_loss_and_kl(slice(None))
        # The groups of windows whose losses are averaged: "code", the original's (L_play + L_lang) / 2, each the
        # mean over its own windows, with the γ terms inside L_lang (so they weigh 1 / (number of groups));
        # "pooled", one group.
        groups = [action_loss_and_kl(rows) for rows in self.loss_groups(is_lang).values()]
        zero = rec_logits.new_zeros((), dtype=torch.float32)
        terms = {
            # + 0 · the parameters this batch did not use: DDP then sees every parameter on every rank.
            "huber": sum(g[2] for g in groups) / len(groups)
            + self.unused_parameters(lang_goal is not None, bool(is_lang.all())),
            "skill": zero, "cat": zero, "plan_kl": sum(g[3] for g in groups) / len(groups), "clip": zero,
        }  # fmt: skip
        logs = {"action_loss": action_loss.item(), "pose_loss": pose_loss.item(), "gripper_loss": gripper_loss.item(),
                "plan_kl": plan_kl.item(), "lang_share": int(is_lang.sum()) / b, "clip_windows": 0}  # fmt: skip

        if lang_goal is not None:
            # HULC's contrastive vision–language loss on the language windows (by default the last ones of each
            # language episode only, as the code's aux_lang_loss_window); outside the average, as in the code.
            for_clip = self.clip_windows(batch, is_lang, b, t)
            terms["clip"] = self.vision_language(seq_feat[is_lang][for_clip], lang_goal[for_clip])
            logs["clip_loss"], logs["clip_windows"] = terms["clip"].item(), int(for_clip.sum())
            if self.base_skill_selector is not None:
                lang = is_lang.nonzero().squeeze(1)
                logits = self.base_skill_selector(emb[lang][:, starts], sentence[lang].to(emb.dtype))  # f_ω (B, S, 3)
                p_mu, p_scale = self.base_skill_locator()  # f_κ: (3, N_z) each, frozen
                skill_loss = base_skill_regularizer(
                    logits.softmax(-1), z_mu[lang], None if z_scale is None else z_scale[lang], z[lang], p_mu,
                    p_scale, skill_valid[lang],
                )  # fmt: skip
                cat_loss = categorical_regularizer(
                    logits, cfg.base_skill_prior, skill_valid[lang], code_scale=cfg.loss_weighting == "code"
                )
                terms["skill"], terms["cat"] = skill_loss / len(groups), cat_loss / len(groups)
                logs["skill_loss"], logs["cat_loss"] = skill_loss.item(), cat_loss.item()
        return terms, logs

    # --------------------------------------------------------------------------------------------- inference

    def observe(self, batch: dict[str, Tensor], rows: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Perceptual embeddings (n, E) and robot states (n, 15) of the current frame of the sub-envs ``rows``
        (all when None): only those frames are encoded."""
        frames = self.current_frames(batch)
        state = batch[STATE]
        frames[STATE] = state = state[:, -1] if state.ndim == 3 else state
        if rows is not None:
            frames = {key: x.index_select(0, rows) for key, x in frames.items()}
            state = frames[STATE]
        return self.encode_observations(frames), state

    def plan_input(self, logits: Tensor, goal: Tensor, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
        """A new plan from plan proposal's logits (n, categoricals·classes) (sampled, or its mode:
        ``plan_sampling``) and the latent goals (n, G): (f_λ's per-plan input for :meth:`next_skill`, the plan).

        The per-plan input is [goal; plan], or for the ReLU RNN the first layer's pre-activation from it
        (constant between replans, so it is computed once per plan instead of once per skill)."""
        cfg, selector = self.config, self.skill_embedding_selector
        proposal = plan_distribution(logits, cfg.plan_categoricals, cfg.plan_classes)
        plan = proposal.sample() if cfg.plan_sampling == "sample" else plan_mode(proposal, cfg.plan_classes)
        if not cfg.latent_plan:  # the ablation without a plan
            plan = torch.zeros_like(plan)
        goal_plan = torch.cat([goal, plan.flatten(1).to(dtype)], dim=-1)
        plan_input = selector.plan_constant(goal_plan) if selector.fast_step else goal_plan
        return plan_input, goal_plan[:, goal.shape[-1] :]

    def next_skill(self, emb: Tensor, state: Tensor, plan_input: Tensor, hidden) -> tuple[Tensor, object]:
        """The inference step: one step of f_λ (its hidden state carried over) and f_θ → the next skill,
        (n, N_h, 7) world-frame rel actions (float32, the gripper still continuous), relative to the current
        robot states (n, 15); and f_λ's new hidden state."""
        selector = self.skill_embedding_selector
        if selector.fast_step:  # goal and plan enter through a per-plan constant (same function, less work)
            z, hidden = selector.step(emb, plan_input, hidden)
        else:
            z, _, hidden = selector(torch.cat([emb, plan_input], dim=-1)[:, None], hidden)
            z = z[:, 0]
        skill = self.decode_skills(z).float()  # (n, N_h, 7) in the prior's frame, relative to the current pose
        # float32 actions even under autocast (--policy.use_amp): envs and robots take float32 arrays.
        return frame_to_world(skill, state[:, None], self.config.action_frame, self.euler_convention).float(), hidden


# --------------------------------------------------------------------------------------------------------
# The LeRobot policy.


class SPILPolicy(HULCEncoderPolicy):
    """SPIL (stage 2), trained with ``lerobot-train --policy.type=spil --policy.skill_prior_path=…`` and
    evaluated with ``lerobot-eval --policy.path=…``."""

    config_class = SPILConfig
    name = "spil"
    objective = staticmethod(spil_objective)

    def make_model(self, config: SPILConfig) -> tuple[SPILConfig, SPIL]:
        """The network with the frozen f_θ/f_κ of the stage-1 checkpoint (``skill_prior_path``), or, for a SPIL
        checkpoint, empty ones that its own weights fill; and a copy of the config recording the prior."""
        if self.building_from_checkpoint():
            prior_cfg = recorded_skill_prior(config)
            generator, locator = SkillGenerator(prior_cfg), BaseSkillLocator(prior_cfg)  # weights: checkpoint
        else:
            prior_cfg, generator, locator = load_skill_prior(config)
        config = copy.copy(config)
        config.skill_prior_config = skill_prior_config_to_dict(prior_cfg)
        config.skill_horizon, config.latent_dim = prior_cfg.skill_horizon, prior_cfg.latent_dim
        return config, SPIL(config, prior_cfg, generator, locator)

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config: SPILConfig | None = None, **kwargs) -> "SPILPolicy":
        """Load a SPIL checkpoint; it is self-contained (the stage-1 prior path is never read).

        A config given without the recorded stage-1 config (lerobot-train's resume passes the run's
        train_config.json) takes it from the checkpoint's own config.json."""
        if config is not None and config.skill_prior_config is None:
            stored = PreTrainedConfig.from_pretrained(pretrained_name_or_path, revision=kwargs.get("revision"))
            config = copy.copy(config)
            config.skill_prior_config = getattr(stored, "skill_prior_config", None)
        return super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)

    # --------------------------------------------------------------------------------------------- inference

    def _next_skills(self, batch: dict[str, Tensor], envs: np.ndarray | None) -> Tensor:
        """The next skill of the sub-envs ``envs`` (all when None), (n, N_h, 7) world-frame rel actions with the
        gripper ±1, in one network pass; advances their selector hidden state and replans those whose plan is
        due (none yet, or ``replan_every`` actions since the last plan)."""
        cfg, model, rollout = self.config, self.model, self._rollout
        idx = rollout.indices(envs)
        emb, state = model.observe(batch, None if envs is None else torch.from_numpy(envs).to(batch[STATE].device))
        age = rollout.steps_since("plan", idx)
        due = (age < 0) | (age >= cfg.replan_every)
        if due.any():
            replan = idx[due]
            sentences = model.sentence_embeddings(batch)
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
            plan_input, plan = model.plan_input(logits, goal, emb.dtype)
            rollout.put("plan_constant", plan_input, replan)
            rollout.put("plan", plan, replan)
            rollout.mark("plan", replan)  # replan_every counts actions handed out from here
            rollout.forget("hidden", replan)  # the selector starts afresh with each plan
        actions, hidden = model.next_skill(emb, state, rollout.get("plan_constant", idx), rollout.get("hidden", idx))
        rollout.put("hidden", hidden, idx, batch_dim=1)  # (layers, n, H), or an LSTM's (h, c)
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

        card = super().generate_model_card(
            dataset_repo_id, model_type, license, tags, cfg=cfg, dataset_meta=dataset_meta
        )
        card.text = card.text + "\n" + spil_card_section(self.config, dataset_repo_id, dataset_meta)
        return card
