"""HULC (Mees, Hermann, Burgard 2022; lukashermann/hulc) as a LeRobot policy: the baseline of SPIL's Table I.

Networks (HULC's names in brackets):

- f_Φ, shared with ``spil`` (``lerobot_spil.policies.hulc_encoder``): the perceptual encoder (the two CNNs, or
  the state setting's MLP over robot_obs + scene_obs), the language and visual goal encoders, plan recognition
  and plan proposal with the discrete plan (``Distribution``, discrete), the vision–language projection
  (``ProjVisLang``);
- ``ActionDecoder`` (``LogisticDecoderRNN``): a recurrent net over [plan; perceptual embedding; latent goal] at
  every step, giving a discretised logistic mixture over the 6 pose dims of the action and two gripper logits.

Loss (``Hulc.training_step``): L = mean over the play and language windows' groups of (NLL_logistic +
α_gripper·CE_gripper + β·KL_plan), + β_clip·L_clip, the actions in the gripper frame of each step
(``gripper_control``), short windows padded as the original pads them (``window_padding``).
Inference (``Hulc.step``): a plan from plan proposal every ``replan_every`` steps (the decoder's hidden state
cleared), one sampled action per step.

``HULC`` (the network) computes: ``compute_loss`` gives the loss terms that :func:`hulc_objective` weighs,
``next_action`` is the inference step. ``HULCPolicy`` is the LeRobot wrapper: ``select_action`` gives one
world-frame action per step, with the plan, goal and decoder state kept per sub-env of a lerobot-eval batch
(``RolloutState``).
"""

import logging
import math

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot_spil.action_frames import frame_to_world, world_to_frame
from lerobot_spil.datasets.schema import ACTION, NO_INSTRUCTION, STATE
from lerobot_spil.policies.configuration_hulc_encoder import IMAGE_SETTING
from lerobot_spil.policies.hulc_encoder import HULCEncoder, masked_mean
from lerobot_spil.policies.layers import make_rnn
from lerobot_spil.policies.pretrained_hulc_encoder import HULCEncoderPolicy
from lerobot_spil.policies.skill_prior.windows import pad_after

from .configuration_hulc import HULCConfig

logger = logging.getLogger(__name__)

POSE_DIMS = 6  # translation 3 + rotation 3: the logistic mixture's dims; the 7th (gripper) is a class
ACTION_LOW, ACTION_HIGH = -1.0, 1.0  # CALVIN rel_actions lie in [-1, 1] (HULC's act_min_bound / act_max_bound)
# Uniform draws stay inside (ε, 1 − ε), as the original sampler, so no logit is infinite.
_UNIFORM_EPS = 1e-5


def logistic_mixture_log_prob(
    x: Tensor, logit_probs: Tensor, log_scales: Tensor, means: Tensor, bins: int,
    low: float = ACTION_LOW, high: float = ACTION_HIGH,
) -> Tensor:  # fmt: skip
    """log p(x) (…, D) of values x (…, D) under a discretised mixture of logistics per dim, with mixture weights
    (logits), log scales and means (…, D, K) (HULC's ``_logistic_loss``, from PixelCNN++).

    [low, high] is cut into ``bins`` bins of width 2·h, h = (high − low) / 2 / (bins − 1): a value's probability
    is the mass of its bin, CDF(x + h) − CDF(x − h); the lowest and highest bins also hold all mass beyond the
    bounds; where a bin's mass underflows, the density at its centre times the bin width stands in for it."""
    x = x.unsqueeze(-1)
    centered = x - means
    inv_scale = torch.exp(-log_scales)
    half_bin = (high - low) / 2 / (bins - 1)
    plus_in = inv_scale * (centered + half_bin)
    min_in = inv_scale * (centered - half_bin)
    cdf_delta = torch.sigmoid(plus_in) - torch.sigmoid(min_in)
    log_cdf_plus = plus_in - F.softplus(plus_in)  # log CDF(x + h): the lowest bin
    log_one_minus_cdf_min = -F.softplus(min_in)  # log (1 − CDF(x − h)): the highest bin
    mid_in = inv_scale * centered
    log_pdf_mid = mid_in - log_scales - 2.0 * F.softplus(mid_in)
    log_bin = torch.where(
        cdf_delta > 1e-5, torch.log(cdf_delta.clamp_min(1e-12)), log_pdf_mid - math.log((bins - 1) / 2)
    )
    log_probs = torch.where(x < low + 1e-3, log_cdf_plus, torch.where(x > high - 1e-3, log_one_minus_cdf_min, log_bin))
    return torch.logsumexp(log_probs + F.log_softmax(logit_probs, dim=-1), dim=-1)


def sample_logistic_mixture(
    logit_probs: Tensor, log_scales: Tensor, means: Tensor, low: float = ACTION_LOW, high: float = ACTION_HIGH
) -> Tensor:
    """One sample (…, D) per dim of a mixture of logistics (…, D, K) (HULC's ``_sample``): the component by the
    Gumbel-max trick, the value by inverting the logistic CDF; clamped to [low, high], where the discretised
    distribution's edge bins hold all the mass beyond the bounds."""
    u = torch.empty_like(means).uniform_(_UNIFORM_EPS, 1 - _UNIFORM_EPS)
    component = (logit_probs - torch.log(-torch.log(u))).argmax(-1, keepdim=True)
    mean = means.gather(-1, component).squeeze(-1)
    scale = log_scales.gather(-1, component).squeeze(-1).exp()
    v = torch.empty_like(mean).uniform_(_UNIFORM_EPS, 1 - _UNIFORM_EPS)
    return (mean + scale * (torch.log(v) - torch.log1p(-v))).clamp(low, high)


class ActionDecoder(nn.Module):
    """HULC's ``LogisticDecoderRNN``: a recurrent net over [plan; perceptual embedding; latent goal] at every step
    → per pose dim a mixture of ``n_mixtures`` logistics (weights, means, log scales), and two gripper logits
    (close, open)."""

    def __init__(self, config: HULCConfig, perceptual_features: int):
        super().__init__()
        plan_features = config.plan_categoricals * config.plan_classes
        in_features = plan_features + perceptual_features + config.latent_goal_dim
        self.n_mixtures, self.log_scale_min = config.n_mixtures, config.log_scale_min
        self.rnn = make_rnn(config.decoder_rnn_type, in_features, config.decoder_hidden_dim, config.decoder_layers)
        out = POSE_DIMS * config.n_mixtures
        self.prob_fc = nn.Linear(config.decoder_hidden_dim, out)
        self.mean_fc = nn.Linear(config.decoder_hidden_dim, out)
        self.log_scale_fc = nn.Linear(config.decoder_hidden_dim, out)
        self.gripper_fc = nn.Linear(config.decoder_hidden_dim, 2)

    def forward(
        self, plan: Tensor, emb: Tensor, goal: Tensor, hidden=None
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, object]:
        """plan (B, P), emb (B, T, E), goal (B, G), hidden state or None (zeros) → mixture logits, log scales
        (clamped at log_scale_min), means (B, T, 6, K), gripper logits (B, T, 2), the new hidden state."""
        b, t = emb.shape[:2]
        x = torch.cat([plan[:, None].expand(-1, t, -1), emb, goal[:, None].expand(-1, t, -1)], dim=-1)
        x, hidden = self.rnn(x, hidden)
        shape = (b, t, POSE_DIMS, self.n_mixtures)
        log_scales = self.log_scale_fc(x).clamp_min(self.log_scale_min).view(shape)
        return self.prob_fc(x).view(shape), log_scales, self.mean_fc(x).view(shape), self.gripper_fc(x), hidden


class HULC(HULCEncoder):
    """HULC's networks: f_Φ (the base class) and the per-step action decoder."""

    def __init__(self, config: HULCConfig):
        super().__init__(config)
        if config.observation_setting == IMAGE_SETTING and config.decoder_perception == "gripper":
            self.decoder_perception = slice(config.visual_features, 2 * config.visual_features)
        else:
            self.decoder_perception = slice(0, config.perceptual_dim)
        width = self.decoder_perception.stop - self.decoder_perception.start
        self.action_decoder = ActionDecoder(config, width)

    def compute_loss(
        self, batch: dict[str, Tensor], plan_source: str = "recognition"
    ) -> tuple[dict[str, Tensor], dict[str, float]]:
        """The terms of HULC's loss on a batch of windows (play and language), each weighed over the windows as
        ``loss_weighting`` says, for :func:`hulc_objective`: ``nll`` (pose NLL of the logistic mixture, summed
        over the 6 dims), ``gripper_ce``, ``plan_kl``, ``clip``; and the logs (plain floats, over all windows).
        The batch is not modified.
        ``plan_source`` picks the plan the decoder gets (:meth:`latent_plans`; diagnostics only)."""
        cfg = self.config
        b, t = self.window_shape(batch)
        device = batch[ACTION].device
        valid = self.window_mask(batch, b, t, device)
        is_lang = torch.tensor([task != NO_INSTRUCTION for task in self.tasks_of(batch, b)], device=device)
        emb = self.encode_windows(batch, valid, augment=self.training)
        # Padding of windows shorter than T (``window_padding``: "repeat" as the original datasets, or "mask").
        emb, state, frames = self.pad_windows(emb, batch[STATE], valid)
        sentence = self.sentence_embeddings(batch) if bool(is_lang.any()) else None
        goal, lang_goal = self.latent_goals(emb, valid, is_lang, sentence)
        plan, rec_logits, prop_logits, seq_feat = self.latent_plans(emb, frames, goal, plan_source)
        logit_probs, log_scales, means, gripper_logits, _ = self.action_decoder(
            plan.to(emb.dtype), emb[..., self.decoder_perception], goal
        )
        # Targets in the gripper frame of each step (HULC's gripper_control); the gripper stays ±1. "repeat"
        # padding: no motion, the gripper held, as the original pads relative actions.
        target = world_to_frame(batch[ACTION], state, cfg.action_frame, cfg.euler_convention).float()
        if cfg.window_padding == "repeat":
            target = pad_after(target, valid.sum(1))
        log_p = logistic_mixture_log_prob(
            target[..., :POSE_DIMS], logit_probs.float(), log_scales.float(), means.float(), cfg.action_bins
        )
        pose_nll = -log_p.sum(-1)  # (B, T): summed over the 6 pose dims
        gripper_ce = F.cross_entropy(
            gripper_logits.float().flatten(0, 1), (target[..., 6] > 0).long().flatten(), reduction="none"
        ).view(b, t)  # classes 0 = close (−1), 1 = open (+1)

        def action_loss_and_kl(rows) -> tuple[Tensor, Tensor, Tensor]:
            nll, ce = masked_mean(pose_nll[rows], frames[rows]), masked_mean(gripper_ce[rows], frames[rows])
            return nll, ce, self.plan_kl(rec_logits, prop_logits, rows)

        # Each term weighed over the windows as HULC's training step weighs it (``loss_weighting``).
        groups = [action_loss_and_kl(rows) for rows in self.loss_groups(is_lang).values()]
        clip_loss, clip_windows = rec_logits.new_zeros((), dtype=torch.float32), 0
        if lang_goal is not None:
            for_clip = self.clip_windows(batch, is_lang, b, t)
            clip_loss, clip_windows = (
                self.vision_language(seq_feat[is_lang][for_clip], lang_goal[for_clip]),
                int(for_clip.sum()),
            )
        terms = {
            # + 0 · the parameters this batch did not use: DDP then sees every parameter on every rank.
            "nll": sum(g[0] for g in groups) / len(groups)
            + self.unused_parameters(lang_goal is not None, bool(is_lang.all())),
            "gripper_ce": sum(g[1] for g in groups) / len(groups),
            "plan_kl": sum(g[2] for g in groups) / len(groups),
            "clip": clip_loss,
        }
        nll, ce, kl = action_loss_and_kl(slice(None))
        logs = {
            "action_loss": (nll + cfg.gripper_alpha * ce).item(), "pose_nll": nll.item(), "gripper_loss": ce.item(),
            "plan_kl": kl.item(), "lang_share": int(is_lang.sum()) / b, "clip_windows": clip_windows,
        }  # fmt: skip
        if lang_goal is not None:
            logs["clip_loss"] = clip_loss.item()
        return terms, logs

    def next_action(self, emb: Tensor, state: Tensor, plan: Tensor, goal: Tensor, hidden) -> tuple[Tensor, object]:
        """The inference step: one sampled action per sub-env (B, 1, 7) in the world frame, float32 (pose clamped
        to [-1, 1] as CALVIN's controller clips it, gripper ±1), from the current embeddings (B, E), robot states
        (B, 15), plans and goals; and the decoder's new hidden state."""
        cfg = self.config
        action, hidden = self.decode_action(emb, plan, goal, hidden)
        # float32 actions even under autocast (--policy.use_amp).
        world = frame_to_world(action[:, None], state[:, None], cfg.action_frame, cfg.euler_convention).float()
        return torch.cat([world[..., :6].clamp(ACTION_LOW, ACTION_HIGH), action[:, None, 6:].float()], dim=-1), hidden

    def decode_action(self, emb: Tensor, plan: Tensor, goal: Tensor, hidden) -> tuple[Tensor, object]:
        """One step of the decoder for the current embeddings (B, E): a sampled action (B, 7) in the action frame
        (pose in [-1, 1], gripper ±1) and the new hidden state."""
        logit_probs, log_scales, means, gripper_logits, hidden = self.action_decoder(
            plan, emb[:, None, self.decoder_perception], goal, hidden
        )
        pose = sample_logistic_mixture(logit_probs[:, 0].float(), log_scales[:, 0].float(), means[:, 0].float())
        gripper = torch.where(gripper_logits[:, 0].argmax(-1) == 1, 1.0, -1.0).to(pose.dtype)
        return torch.cat([pose, gripper[:, None]], dim=-1), hidden


def hulc_objective(terms: dict[str, Tensor], config: HULCConfig) -> Tensor:
    """HULC's loss from :meth:`HULC.compute_loss`'s terms (``Hulc.training_step``)."""
    # L = NLL_logistic + α_gripper·CE_gripper + β·KL_plan + β_clip·L_clip
    return (
        terms["nll"]
        + config.gripper_alpha * terms["gripper_ce"]
        + config.plan_kl_beta * terms["plan_kl"]
        + config.clip_beta * terms["clip"]
    )


class HULCPolicy(HULCEncoderPolicy):
    """HULC, trained with ``lerobot-train --policy.type=hulc`` and evaluated with ``lerobot-eval --policy.path=…``."""

    config_class = HULCConfig
    name = "hulc"
    objective = staticmethod(hulc_objective)

    def make_model(self, config: HULCConfig) -> tuple[HULCConfig, HULC]:
        return config, HULC(config)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The next action of every sub-env, (B, 1, 7) world-frame rel actions (pose in [-1, 1], gripper ±1).

        Stateful like the original rollout: a sub-env gets a new plan (and a cleared decoder state) when its
        instruction changes and every ``replan_every`` steps after that; the others keep theirs."""
        cfg, model, rollout = self.config, self.model, self._rollout
        frames = model.current_frames(batch)
        emb = model.encode_observations(frames)
        tasks = model.tasks_of(batch, len(emb))
        if NO_INSTRUCTION in tasks:
            raise ValueError(
                f"hulc acts on language instructions; got task {NO_INSTRUCTION!r} (play, no instruction) at inference"
            )
        rollout.begin_step(tasks)  # forgets the state of sub-envs whose instruction changed
        age = rollout.steps_since("plan")
        replan = np.flatnonzero((age < 0) | (age >= cfg.replan_every))
        if len(replan):
            rows = torch.from_numpy(replan).to(emb.device)
            goal = model.language_goal_encoder(model.sentence_embeddings(batch).index_select(0, rows).to(emb.dtype))
            rollout.put("goal", goal, replan)
            rollout.put("plan", model.propose_plan(emb.index_select(0, rows), goal), replan)
            rollout.mark("plan", replan)
            rollout.forget("hidden", replan)  # the decoder starts afresh with each plan (zeros)
        state = batch[STATE][:, -1] if batch[STATE].ndim == 3 else batch[STATE]
        actions, hidden = model.next_action(emb, state, rollout.get("plan"), rollout.get("goal"), rollout.get("hidden"))
        rollout.put("hidden", hidden, batch_dim=1)  # (layers, B, H), or an LSTM's (h, c)
        rollout.check_finite(actions, "actions", None, self.name, lambda: {**frames, STATE: state})
        rollout.end_step()
        return actions

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """One world-frame rel action per sub-env, (B, 7)."""
        return self.predict_action_chunk(batch)[:, 0]

    def generate_model_card(self, dataset_repo_id, model_type, license, tags, cfg=None, dataset_meta=None):
        """LeRobot's card plus the training data, HULC's settings and the CALVIN evaluation row."""
        from lerobot_spil.policies.spil.hub import hulc_card_section

        card = super().generate_model_card(
            dataset_repo_id, model_type, license, tags, cfg=cfg, dataset_meta=dataset_meta
        )
        card.text = card.text + "\n" + hulc_card_section(self.config, dataset_repo_id, dataset_meta)
        return card
