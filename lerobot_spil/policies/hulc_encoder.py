"""HULC's encoder f_Φ, shared by the ``spil`` and ``hulc`` policies: perception, goals, latent plans and the
contrastive vision–language projection, built from a :class:`HULCEncoderConfig`.

Networks (HULC's names in brackets):

- perceptual encoder (``ConcatEncoders``): ``StaticImageEncoder`` + ``GripperImageEncoder`` (+ the optional
  ``StateEncoder``) in the image setting, ``StateObsEncoder`` over robot_obs + scene_obs in CALVIN's state
  setting (all in ``spil/encoders.py``);
- ``GoalEncoder`` for language goals (sentence embeddings) and visual goals (a play window's last frame);
- ``PlanRecognitionNetwork`` over the window and ``PlanProposalNetwork`` from the first frame and the goal, with
  the discrete plan distribution (32 categoricals × 32 classes) and the balanced plan KL;
- ``VisionLanguageProjection`` (``ProjVisLang``) for the contrastive loss.

:class:`HULCEncoder` owns them as direct attributes, and each policy's network derives from it, so the state-dict
keys (``static_encoder.*``, ``plan_recognition.*``…) are the same in both policies' checkpoints.
"""

import logging
import math
from collections.abc import Iterator
from contextlib import contextmanager

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.utils.constants import OBS_IMAGES
from torch import Tensor, nn
from torch.distributions import Independent, OneHotCategoricalStraightThrough

from lerobot_spil.datasets.schema import ACTION, ENV_STATE, NO_INSTRUCTION, STATE
from lerobot_spil.language import OBS_LANGUAGE_EMBEDDING
from lerobot_spil.policies.configuration_hulc_encoder import IMAGE_SETTING, HULCEncoderConfig
from lerobot_spil.policies.kl_balancing import balanced_kl
from lerobot_spil.policies.layers import make_mlp
from lerobot_spil.policies.spil.encoders import (
    FIRST_CONV_STRIDE,
    GripperImageEncoder,
    StateEncoder,
    StateObsEncoder,
    StaticImageEncoder,
    gather_frames,
)

logger = logging.getLogger(__name__)

# Dimensions of one frame of each perceptual input: images (C, H, W), states (D,).
_FRAME_NDIM = {STATE: 1, ENV_STATE: 1}


class GoalEncoder(nn.Module):
    """HULC's goal encoders: MLP in → 2048 → 2048 → latent goal, LayerNorm (language: sentence embedding in;
    visual: the perceptual embedding of the goal frame in)."""

    def __init__(self, in_features: int, hidden_dim: int, out_features: int):
        super().__init__()
        self.net = nn.Sequential(make_mlp(in_features, hidden_dim, 2, out_features), nn.LayerNorm(out_features))

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class PlanRecognitionNetwork(nn.Module):
    """HULC's plan recognition: transformer over the window's perceptual embeddings → plan logits.

    Returns (plan logits (B, categoricals·classes), sequence feature (B, plan_sequence_features)).
    """

    def __init__(self, config: HULCEncoderConfig):
        super().__init__()
        d = config.perceptual_dim
        self.position = nn.Parameter(torch.zeros(1, config.max_window_size, d))
        layer = nn.TransformerEncoderLayer(
            d, config.plan_transformer_heads, config.plan_transformer_feedforward,
            config.plan_transformer_dropout, batch_first=True,
        )  # fmt: skip
        self.transformer = nn.TransformerEncoder(layer, config.plan_transformer_layers, enable_nested_tensor=False)
        self.to_sequence = nn.Linear(d, config.plan_sequence_features)
        self.to_plan = nn.Linear(config.plan_sequence_features, config.plan_categoricals * config.plan_classes)

    def forward(self, emb: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
        x = self.transformer(emb + self.position[:, : emb.shape[1]], src_key_padding_mask=~valid)
        # Mean of to_sequence over the real frames, as to_sequence of their mean (the same: it is affine), so the
        # wide per-frame projection (T × plan_sequence_features per window) is never formed.
        weights = valid.to(x.dtype) / valid.sum(1, keepdim=True).clamp_min(1).to(x.dtype)
        seq_feat = self.to_sequence((weights.unsqueeze(1) @ x).squeeze(1))
        return self.to_plan(seq_feat), seq_feat


class PlanProposalNetwork(nn.Module):
    """HULC's plan proposal p(plan | first observation, goal): 4 × [Linear 2048 + ReLU] → plan logits."""

    def __init__(self, config: HULCEncoderConfig):
        super().__init__()
        in_dim = config.perceptual_dim + config.latent_goal_dim
        out_dim = config.plan_categoricals * config.plan_classes
        self.net = make_mlp(in_dim, config.plan_proposal_hidden_dim, config.plan_proposal_layers, out_dim)

    def forward(self, first_emb: Tensor, goal: Tensor) -> Tensor:
        return self.net(torch.cat([first_emb, goal], dim=-1))


class VisionLanguageProjection(nn.Module):
    """HULC's ProjVisLang: both sides projected to a shared space for the contrastive (CLIP) loss."""

    def __init__(self, config: HULCEncoderConfig):
        super().__init__()
        self.vision = make_mlp(config.plan_sequence_features, 128, 1, config.clip_projection_dim)
        self.language = make_mlp(config.latent_goal_dim, 128, 1, config.clip_projection_dim)
        self.logit_scale = nn.Parameter(torch.tensor(math.log(1 / 0.07)))

    def forward(self, seq_feat: Tensor, lang_goal: Tensor) -> Tensor:
        """Symmetric InfoNCE over the given language windows (matching pairs on the diagonal); 0 for none, with
        every parameter still in the graph (DDP)."""
        if len(seq_feat) == 0:
            return 0.0 * sum(p.sum() for p in self.parameters())
        v = F.normalize(self.vision(seq_feat), dim=-1)
        t = F.normalize(self.language(lang_goal), dim=-1)
        logits = self.logit_scale.exp() * v @ t.T
        labels = torch.arange(len(v), device=v.device)
        return (F.cross_entropy(logits, labels) + F.cross_entropy(logits.T, labels)) / 2


PLAN_SOURCES = ("recognition", "proposal", "zero")  # which plan the decoder gets in latent_plans


def plan_distribution(logits: Tensor, categoricals: int, classes: int) -> Independent:
    """HULC's discrete plan: ``categoricals`` independent one-hot categoricals (straight-through samples)."""
    # float32 even under autocast: bf16 probabilities fail the distribution's simplex check.
    return Independent(OneHotCategoricalStraightThrough(logits=logits.float().view(-1, categoricals, classes)), 1)


def plan_mode(plan: Independent, classes: int) -> Tensor:
    """The most likely discrete plan, one-hot (B, categoricals, classes)."""
    logits = plan.base_dist.logits
    return F.one_hot(logits.argmax(-1), classes).to(logits.dtype)


def masked_mean(x: Tensor, mask: Tensor) -> Tensor:
    """Mean of x over the True entries of mask (mask broadcast over x's trailing dims)."""
    while mask.ndim < x.ndim:
        mask = mask.unsqueeze(-1)
    mask = mask.to(x.dtype).expand_as(x)
    return (x * mask).sum() / mask.sum().clamp_min(1.0)


class HULCEncoder(nn.Module):
    """HULC's f_Φ: the perceptual encoder of the configured observation setting, the language and visual goal
    encoders, plan recognition and proposal, and the vision–language projection.

    A base class: ``SPIL`` and ``HULC`` derive from it and add their action generation. Besides the networks it
    holds what both policies' losses do alike: the window masks, the goals and plans of a batch of windows, the
    contrastive windows, and the training random stream."""

    def __init__(self, config: HULCEncoderConfig):
        super().__init__()
        self.config = config
        self.static_encoder = self.gripper_encoder = self.state_encoder = self.state_obs_encoder = None
        if config.observation_setting == IMAGE_SETTING:
            gripper_shape = tuple(config.image_features[config.gripper_image_key].shape)
            self.static_encoder = StaticImageEncoder(config.visual_features)
            self.gripper_encoder = GripperImageEncoder(config.visual_features, gripper_shape)
            self.state_encoder = StateEncoder(config.state_features) if config.state_features else None
        else:
            self.state_obs_encoder = StateObsEncoder(
                config.state_obs_features, config.state_obs_hidden_dim, config.state_obs_layers
            )
        perceptual = config.perceptual_dim
        self.language_goal_encoder = GoalEncoder(
            config.language_embedding_dim, config.goal_hidden_dim, config.latent_goal_dim
        )
        self.visual_goal_encoder = GoalEncoder(perceptual, config.goal_hidden_dim, config.latent_goal_dim)
        self.plan_recognition = PlanRecognitionNetwork(config)
        self.plan_proposal = PlanProposalNetwork(config)
        self.vision_language = VisionLanguageProjection(config)
        # Training randomness (truncation, shifts, plan samples, dropout) is drawn from a stream seeded by
        # (rng_seed, training_forwards), both saved in the weights: a resumed run continues it exactly, however
        # the trainer's own RNG was consumed in between (e.g. by a new DataLoader iterator).
        self.register_buffer("rng_seed", torch.tensor(torch.initial_seed() % (2**31), dtype=torch.int64))
        self.register_buffer("training_forwards", torch.zeros((), dtype=torch.int64))

    def set_dataset_stats(self, dataset_stats: dict | None, warn: bool = True) -> None:
        """Normalise the state inputs with lerobot-train's dataset statistics (``mean``/``std`` per key); the
        buffers are saved with the weights, so a checkpoint brings its own and needs none."""
        stats = dataset_stats or {}
        for encoder, needed in ((self.state_encoder, (STATE,)), (self.state_obs_encoder, (STATE, ENV_STATE))):
            if encoder is None:
                continue
            missing = [k for k in needed if stats.get(k) is None]
            if missing:
                if warn:
                    logger.warning(
                        "%s: no dataset_stats for %s; the state is not normalised", self.config.type, missing
                    )
                continue
            mean = torch.cat([torch.as_tensor(stats[k]["mean"], dtype=torch.float32).flatten() for k in needed])
            std = torch.cat([torch.as_tensor(stats[k]["std"], dtype=torch.float32).flatten() for k in needed])
            encoder.set_stats(mean, std)

    def window_shape(self, batch: dict[str, Tensor]) -> tuple[int, int]:
        """(B, T) of a training batch, whose perceptual inputs must be (B, T, …) windows."""
        shapes = {}
        for key in self.config.perception_keys:
            if key not in batch:
                raise ValueError(self.missing_input_message(key, sorted(batch)))
            frame_ndim = _FRAME_NDIM.get(key, 3)
            if batch[key].ndim != frame_ndim + 2:
                raise ValueError(
                    f"{key!r} has shape {tuple(batch[key].shape)}; training expects windows (B, T, …) of "
                    f"{frame_ndim}-d frames from the policy's observation_delta_indices"
                )
            shapes[key] = tuple(batch[key].shape[:2])
        if len(set(shapes.values())) > 1:
            raise ValueError(f"the perceptual inputs disagree on (B, T): {shapes}")
        return next(iter(shapes.values()))

    def missing_input_message(self, key: str, present: list[str]) -> str:
        """What an input without ``key`` lacks, which observation setting needs it and how to give it."""
        return f"{self._setting_description()}; the input has no {key!r} (it has {present}): {self._setting_remedy()}"

    def _setting_description(self) -> str:
        cfg = self.config
        if cfg.observation_setting == IMAGE_SETTING:
            state = f" and {STATE!r}" if cfg.state_features else ""
            return (
                f"this {cfg.type} policy acts in the image setting (cameras {cfg.static_image_key!r} and "
                f"{cfg.gripper_image_key!r}{state})"
            )
        return (
            f"this {cfg.type} policy acts in CALVIN's state setting ({STATE!r} = robot_obs and {ENV_STATE!r} = "
            "scene_obs, no camera)"
        )

    def _setting_remedy(self) -> str:
        if self.config.observation_setting == IMAGE_SETTING:
            return "give it camera observations (lerobot-eval on CALVIN: --env.obs_type=pixels_agent_pos, the default)"
        return "give it state observations (lerobot-eval on CALVIN: --env.obs_type=state)"

    def current_frames(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """The perceptual inputs of the current step, (B, …): the last frame of (B, T, …) windows.

        An observation of the other setting is refused here, at the first step of a rollout: one without an input
        the policy reads, or camera images for a policy of the state setting (it would ignore them, and its
        evaluation would then not be the state setting's)."""
        cfg = self.config
        if cfg.observation_setting != IMAGE_SETTING:
            cameras = sorted(k for k in batch if k.startswith(f"{OBS_IMAGES}."))
            if cameras:
                raise ValueError(
                    f"{self._setting_description()}; the observation carries camera images {cameras}: "
                    f"{self._setting_remedy()}"
                )
        frames = {}
        for key in cfg.perception_keys:
            if key not in batch:
                raise ValueError(self.missing_input_message(key, sorted(batch)))
            x = batch[key]
            frames[key] = x[:, -1] if x.ndim == _FRAME_NDIM.get(key, 3) + 2 else x
        return frames

    def encode_observations(
        self, frames: dict[str, Tensor], index: Tensor | None = None, augment: bool = False
    ) -> Tensor:
        """Perceptual embeddings (N, perceptual_dim) of the frames ``index`` of per-frame inputs (M, …) (all frames
        when ``index`` is None): images (M, C, H, W) in [0, 1], raw robot_obs (M, 15) and scene_obs (M, 24). With
        ``augment`` each image is randomly shifted (training)."""
        cfg = self.config
        if self.state_obs_encoder is not None:
            robot_obs, scene_obs = frames[STATE], frames[ENV_STATE]
            if index is not None:
                robot_obs, scene_obs = robot_obs[index], scene_obs[index]
            return self.state_obs_encoder(robot_obs, scene_obs)
        static, gripper = frames[cfg.static_image_key], frames[cfg.gripper_image_key]
        device_type = static.device.type
        # Under autocast (--policy.use_amp) the frames are written in its dtype directly (one pass less).
        dtype = torch.get_autocast_dtype(device_type) if torch.is_autocast_enabled(device_type) else None
        static = gather_frames(static, index, cfg.static_shift_pad if augment else 0, dtype, FIRST_CONV_STRIDE)
        gripper = gather_frames(gripper, index, cfg.gripper_shift_pad if augment else 0, dtype, FIRST_CONV_STRIDE)
        parts = [self.static_encoder(static), self.gripper_encoder(gripper)]
        if self.state_encoder is not None:
            state = frames[STATE]
            parts.append(self.state_encoder((state if index is None else state[index]).to(parts[0].dtype)))
        return torch.cat(parts, dim=-1)

    def encode_windows(self, batch: dict[str, Tensor], valid: Tensor, augment: bool = False) -> Tensor:
        """(B, T, perceptual_dim) embeddings of a batch of windows. Only the real frames (``valid``) are encoded
        (padding and truncated tails never are); the others are zeros."""
        b, t = valid.shape
        flat = valid.flatten().nonzero().squeeze(1)
        frames = {key: batch[key].flatten(0, 1) for key in self.config.perception_keys}
        emb_real = self.encode_observations(frames, flat, augment=augment)
        return emb_real.new_zeros(b * t, emb_real.shape[-1]).index_copy(0, flat, emb_real).view(b, t, -1)

    # ------------------------------------------------------------------------------------ training batches

    @contextmanager
    def training_rng(self) -> Iterator[None]:
        """Run one training forward on its own random stream, seeded by (rng_seed, training_forwards, rank)."""
        rank = torch.distributed.get_rank() if torch.distributed.is_initialized() else 0
        seed = (int(self.rng_seed) * 1_000_003 + int(self.training_forwards) * 7_919 + rank) % (2**63)
        self.training_forwards += 1
        device = self.rng_seed.device
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
            torch.manual_seed(seed)
            yield

    def window_mask(self, batch: dict[str, Tensor], batch_size: int, window: int, device) -> Tensor:
        """(B, T) real frames of each window, a prefix: inside the episode and, in training, inside a random
        length drawn as the original's datasets draw it, L ~ U{min_window_size … frames left in the episode}
        (at most the window)."""
        valid = torch.ones(batch_size, window, dtype=torch.bool, device=device)
        for key in (f"{ACTION}_is_pad", f"{STATE}_is_pad"):
            if key in batch:
                valid &= ~batch[key].bool()
        if self.training and self.config.min_window_size < window:
            available = valid.sum(1)
            low = available.clamp(max=self.config.min_window_size)
            lengths = low + (torch.rand(batch_size, device=device) * (available - low + 1)).long()
            valid &= torch.arange(window, device=device) < lengths[:, None]
        valid[:, 0] = True  # a window has at least its first frame
        return valid

    def pad_windows(self, emb: Tensor, state: Tensor, valid: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The padding of windows shorter than T (truncated, or cut by the episode end): (embeddings, robot_obs,
        frames that take part (B, T)).

        "repeat", as the original datasets pad: the last real observation repeated (its embedding: the original
        repeats the already augmented frame), and the padded frames take part like real ones (the targets get the
        original's zero-motion, gripper-held padding, ``pad_after``). "mask": padded frames take no part."""
        if self.config.window_padding != "repeat":
            return emb, state, valid
        t = valid.shape[1]
        source = torch.minimum(torch.arange(t, device=valid.device), (valid.sum(1) - 1)[:, None])  # (B, T)
        emb = emb.gather(1, source[..., None].expand(-1, -1, emb.shape[-1]))
        state = state.gather(1, source[..., None].expand(-1, -1, state.shape[-1]))
        return emb, state, torch.ones_like(valid)

    def tasks_of(self, batch: dict, batch_size: int) -> list[str]:
        """The instruction of each window or observation (``NO_INSTRUCTION`` for play)."""
        tasks = batch.get("task")
        if tasks is None:
            raise ValueError(
                f"{self.config.type} needs batch['task'] (the instruction, or {NO_INSTRUCTION!r} for play); the batch "
                f"has keys {sorted(batch)}"
            )
        tasks = [tasks] * batch_size if isinstance(tasks, str) else list(tasks)
        if len(tasks) != batch_size:
            raise ValueError(f"batch['task'] has {len(tasks)} entries for a batch of {batch_size}")
        return tasks

    def sentence_embeddings(self, batch: dict) -> Tensor:
        """The instructions' sentence embeddings, written by the preprocessor's language step."""
        if OBS_LANGUAGE_EMBEDDING not in batch:
            raise ValueError(
                f"batch has no {OBS_LANGUAGE_EMBEDDING!r}: run the {self.config.type} preprocessor (its "
                "'spil_language_embedding' step embeds batch['task']), e.g. via lerobot's make_pre_post_processors"
            )
        return batch[OBS_LANGUAGE_EMBEDDING]

    def latent_goals(
        self, emb: Tensor, valid: Tensor, is_lang: Tensor, sentence: Tensor | None
    ) -> tuple[Tensor, Tensor | None]:
        """(goal (B, latent_goal_dim), language goals of the language windows or None): the instruction for
        language windows, the window's last real frame (``valid`` is a prefix) for play windows."""
        last = valid.sum(1) - 1
        goal = emb.new_zeros(len(emb), self.config.latent_goal_dim)
        lang_goal = None
        if sentence is not None and bool(is_lang.any()):
            lang_goal = self.language_goal_encoder(sentence[is_lang].to(emb.dtype))
            goal = goal.index_put((is_lang.nonzero().squeeze(1),), lang_goal)
        if bool((~is_lang).any()):
            play = (~is_lang).nonzero().squeeze(1)
            goal = goal.index_put((play,), self.visual_goal_encoder(emb[play, last[play]]))
        return goal, lang_goal

    def latent_plans(
        self, emb: Tensor, frames: Tensor, goal: Tensor, plan_source: str = "recognition"
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(plan (B, categoricals·classes), plan recognition logits, plan proposal logits, plan recognition's
        sequence feature (B, F)).

        The plan comes from plan recognition over the window's ``frames``: sampled straight-through in training,
        its mode in evaluation (so evaluation losses are deterministic); :meth:`plan_kl` pulls plan proposal
        (first frame + goal) towards it. ``plan_source`` (diagnostics, e.g. ``examples/plan_gap_diagnostic.py``)
        can give the decoder another plan instead: "proposal", the plan inference would act on
        (:meth:`propose_plan` from the first frame and the goal), or "zero"."""
        cfg = self.config
        if plan_source not in PLAN_SOURCES:
            raise ValueError(f"plan_source must be one of {PLAN_SOURCES}, got {plan_source!r}")
        rec_logits, seq_feat = self.plan_recognition(emb, frames)
        prop_logits = self.plan_proposal(emb[:, 0], goal)
        recognition = plan_distribution(rec_logits, cfg.plan_categoricals, cfg.plan_classes)
        plan = recognition.rsample() if self.training else plan_mode(recognition, cfg.plan_classes)
        if plan_source == "proposal":
            proposal = plan_distribution(prop_logits, cfg.plan_categoricals, cfg.plan_classes)
            plan = proposal.sample() if cfg.plan_sampling == "sample" else plan_mode(proposal, cfg.plan_classes)
        if not cfg.latent_plan or plan_source == "zero":  # the ablation without a plan
            plan = torch.zeros_like(plan)
        return plan.flatten(1), rec_logits, prop_logits, seq_feat

    def plan_kl(self, rec_logits: Tensor, prop_logits: Tensor, rows=slice(None)) -> Tensor:
        """HULC's balanced plan KL between recognition and proposal, mean over the windows ``rows``."""
        cfg = self.config
        kl = balanced_kl(
            plan_distribution(rec_logits[rows], cfg.plan_categoricals, cfg.plan_classes),
            plan_distribution(prop_logits[rows], cfg.plan_categoricals, cfg.plan_classes),
            cfg.kl_balancing_mix,
        ).mean()
        # Without a plan (``latent_plan`` off) the KL weighs 0 but stays in the graph (DDP sees every parameter).
        return kl if cfg.latent_plan else 0.0 * kl

    def loss_groups(self, is_lang: Tensor) -> dict[str, Tensor | slice]:
        """The groups of windows whose losses are averaged (``loss_weighting``): "code": the play and the language
        windows (those present), "pooled": all windows as one group."""
        if self.config.loss_weighting != "code":
            return {"all": slice(None)}
        groups = {"play": (~is_lang).nonzero().squeeze(1), "lang": is_lang.nonzero().squeeze(1)}
        return {name: rows for name, rows in groups.items() if len(rows)}

    def propose_plan(self, emb: Tensor, goal: Tensor) -> Tensor:
        """Inference: a plan (B, categoricals·classes) from plan proposal, sampled or its mode (``plan_sampling``)."""
        cfg = self.config
        proposal = plan_distribution(self.plan_proposal(emb, goal), cfg.plan_categoricals, cfg.plan_classes)
        plan = proposal.sample() if cfg.plan_sampling == "sample" else plan_mode(proposal, cfg.plan_classes)
        if not cfg.latent_plan:
            plan = torch.zeros_like(plan)
        return plan.flatten(1).to(emb.dtype)

    def clip_windows(self, batch: dict, is_lang: Tensor, batch_size: int, window: int) -> Tensor:
        """Which language windows (a mask over them) join the contrastive loss: with ``clip_last_windows`` = N,
        those starting among the last N starts of their episode, i.e. holding ≤ min_window_size + N − 1 real
        frames (the rest of the window is padding past the episode end)."""
        n = self.config.clip_last_windows
        if n == 0:
            return torch.ones(int(is_lang.sum()), dtype=torch.bool, device=is_lang.device)
        pad = batch.get(f"{ACTION}_is_pad")
        real = torch.full((batch_size,), window, device=is_lang.device) if pad is None else (~pad.bool()).sum(1)
        return (real <= self.config.min_window_size + n - 1)[is_lang]

    def language_only_modules(self) -> list[nn.Module]:
        """Modules that only language windows train."""
        return [self.language_goal_encoder, self.vision_language]

    def unused_parameters(self, has_language: bool, all_language: bool) -> Tensor | float:
        """0 · (sum of the parameters this batch did not use), to add to the loss: DDP's reducer then sees every
        parameter on every rank (batches without language windows, or without play windows)."""
        unused = list(self.language_only_modules()) if not has_language else []
        if all_language:
            unused.append(self.visual_goal_encoder)
        return 0.0 * sum(p.sum() for m in unused for p in m.parameters()) if unused else 0.0
