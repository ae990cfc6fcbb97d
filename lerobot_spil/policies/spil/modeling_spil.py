"""SPIL stage 2: imitation learning with base skill priors (paper section "Imitation Learning with Base Skill
Priors", eq. 4, Algorithm 2, Figure 4) as a LeRobot policy.

Networks (paper names; Figure 4):

- encoder f_Φ (HULC): ``StaticImageEncoder`` + ``GripperImageEncoder`` (+ the optional ``StateEncoder``; all in
  ``encoders.py``) give the perceptual embedding,
  ``GoalEncoder`` for language goals (sentence embeddings) and visual goals (a play window's last frame),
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
import math
import re
from collections import deque
from pathlib import Path

import draccus
import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.configs import PreTrainedConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION
from safetensors import safe_open
from safetensors.torch import load_file
from torch import Tensor, nn
from torch.distributions import Independent, Normal, OneHotCategoricalStraightThrough, kl_divergence

from lerobot_spil.action_frames import frame_to_world, world_to_frame
from lerobot_spil.datasets.sampler import BatchRecipe, register_batch_recipe
from lerobot_spil.datasets.schema import NO_INSTRUCTION, STATE
from lerobot_spil.language import OBS_LANGUAGE_EMBEDDING
from lerobot_spil.policies.layers import make_mlp, make_rnn
from lerobot_spil.policies.skill_prior.configuration_skill_prior import SkillPriorConfig
from lerobot_spil.policies.skill_prior.modeling_skill_prior import BaseSkillLocator, SkillGenerator
from lerobot_spil.policies.skill_prior.windows import pad_after
from lerobot_spil.skills import BASE_SKILLS

from .configuration_spil import SPILConfig
from .encoders import FIRST_CONV_STRIDE, GripperImageEncoder, StateEncoder, StaticImageEncoder, gather_frames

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
    state = load_file(str(weights_file))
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

    def __init__(self, config: SPILConfig):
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

    def __init__(self, config: SPILConfig):
        super().__init__()
        in_dim = config.perceptual_dim + config.latent_goal_dim
        out_dim = config.plan_categoricals * config.plan_classes
        self.net = make_mlp(in_dim, config.plan_proposal_hidden_dim, config.plan_proposal_layers, out_dim)

    def forward(self, first_emb: Tensor, goal: Tensor) -> Tensor:
        return self.net(torch.cat([first_emb, goal], dim=-1))


class VisionLanguageProjection(nn.Module):
    """HULC's ProjVisLang: both sides projected to a shared space for the contrastive (CLIP) loss."""

    def __init__(self, config: SPILConfig):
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


class SPIL(nn.Module):
    """All networks of Algorithm 2; f_θ and f_κ are frozen (no gradient, always in eval mode)."""

    def __init__(
        self,
        config: SPILConfig,
        prior_config: SkillPriorConfig,
        generator: SkillGenerator,
        locator: BaseSkillLocator,
        gripper_shape: tuple[int, int, int],
    ):
        super().__init__()
        self.config = config
        self.static_encoder = StaticImageEncoder(config.visual_features)
        self.gripper_encoder = GripperImageEncoder(config.visual_features, gripper_shape)
        self.state_encoder = StateEncoder(config.state_features) if config.state_features else None
        perceptual = config.perceptual_dim
        self.language_goal_encoder = GoalEncoder(config.language_embedding_dim, config.goal_hidden_dim, config.latent_goal_dim)
        self.visual_goal_encoder = GoalEncoder(perceptual, config.goal_hidden_dim, config.latent_goal_dim)
        self.plan_recognition = PlanRecognitionNetwork(config)
        self.plan_proposal = PlanProposalNetwork(config)
        self.vision_language = VisionLanguageProjection(config)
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

    def encode_observations(
        self, static: Tensor, gripper: Tensor, state: Tensor, index: Tensor | None = None, augment: bool = False
    ) -> Tensor:
        """Perceptual embeddings (N, perceptual_dim) of the frames ``index`` of (M, C, H, W) images in [0, 1] and
        (M, 15) raw robot states (all frames when ``index`` is None); with ``augment`` each frame is randomly
        shifted (training). The state is used only with ``state_features`` > 0."""
        cfg = self.config
        device_type = static.device.type
        # Under autocast (--policy.use_amp) the frames are written in its dtype directly (one pass less).
        dtype = torch.get_autocast_dtype(device_type) if torch.is_autocast_enabled(device_type) else None
        static = gather_frames(static, index, cfg.static_shift_pad if augment else 0, dtype, FIRST_CONV_STRIDE)
        gripper = gather_frames(gripper, index, cfg.gripper_shift_pad if augment else 0, dtype, FIRST_CONV_STRIDE)
        parts = [self.static_encoder(static), self.gripper_encoder(gripper)]
        if self.state_encoder is not None:
            parts.append(self.state_encoder((state if index is None else state[index]).to(parts[0].dtype)))
        return torch.cat(parts, dim=-1)

    def decode_skills(self, z: Tensor) -> Tensor:
        """Frozen f_θ: z (…, N_z) → actions (…, N_h, 7) in the prior's frame (gradients flow to z only)."""
        lead = z.shape[:-1]
        # cuDNN refuses RNN backward in eval mode; f_θ must stay in eval mode, so use the native kernel.
        with torch.backends.cudnn.flags(enabled=not (z.is_cuda and torch.is_grad_enabled())):
            actions = self.skill_generator(z.reshape(-1, z.shape[-1]))
        return actions.reshape(*lead, *actions.shape[-2:])


def _plan_distribution(logits: Tensor, categoricals: int, classes: int) -> Independent:
    # float32 even under autocast: bf16 probabilities fail the distribution's simplex check.
    return Independent(OneHotCategoricalStraightThrough(logits=logits.float().view(-1, categoricals, classes)), 1)


def _mode(plan: Independent, classes: int) -> Tensor:
    """The most likely discrete plan, one-hot (B, categoricals, classes)."""
    logits = plan.base_dist.logits
    return F.one_hot(logits.argmax(-1), classes).to(logits.dtype)


def _balanced_kl(recognition: Independent, proposal: Independent, mix: float) -> Tensor:
    """HULC's KL balancing: mix·KL(sg(q_rec) ‖ p_prop) + (1 − mix)·KL(q_rec ‖ sg(p_prop)), mean over windows."""

    def detached(d: Independent) -> Independent:
        return Independent(OneHotCategoricalStraightThrough(logits=d.base_dist.logits.detach()), 1)

    lhs = kl_divergence(detached(recognition), proposal).mean()
    rhs = kl_divergence(recognition, detached(proposal)).mean()
    return mix * lhs + (1 - mix) * rhs


def _masked_mean(x: Tensor, mask: Tensor) -> Tensor:
    """Mean of x over the True entries of mask (mask broadcast over x's trailing dims)."""
    while mask.ndim < x.ndim:
        mask = mask.unsqueeze(-1)
    mask = mask.to(x.dtype).expand_as(x)
    return (x * mask).sum() / mask.sum().clamp_min(1.0)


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
        gripper_shape = tuple(config.image_features[config.gripper_image_key].shape)
        self.model = SPIL(config, prior_cfg, generator, locator, gripper_shape)
        if self.model.state_encoder is not None:
            stats = (kwargs.get("dataset_stats") or {}).get(STATE)
            if stats is not None:  # lerobot-train passes the dataset's; a checkpoint brings its own buffers
                self.model.state_encoder.set_stats(stats["mean"], stats["std"])
            elif not _BUILDING_FROM_CHECKPOINT.get():
                logging.warning("spil: state_features > 0 but no dataset_stats for %r; the state is not normalised", STATE)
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
        """Forget queued actions, plan and selector state (called by lerobot-eval at each episode start)."""
        self._action_queue: deque[Tensor] = deque()
        self._plan: Tensor | None = None
        self._goal: Tensor | None = None
        self._plan_constant: Tensor | None = None
        self._hidden = None
        self._steps_since_plan = 0
        self._tasks: tuple[str, ...] | None = None

    # ---------------------------------------------------------------------------------------------- training

    @property
    def skill_horizon(self) -> int:
        return self.prior_config.skill_horizon

    def _window_mask(self, batch: dict[str, Tensor], batch_size: int, window: int, device) -> Tensor:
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

    def _tasks_of(self, batch: dict, batch_size: int) -> list[str]:
        tasks = batch.get("task")
        if tasks is None:
            raise ValueError(
                f"spil needs batch['task'] (the instruction, or {NO_INSTRUCTION!r} for play); the batch has "
                f"keys {sorted(batch)}"
            )
        tasks = [tasks] * batch_size if isinstance(tasks, str) else list(tasks)
        if len(tasks) != batch_size:
            raise ValueError(f"batch['task'] has {len(tasks)} entries for a batch of {batch_size}")
        return tasks

    def _sentence_embeddings(self, batch: dict) -> Tensor:
        if OBS_LANGUAGE_EMBEDDING not in batch:
            raise ValueError(
                f"batch has no {OBS_LANGUAGE_EMBEDDING!r}: run the spil preprocessor (its "
                "'spil_language_embedding' step embeds batch['task']), e.g. via lerobot's make_pre_post_processors"
            )
        return batch[OBS_LANGUAGE_EMBEDDING]

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        """Loss of one batch of windows (eq. 4 + plan KL + contrastive loss); the batch is not modified."""
        if not self.training:
            return self._loss(batch)
        self._check_batch_recipe(batch)
        rank = torch.distributed.get_rank() if torch.distributed.is_initialized() else 0
        seed = (int(self.model.rng_seed) * 1_000_003 + int(self.model.training_forwards) * 7_919 + rank) % (2**63)
        self.model.training_forwards += 1
        device = self.model.rng_seed.device
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
            torch.manual_seed(seed)
            return self._loss(batch)

    def _check_batch_recipe(self, batch: dict) -> None:
        """Under lerobot-train's recipe sampler, a batch must hold exactly the configured play and language
        windows: another --batch_size would mix blocks."""
        recipe = self._batch_recipe
        if recipe is None:
            return
        if recipe.sampler is None:
            if not recipe.warned:
                recipe.warned = True
                logger.warning(
                    "spil: training batches do not come from the play/language sampler (a streaming dataset, or a "
                    "loop other than lerobot-train's): they are not Algorithm 2's fixed %d + %d windows",
                    self.config.play_batch_size, self.config.language_batch_size,
                )  # fmt: skip
            return
        size = batch[ACTION].shape[0]
        n_lang = sum(task != NO_INSTRUCTION for task in self._tasks_of(batch, size))
        if (size - n_lang, n_lang) != (self.config.play_batch_size, self.config.language_batch_size):
            raise ValueError(
                f"a training batch holds {size - n_lang} play and {n_lang} language windows, but play_batch_size="
                f"{self.config.play_batch_size} and language_batch_size={self.config.language_batch_size}: run "
                f"lerobot-train with --batch_size={self.config.play_batch_size + self.config.language_batch_size}"
            )

    def _loss(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        cfg, model, n_h = self.config, self.model, self.skill_horizon
        static, gripper = batch[cfg.static_image_key], batch[cfg.gripper_image_key]
        if static.ndim != 5:
            raise ValueError(
                f"{cfg.static_image_key!r} has shape {tuple(static.shape)}; training expects windows (B, T, C, H, W) "
                "from the policy's observation_delta_indices"
            )
        b, t = static.shape[:2]
        device = static.device
        valid = self._window_mask(batch, b, t, device)
        tasks = self._tasks_of(batch, b)
        is_lang = torch.tensor([task != NO_INSTRUCTION for task in tasks], device=device)

        # f_Φ: perceptual embeddings of the real frames only (padding and truncated tails are never encoded).
        flat = valid.flatten().nonzero().squeeze(1)
        emb_real = model.encode_observations(
            static.flatten(0, 1), gripper.flatten(0, 1), batch[STATE].flatten(0, 1), flat, augment=self.training
        )
        emb = emb_real.new_zeros(b * t, emb_real.shape[-1]).index_copy(0, flat, emb_real).view(b, t, -1)

        # Padding of windows shorter than T (truncated, or cut by the episode end). "repeat", as the original:
        # the last real observation repeated (its embedding: the original repeats the already augmented frame),
        # and the padded frames are trained on like real ones; the zero-motion, gripper-held targets follow
        # below. "mask": padded frames take no part in the loss, the plan recognition or the skill terms.
        lengths = valid.sum(1)
        state = batch[STATE]
        if cfg.window_padding == "repeat":
            source = torch.minimum(torch.arange(t, device=device), (lengths - 1)[:, None])  # (B, T)
            emb = emb.gather(1, source[..., None].expand(-1, -1, emb.shape[-1]))
            state = state.gather(1, source[..., None].expand(-1, -1, state.shape[-1]))
            frames = torch.ones_like(valid)
        else:
            frames = valid

        # Goals: the instruction (language windows) or the window's last real frame (play windows).
        last = lengths - 1
        goal = emb.new_zeros(b, cfg.latent_goal_dim)
        sentence = self._sentence_embeddings(batch) if bool(is_lang.any()) else None
        lang_goal = None
        if sentence is not None:
            lang_goal = model.language_goal_encoder(sentence[is_lang].to(emb.dtype))
            goal = goal.index_put((is_lang.nonzero().squeeze(1),), lang_goal)
        if bool((~is_lang).any()):
            play = (~is_lang).nonzero().squeeze(1)
            goal = goal.index_put((play,), model.visual_goal_encoder(emb[play, last[play]]))

        # Plans: recognition over the window (sampled, straight-through) and proposal from first frame + goal.
        rec_logits, seq_feat = model.plan_recognition(emb, frames)
        prop_logits = model.plan_proposal(emb[:, 0], goal)
        recognition = _plan_distribution(rec_logits, cfg.plan_categoricals, cfg.plan_classes)
        # Training samples the plan (straight-through); evaluation losses use its mode, so they are deterministic.
        plan = recognition.rsample() if self.training else _mode(recognition, cfg.plan_classes)
        plan = plan.flatten(1)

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
            kl = _balanced_kl(
                _plan_distribution(rec_logits[rows], cfg.plan_categoricals, cfg.plan_classes),
                _plan_distribution(prop_logits[rows], cfg.plan_categoricals, cfg.plan_classes),
                cfg.kl_balancing_mix,
            )  # fmt: skip
            return _masked_mean(pose_error[rows], frames[rows]), _masked_mean(gripper_error[rows], frames[rows]), kl

        pose_loss, gripper_loss, plan_kl = reconstruction_and_kl(slice(None))
        action_loss = cfg.pose_loss_weight * pose_loss + cfg.gripper_loss_weight * gripper_loss
        lang = is_lang.nonzero().squeeze(1)
        play = (~is_lang).nonzero().squeeze(1)
        if cfg.loss_weighting == "code":
            # The original's training step: (L_play + L_lang) / 2, each the mean over its own windows, and the γ
            # terms below inside L_lang (so they weigh half as much against the action loss as in one pooled mean).
            parts = {}
            for name, rows in (("play", play), ("lang", lang)):
                if len(rows):
                    pose, grip, kl = reconstruction_and_kl(rows)
                    parts[name] = cfg.pose_loss_weight * pose + cfg.gripper_loss_weight * grip + cfg.kl_beta * kl
        else:
            parts = {"all": action_loss + cfg.kl_beta * plan_kl}
        logs = {"action_loss": action_loss.item(), "pose_loss": pose_loss.item(), "gripper_loss": gripper_loss.item(),
                "plan_kl": plan_kl.item(), "lang_share": len(lang) / b, "clip_windows": 0}  # fmt: skip

        clip_term = None
        if lang_goal is not None:
            # HULC's contrastive vision–language loss on the language windows (by default the last ones of each
            # language episode only, as the code's aux_lang_loss_window); outside the average, as in the code.
            for_clip = self._clip_windows(batch, is_lang, b, t)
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

        # Parameters this batch did not use still join the graph with zero gradient, so that DDP's reducer sees
        # every parameter on every rank (batches without language windows, or without play windows).
        unused = list(model.language_only_modules()) if lang_goal is None else []
        if bool(is_lang.all()):
            unused.append(model.visual_goal_encoder)
        if unused:
            loss = loss + 0.0 * sum(p.sum() for m in unused for p in m.parameters())
        logs["loss"] = loss.item()
        return loss, logs

    def _clip_windows(self, batch: dict, is_lang: Tensor, batch_size: int, window: int) -> Tensor:
        """Which language windows (a mask over them) join the contrastive loss: with ``clip_last_windows`` = N,
        those starting among the last N starts of their episode, i.e. holding ≤ min_window_size + N − 1 real
        frames (the rest of the window is padding past the episode end)."""
        n = self.config.clip_last_windows
        if n == 0:
            return torch.ones(int(is_lang.sum()), dtype=torch.bool, device=is_lang.device)
        pad = batch.get(f"{ACTION}_is_pad")
        real = torch.full((batch_size,), window, device=is_lang.device) if pad is None else (~pad.bool()).sum(1)
        return (real <= self.config.min_window_size + n - 1)[is_lang]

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
        skill_loss = _masked_mean((q * per_skill).sum(-1), skill_valid)
        # Categorical regulariser D_KL(q_ω(y|c) ‖ p(y)). The code's scale ("code" weighting): the mean over the 3
        # classes of q·log(q/p) with q clipped at 1e-3, i.e. about a third of the KL.
        log_p = torch.tensor(self.config.base_skill_prior, device=q.device, dtype=q.dtype).log()
        if self.config.loss_weighting == "code":
            q_clipped = q.clamp_min(1e-3)
            per_skill_cat = (q_clipped * (q_clipped.log() - log_p)).mean(-1)
        else:
            per_skill_cat = (q * (log_q - log_p)).sum(-1)
        cat_loss = _masked_mean(per_skill_cat, skill_valid)
        return skill_loss, cat_loss

    # --------------------------------------------------------------------------------------------- inference

    def _observation_step(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        cfg = self.config
        static, gripper = batch[cfg.static_image_key], batch[cfg.gripper_image_key]
        if static.ndim == 5:  # a (B, 1, C, H, W) observation window
            static, gripper = static[:, -1], gripper[:, -1]
        state = batch[STATE]
        state = state[:, -1] if state.ndim == 3 else state
        return self.model.encode_observations(static, gripper, state), state

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The next skill: (B, N_h, 7) world-frame rel actions, gripper ±1.

        Stateful like the original rollout: it advances the skill selector's hidden state and replans every
        ``replan_every`` steps (counted in actions handed out by :meth:`select_action`).
        """
        cfg, model = self.config, self.model
        emb, state = self._observation_step(batch)
        if self._plan is None or self._steps_since_plan >= cfg.replan_every:
            if self._goal is None:  # the latent goal depends on the instruction only: once per instruction
                self._goal = model.language_goal_encoder(self._sentence_embeddings(batch).to(emb.dtype))
            proposal = _plan_distribution(model.plan_proposal(emb, self._goal), cfg.plan_categoricals, cfg.plan_classes)
            plan = proposal.sample() if cfg.plan_sampling == "sample" else _mode(proposal, cfg.plan_classes)
            self._plan = plan.flatten(1).to(emb.dtype)
            self._hidden = None
            self._steps_since_plan = 0
            selector = model.skill_embedding_selector
            goal_plan = torch.cat([self._goal, self._plan], dim=-1)
            self._plan_constant = selector.plan_constant(goal_plan) if selector.fast_step else goal_plan
        selector = model.skill_embedding_selector
        if selector.fast_step:  # goal and plan enter through a per-plan constant (same function, less work)
            z, self._hidden = selector.step(emb, self._plan_constant, self._hidden)
        else:
            z, _, self._hidden = selector(torch.cat([emb, self._plan_constant], dim=-1)[:, None], self._hidden)
            z = z[:, 0]
        skill = model.decode_skills(z).float()  # (B, N_h, 7) in the prior's frame, relative to the current pose
        # float32 actions even under autocast (--policy.use_amp): envs and robots take float32 arrays.
        actions = frame_to_world(skill, state[:, None], cfg.action_frame, self.euler_convention).float()
        gripper = torch.where(actions[..., 6:] > 0, 1.0, -1.0).to(actions.dtype)  # the code's wrapper: ±1
        return torch.cat([actions[..., :6], gripper], dim=-1)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """One world-frame rel action (B, 7). Networks run once per skill; queue, plan and selector state are
        reset when the instruction changes (lerobot-eval moves to the next subtask of a chain)."""
        batch_size = batch[STATE].shape[0]
        tasks = tuple(self._tasks_of(batch, batch_size))
        if NO_INSTRUCTION in tasks:
            raise ValueError(
                f"spil acts on language instructions; got task {NO_INSTRUCTION!r} (play, no instruction) at inference"
            )
        if tasks != self._tasks:
            self.reset()
            self._tasks = tasks
        if not self._action_queue:
            self._action_queue.extend(self.predict_action_chunk(batch).transpose(0, 1))
        self._steps_since_plan += 1
        return self._action_queue.popleft()

    # ------------------------------------------------------------------------------------------------- Hub

    def generate_model_card(self, dataset_repo_id, model_type, license, tags, cfg=None, dataset_meta=None):
        """LeRobot's card plus what a SPIL user needs: training data, stage-1 source, CALVIN evaluation row."""
        from .hub import spil_card_section

        card = super().generate_model_card(dataset_repo_id, model_type, license, tags, cfg=cfg, dataset_meta=dataset_meta)
        card.text = card.text + "\n" + spil_card_section(self.config, dataset_repo_id, dataset_meta)
        return card
