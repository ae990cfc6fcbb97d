"""Configuration of SPIL stage 2: language-conditioned imitation learning with base skill priors (type ``spil``)."""

from dataclasses import dataclass, field
from typing import Any

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig, OptimizerConfig

from lerobot_spil.datasets.schema import GRIPPER_IMAGE, STATIC_IMAGE, STATE
from lerobot_spil.language import DEFAULT_SENTENCE_MODEL

SELECTOR_RNN_TYPES = ("rnn", "gru", "lstm")
SKILL_REGULARIZERS = ("nll", "kl")
PLAN_SAMPLING = ("sample", "mode")
LOSS_WEIGHTINGS = ("code", "pooled")
WINDOW_PADDINGS = ("repeat", "mask")


@OptimizerConfig.register_subclass("spil_adam")
@dataclass
class SPILAdamConfig(AdamConfig):
    """LeRobot's Adam with torch's fused kernel: the same update, about 8× faster per step on CPU for SPIL's
    ~54 M trainable parameters (measured: 0.21 s vs 1.8 s for 51 M parameters on 2 cores)."""

    fused: bool | None = True


@PreTrainedConfig.register_subclass("spil")
@dataclass
class SPILConfig(PreTrainedConfig):
    """SPIL: HULC's encoder f_Φ plus skill embedding selector f_λ, base skill selector f_ω, and the frozen skill
    generator f_θ and base skill locator f_κ of a stage-1 (``spil_skill_prior``) checkpoint.

    Training windows of ``min_window_size``…``max_window_size`` frames (all frames padded to the maximum) are
    either *play* windows (``task`` equal to ``lerobot_spil.datasets.schema.NO_INSTRUCTION``; the goal is the
    window's last frame) or *language* windows (the goal is the instruction). The loss is eq. 4 of the paper
    (reconstruction − γ1·base-skill regulariser − γ2·categorical regulariser) plus HULC's plan KL and, on
    language windows, its contrastive vision–language loss, weighed as the released code weighs them
    (``loss_weighting``).

    Defaults are the paper's D→D hyper-parameters where the paper gives them and the released code's values
    otherwise; ``configs/policy/spil_d_d.yaml`` and ``spil_abc_d.yaml`` are the two paper presets (``lerobot-train
    --config_path=configs/policy/spil_abc_d.yaml --policy.skill_prior_path=… --dataset.repo_id=…``).

    Args (grouped as the fields below):
        skill_prior_path: stage-1 checkpoint folder (``…/pretrained_model``) or Hub id. Required for a fresh
            policy; a SPIL checkpoint carries the frozen f_θ/f_κ in its own weights and never reads it again.
        skill_prior_config: the stage-1 config, recorded automatically when the prior is loaded (do not set).
        skill_horizon / latent_dim: N_h and N_z. ``None`` takes them from the prior; a value that differs from
            the prior's is an error (the N_h ablation needs a prior trained with that N_h).
        action_frame: the frame skills live in; must equal the prior's ("tcp" as the original code).
        max_window_size / min_window_size: frames per training window (padded length) and the lower bound of
            the random truncation (code: 32 and 20): a window keeps L ~ U{min … frames left in its episode, at
            most max} real frames; ``window_padding`` says what the rest is.
        loss_weighting: "code" averages the play and the language windows' losses, (L_play + L_lang) / 2, with
            the γ1, γ2 terms inside L_lang and the categorical term at the code's scale (mean over the 3 classes
            of q·log(q/p), q clipped at 1e-3); the contrastive term is added outside the average. "pooled": one
            mean over all windows, γ1·L_skill + γ2·KL(q‖p) added on top, so that against the action loss γ1
            weighs 2× and γ2 6× what the code gives them.
        replan_every: env steps between plans at inference (code: 30). A replan happens at the first skill
            boundary at or after it.
        play_batch_size / language_batch_size: play and language windows in every training batch (Algorithm 2;
            the code's 32 + 32). lerobot-train's ``--batch_size`` must equal their sum: the policy's first
            training step raises otherwise. A dataset without the episodes a nonzero count needs is refused when
            the policy is built.
    """

    # Input / output structure.
    n_obs_steps: int = 1
    static_image_key: str = STATIC_IMAGE  # 200×200 static camera (HULC's vision_static)
    gripper_image_key: str = GRIPPER_IMAGE  # 84×84 gripper camera (HULC's vision_gripper)
    max_window_size: int = 32  # frames of a training window, padded length (code: 32)
    min_window_size: int = 20  # random truncation: each window keeps L ~ U{min..frames left, <= max} (code: 20)
    # Frames of a window past its L real ones: "repeat" (code) pads with the last observation, zero relative
    # actions and the last gripper action held, and trains on them (action loss, plan recognition, skill
    # terms); "mask" leaves them out of all of those.
    window_padding: str = "repeat"
    # Algorithm 2's batches: every lerobot-train batch holds this many play and language windows (original run
    # scripts: 32 + 32 per GPU and step), so --batch_size must be their sum; 0 leaves a kind out (e.g.
    # language_batch_size=0: play only). How: lerobot_spil/datasets/sampler.py.
    play_batch_size: int = 32
    language_batch_size: int = 32
    # Images and proprioception stay raw: images are mapped to [-1, 1] inside the model (the code's
    # Normalize(0.5, 0.5)); the frame conversion and the frozen generator need raw robot_obs and actions.
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ENV": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    # Stage 1 (frozen f_θ, f_κ).
    skill_prior_path: str | None = None
    skill_prior_revision: str | None = None  # Hub revision when skill_prior_path is a Hub id
    skill_prior_config: dict[str, Any] | None = None
    skill_horizon: int | None = None  # N_h (paper: 5; ablations 4 and 6 need priors trained with them)
    latent_dim: int | None = None  # N_z (paper: 20)
    action_frame: str = "tcp"

    # Image augmentation: random shifts with replicate padding (code: rand_shift.yaml), training only.
    static_shift_pad: int = 10  # pixels, 200×200 static camera
    gripper_shift_pad: int = 4  # pixels, 84×84 gripper camera

    # Encoder f_Φ (HULC).
    visual_features: int = 64  # per camera; perceptual embedding = 2 × 64 = 128
    # Proprioceptive input (HULC's optional proprio encoder; off in the paper and in the original SPIL runs,
    # whose encoder sees images only): > 0 adds this many features computed from the robot state (TCP position
    # and gripper width normalised with the dataset's mean/std, sin/cos of the TCP Euler angles) to the
    # perceptual embedding. 0 = images only (paper). The single-task sanity check uses it (issue: "state or
    # small-image inputs").
    state_features: int = 0
    language_embedding_dim: int = 384  # sentence embedding size (all-MiniLM-L6-v2 / paraphrase-MiniLM: 384)
    # sentence-transformers model id or local folder; "default" = the bundled offline all-MiniLM-L6-v2.
    # (The original uses precomputed paraphrase-MiniLM-L3-v2 vectors, which are not available offline.)
    sentence_model: str = DEFAULT_SENTENCE_MODEL
    goal_hidden_dim: int = 2048  # language / visual goal encoder MLP width
    latent_goal_dim: int = 32
    plan_transformer_heads: int = 8
    plan_transformer_layers: int = 2
    plan_transformer_feedforward: int = 2048
    plan_transformer_dropout: float = 0.1
    plan_sequence_features: int = 4096  # plan recognition's per-window feature (also feeds the CLIP loss)
    plan_proposal_hidden_dim: int = 2048
    plan_proposal_layers: int = 4
    plan_categoricals: int = 32  # discrete plan: 32 categoricals × 32 classes, straight-through one-hot
    plan_classes: int = 32
    clip_projection_dim: int = 32  # ProjVisLang output size
    # Plan sampling at inference: "sample" from the plan proposal (code) or its "mode".
    plan_sampling: str = "sample"

    # Skill embedding selector f_λ and base skill selector f_ω. The paper says bidirectional LSTMs; the
    # released code uses unidirectional 2-layer ReLU RNNs, which is what allows one skill per forward pass at
    # inference with the hidden state carried over (a bidirectional net would need the future). Code's choice.
    selector_rnn_type: str = "rnn"  # "rnn" (ReLU Elman, code), "gru" or "lstm"
    skill_selector_hidden_dim: int = 2048
    skill_selector_layers: int = 2
    base_skill_selector_hidden_dim: int = 512
    base_skill_selector_layers: int = 2
    language_encoder_hidden_dim: int = 2048  # f_ω's own language embedding MLP (384→2048→2048→256)
    language_encoder_dim: int = 256

    # Loss: eq. 4 + HULC terms, and how they are weighed: "code" (L_play + L_lang) / 2 or "pooled" (see Args).
    loss_weighting: str = "code"
    # Ablation "w/o base skills" (Table I): no f_ω, no base-skill and categorical regularisers.
    use_base_skills: bool = True
    gamma_1: float = 5e-3  # γ1, base-skill regulariser (paper and code: 5e-3; ablation 1e-2)
    gamma_2: float = 1e-5  # γ2, categorical regulariser (paper and code: 1e-5; ablation 1e-4)
    base_skill_prior: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)  # p(y) over translation, rotation, grasp
    # Base-skill regulariser L_skill: "nll" of the selected z under p_κ(z|y=k) (released code: f_λ outputs a
    # point z) or the paper's "kl" D_KL(q(z|x,c) ‖ p_κ(z|y=k)) with f_λ predicting a Gaussian. The code's
    # choice is the tested default; "kl" samples z during training and decodes its mean at inference.
    skill_regularizer: str = "nll"
    kl_beta: float = 5e-4  # plan KL weight β (paper: 5e-4 D→D, 1e-4 ABC→D)
    kl_balancing_mix: float = 0.8  # α in α·KL(sg(q)‖p) + (1−α)·KL(q‖sg(p)) (code: 0.8)
    clip_beta: float = 0.01  # contrastive vision–language loss weight (code run scripts: 0.01)
    # The contrastive loss uses only language windows among the last N window starts of their language episode
    # (HULC/SPIL's aux_lang_loss_window = 8: those windows hold the task's completion). 0 uses every language
    # window. Read from action_is_pad: such a window has at most min_window_size + N − 1 real frames.
    clip_last_windows: int = 8
    pose_loss_weight: float = 0.85  # Huber loss on the 6 pose dims (code: 0.85)
    gripper_loss_weight: float = 0.15  # hinge loss on the gripper dim (code: 0.15)
    huber_delta: float = 1.0

    # Inference.
    replan_every: int = 30  # env steps between plans (code: replan_freq 30)

    # Optimiser: Adam, constant LR. Paper: 1e-4 (code config: 2e-4).
    optimizer_lr: float = 1e-4
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0

    # Hub: lerobot_spil.policies.spil writes a model card naming the data, the stage-1 source and, when given,
    # the CALVIN Table I row read from a lerobot-eval eval_info.json.
    eval_info_path: str | None = None
    push_to_hub: bool = False

    def __post_init__(self):
        super().__post_init__()
        if not 1 <= self.min_window_size <= self.max_window_size:
            raise ValueError(
                f"window sizes must satisfy 1 <= min_window_size <= max_window_size, got "
                f"min_window_size={self.min_window_size}, max_window_size={self.max_window_size}"
            )
        for name in ("skill_horizon", "latent_dim"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"`{name}` must be >= 1 or None (take it from the prior), got {value}")
        positive = (
            "visual_features", "language_embedding_dim", "goal_hidden_dim", "latent_goal_dim",
            "plan_transformer_heads", "plan_transformer_layers", "plan_transformer_feedforward",
            "plan_sequence_features", "plan_proposal_hidden_dim", "plan_proposal_layers", "plan_categoricals",
            "plan_classes", "clip_projection_dim", "skill_selector_hidden_dim", "skill_selector_layers",
            "base_skill_selector_hidden_dim", "base_skill_selector_layers", "language_encoder_hidden_dim",
            "language_encoder_dim", "replan_every",
        )  # fmt: skip
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"`{name}` must be >= 1, got {getattr(self, name)}")
        if self.state_features < 0:
            raise ValueError(f"`state_features` must be >= 0 (0: no state input), got {self.state_features}")
        if self.perceptual_dim % self.plan_transformer_heads:
            raise ValueError(
                f"plan recognition runs on the {self.perceptual_dim}-d perceptual embedding (2 × visual_features + "
                f"state_features), which must be divisible by plan_transformer_heads={self.plan_transformer_heads}"
            )
        for name in ("static_shift_pad", "gripper_shift_pad"):
            if getattr(self, name) < 0:
                raise ValueError(f"`{name}` must be >= 0 pixels, got {getattr(self, name)}")
        if self.play_batch_size < 0 or self.language_batch_size < 0 or self.play_batch_size + self.language_batch_size < 1:
            raise ValueError(
                f"play_batch_size and language_batch_size must be >= 0 with a sum >= 1, got {self.play_batch_size} "
                f"and {self.language_batch_size}"
            )
        if self.clip_last_windows < 0:
            raise ValueError(f"clip_last_windows must be >= 0 (0: every language window), got {self.clip_last_windows}")
        for name in ("gamma_1", "gamma_2", "kl_beta", "clip_beta", "pose_loss_weight", "gripper_loss_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"`{name}` must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.kl_balancing_mix <= 1.0:
            raise ValueError(f"`kl_balancing_mix` must be in [0, 1], got {self.kl_balancing_mix}")
        if not 0.0 <= self.plan_transformer_dropout < 1.0:
            raise ValueError(f"`plan_transformer_dropout` must be in [0, 1), got {self.plan_transformer_dropout}")
        prior = tuple(self.base_skill_prior)
        if len(prior) != 3 or any(p <= 0 for p in prior) or abs(sum(prior) - 1.0) > 1e-4:
            raise ValueError(
                f"`base_skill_prior` p(y) must be 3 positive probabilities summing to 1 (translation, rotation, "
                f"grasp), got {self.base_skill_prior}"
            )
        choices = {
            "selector_rnn_type": (self.selector_rnn_type, SELECTOR_RNN_TYPES),
            "skill_regularizer": (self.skill_regularizer, SKILL_REGULARIZERS),
            "plan_sampling": (self.plan_sampling, PLAN_SAMPLING),
            "loss_weighting": (self.loss_weighting, LOSS_WEIGHTINGS),
            "window_padding": (self.window_padding, WINDOW_PADDINGS),
            "action_frame": (self.action_frame, ("tcp", "world")),
        }
        for name, (value, allowed) in choices.items():
            if value not in allowed:
                raise ValueError(f"`{name}` must be one of {allowed}, got {value!r}")
        if self.n_obs_steps != 1:
            raise ValueError(f"`n_obs_steps` must be 1 (windows come from the delta indices), got {self.n_obs_steps}")

    def get_optimizer_preset(self) -> SPILAdamConfig:
        return SPILAdamConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> None:
        return None  # constant LR, as the original code

    def validate_features(self) -> None:
        """SPIL needs both cameras, the raw robot_obs (frame conversion) and a 7-D action."""
        missing = [k for k in (self.static_image_key, self.gripper_image_key) if k not in self.image_features]
        if missing:
            raise ValueError(
                f"spil needs the camera features {missing} (static and gripper cameras, see "
                f"--policy.static_image_key/--policy.gripper_image_key); the inputs are {sorted(self.input_features)}"
            )
        state = self.input_features.get(STATE)
        if state is None or state.shape[-1] < 6:
            raise ValueError(
                f"spil needs {STATE!r} holding the raw CALVIN robot_obs (TCP position and Euler angles in [0:6], "
                f"15 values) to convert actions to the TCP frame; got {None if state is None else tuple(state.shape)}"
            )
        if self.state_features and state.shape[-1] < 7:
            raise ValueError(
                f"state_features={self.state_features} reads the gripper width at {STATE}[6]; got {tuple(state.shape)}"
            )
        action = self.output_features.get("action")
        if action is None or tuple(action.shape) != (7,):
            raise ValueError(
                "spil needs a 7-D 'action' (CALVIN rel_actions: translation 3, rotation 3, gripper 1); got "
                f"{None if action is None else tuple(action.shape)}"
            )

    @property
    def perceptual_dim(self) -> int:
        """Size of f_Φ's per-frame embedding: both cameras' features plus the optional state features."""
        return 2 * self.visual_features + self.state_features

    @property
    def drop_n_last_frames(self) -> int:
        """Read by lerobot-train's sampler: windows start at least min_window_size frames before episode end."""
        return self.min_window_size - 1

    @property
    def observation_delta_indices(self) -> list[int]:
        return list(range(self.max_window_size))

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.max_window_size))

    @property
    def reward_delta_indices(self) -> None:
        return None
