"""Configuration shared by the ``spil`` and ``hulc`` policies: HULC's encoder f_Φ (perception, goals, latent plans),
the training windows, the plan KL and contrastive weights, and replanning at inference.

Not a policy type of its own: ``SPILConfig`` and ``HULCConfig`` derive from :class:`HULCEncoderConfig`, so both
policies read the same fields with the same meaning, and ``lerobot_spil.policies.hulc_encoder`` builds the same
networks from either.

The observation setting comes from the input features, as LeRobot's policies adapt to a dataset: with camera
features (``observation.images.static`` and ``observation.images.gripper``) f_Φ is HULC's two CNNs (the paper's
setting); with no camera feature it is CALVIN's state setting, an MLP over robot_obs + scene_obs
(``observation.state`` + ``observation.environment_state``).
"""

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig, OptimizerConfig
from lerobot.optim.schedulers import CosineDecayWithWarmupSchedulerConfig

from lerobot_spil.datasets.schema import (
    ACTION,
    ACTION_DIM,
    ENV_STATE,
    GRIPPER_IMAGE,
    ROBOT_OBS_DIM,
    SCENE_OBS_DIM,
    STATE,
    STATIC_IMAGE,
)
from lerobot_spil.language import DEFAULT_SENTENCE_MODEL
from lerobot_spil.policies.renamed_fields import RenamedField, apply_renamed_fields

PLAN_SAMPLING = ("sample", "mode")
LR_SCHEDULES = ("constant", "cosine")
WINDOW_PADDINGS = ("repeat", "mask")
LOSS_WEIGHTINGS = ("code", "pooled")
IMAGE_SETTING = "images"
STATE_SETTING = "state"
RENAMED_FIELDS = (RenamedField("kl_beta", "plan_kl_beta"),)


@OptimizerConfig.register_subclass("spil_adam")
@dataclass
class SPILAdamConfig(AdamConfig):
    """LeRobot's Adam with torch's fused kernel: the same update, about 8× faster per step on CPU for SPIL's
    ~54 M trainable parameters (measured: 0.21 s vs 1.8 s for 51 M parameters on 2 cores)."""

    fused: bool | None = True


@dataclass
class HULCEncoderConfig(PreTrainedConfig):
    """Fields of HULC's encoder f_Φ and of the training and inference conventions that ``spil`` and ``hulc`` share.

    Training windows of ``min_window_size``…``max_window_size`` frames (all padded to the maximum) are either
    *play* windows (``task`` equal to ``lerobot_spil.datasets.schema.NO_INSTRUCTION``; the goal is the window's
    last frame) or *language* windows (the goal is the instruction).

    Args (grouped as the fields below):
        static_image_key / gripper_image_key: the two cameras of the image setting.
        max_window_size / min_window_size: frames per training window (padded length) and the lower bound of
            the random truncation (code: 32 and 20): a window keeps L ~ U{min … frames left in its episode, at
            most max} real frames; ``window_padding`` says what the rest is.
        play_batch_size / language_batch_size: play and language windows in every training batch (Algorithm 2;
            the code's 32 + 32). lerobot-train's ``--batch_size`` must equal their sum: the policy's first
            training step raises otherwise. A dataset without the episodes a nonzero count needs is refused when
            the policy is built.
        state_features: image setting only; > 0 adds that many features of the robot state to the perceptual
            embedding (HULC's optional proprio input). 0 = images only (paper).
        state_obs_hidden_dim / state_obs_layers / state_obs_features: the state setting's perceptual encoder,
            an MLP with ``state_obs_layers`` hidden layers of ``state_obs_hidden_dim`` over the normalised
            robot_obs + scene_obs, giving a ``state_obs_features``-d embedding (the image setting's 2 × 64).
        replan_every: env steps between plans at inference (code: 30).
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
    # Everything reaches the policy raw: images are mapped to [-1, 1] inside the model (the code's
    # Normalize(0.5, 0.5)), the state is normalised inside the model with the dataset's statistics (buffers
    # saved with the weights), and the frame conversion of actions needs the raw robot_obs and actions.
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ENV": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    # Image augmentation: random shifts with replicate padding (code: rand_shift.yaml), training only.
    static_shift_pad: int = 10  # pixels, 200×200 static camera
    gripper_shift_pad: int = 4  # pixels, 84×84 gripper camera

    # Perceptual encoder, image setting (HULC).
    visual_features: int = 64  # per camera; perceptual embedding = 2 × 64 = 128
    # Proprioceptive input (HULC's optional proprio encoder; off in the paper and in the original SPIL runs,
    # whose encoder sees images only): > 0 adds this many features computed from the robot state (TCP position
    # and gripper width normalised with the dataset's mean/std, sin/cos of the TCP Euler angles) to the
    # perceptual embedding. 0 = images only (paper).
    state_features: int = 0
    # Perceptual encoder, state setting (CALVIN's state_obs = robot_obs + scene_obs, normalised with the
    # dataset's mean/std; Euler angles enter as sin/cos so that nothing jumps at ±π).
    state_obs_hidden_dim: int = 256
    state_obs_layers: int = 2  # hidden layers (Linear + ReLU) before the output Linear + LayerNorm
    state_obs_features: int = 128  # perceptual embedding size

    # Goals, plans and the contrastive loss (HULC).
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
    # False: an ablation without the latent plan. The decoder (hulc) or skill selector (spil) gets an all-zero
    # plan in training and at inference, and the plan KL weighs 0. Plan recognition still trains through the
    # contrastive loss (its sequence feature). True: the method (paper, code).
    latent_plan: bool = True

    # Loss terms of HULC that both policies have (defaults: SPIL's; HULCConfig sets HULC's own), and how a batch's
    # windows are weighed: "code" averages the play and the language windows' losses, (L_play + L_lang) / 2, each
    # the mean over its own windows, as the original training step over its two datasets; "pooled" takes one mean
    # over all windows. The contrastive term is added outside either.
    loss_weighting: str = "code"
    plan_kl_beta: float = 5e-4  # β, the plan KL weight (SPIL paper: 5e-4 D→D, 1e-4 ABC→D)
    # α of KL balancing on the plan KL (lerobot_spil/policies/kl_balancing.py): α·KL(sg(q)‖p) + (1−α)·KL(q‖sg(p))
    # with q plan recognition and p plan proposal, so α of the gradient trains plan proposal (HULC/SPIL code: 0.8).
    kl_balancing_mix: float = 0.8
    clip_beta: float = 0.01  # contrastive vision–language loss weight (SPIL run scripts: 0.01)
    # The contrastive loss uses only language windows among the last N window starts of their language episode
    # (HULC/SPIL's aux_lang_loss_window = 8: those windows hold the task's completion). 0 uses every language
    # window. Read from action_is_pad: such a window has at most min_window_size + N − 1 real frames.
    clip_last_windows: int = 8

    # Inference.
    replan_every: int = 30  # env steps between plans (code: replan_freq 30)

    # Optimiser: Adam. SPIL paper: 1e-4 (code config: 2e-4).
    optimizer_lr: float = 1e-4
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0
    # LR schedule: "constant" (the original code) or "cosine": cosine decay from optimizer_lr over the whole run
    # (lerobot-train's --steps) to optimizer_lr · lr_final_ratio, so a short run ends on settled weights.
    lr_schedule: str = "constant"
    lr_final_ratio: float = 0.01

    # Hub: the model card names the data and, when given, the CALVIN Table I row read from a lerobot-eval
    # eval_info.json.
    eval_info_path: str | None = None
    push_to_hub: bool = False

    # Old name, read only from configs saved before the rename and moved onto the new field (a warning;
    # lerobot_spil/policies/renamed_fields.py): kl_beta → plan_kl_beta. Always None once the config is built.
    kl_beta: float | None = None

    def __post_init__(self):
        super().__post_init__()
        apply_renamed_fields(self, RENAMED_FIELDS)
        if not 1 <= self.min_window_size <= self.max_window_size:
            raise ValueError(
                f"window sizes must satisfy 1 <= min_window_size <= max_window_size, got "
                f"min_window_size={self.min_window_size}, max_window_size={self.max_window_size}"
            )
        positive = (
            "visual_features", "state_obs_hidden_dim", "state_obs_features", "language_embedding_dim",
            "goal_hidden_dim", "latent_goal_dim", "plan_transformer_heads", "plan_transformer_layers",
            "plan_transformer_feedforward", "plan_sequence_features", "plan_proposal_hidden_dim",
            "plan_proposal_layers", "plan_categoricals", "plan_classes", "clip_projection_dim", "replan_every",
        )  # fmt: skip
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"`{name}` must be >= 1, got {getattr(self, name)}")
        if self.state_features < 0:
            raise ValueError(f"`state_features` must be >= 0 (0: no state input), got {self.state_features}")
        if self.state_obs_layers < 0:
            raise ValueError(
                f"`state_obs_layers` must be >= 0 (hidden layers of the state MLP), got {self.state_obs_layers}"
            )
        image_dim = 2 * self.visual_features + self.state_features
        if image_dim % self.plan_transformer_heads:
            raise ValueError(
                f"plan recognition runs on the {image_dim}-d perceptual embedding (2 × visual_features + "
                f"state_features), which must be divisible by plan_transformer_heads={self.plan_transformer_heads}"
            )
        if self.state_obs_features % self.plan_transformer_heads:
            raise ValueError(
                f"plan recognition runs on the state setting's {self.state_obs_features}-d perceptual embedding "
                f"(state_obs_features), which must be divisible by plan_transformer_heads={self.plan_transformer_heads}"
            )
        for name in ("static_shift_pad", "gripper_shift_pad"):
            if getattr(self, name) < 0:
                raise ValueError(f"`{name}` must be >= 0 pixels, got {getattr(self, name)}")
        if self.clip_last_windows < 0:
            raise ValueError(f"clip_last_windows must be >= 0 (0: every language window), got {self.clip_last_windows}")
        for name in ("plan_kl_beta", "clip_beta"):
            if getattr(self, name) < 0:
                raise ValueError(f"`{name}` must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.kl_balancing_mix <= 1.0:
            raise ValueError(f"`kl_balancing_mix` must be in [0, 1], got {self.kl_balancing_mix}")
        if not 0.0 <= self.plan_transformer_dropout < 1.0:
            raise ValueError(f"`plan_transformer_dropout` must be in [0, 1), got {self.plan_transformer_dropout}")
        if (
            self.play_batch_size < 0
            or self.language_batch_size < 0
            or self.play_batch_size + self.language_batch_size < 1
        ):
            raise ValueError(
                f"play_batch_size and language_batch_size must be >= 0 with a sum >= 1, got {self.play_batch_size} "
                f"and {self.language_batch_size}"
            )
        if self.loss_weighting not in LOSS_WEIGHTINGS:
            raise ValueError(f"`loss_weighting` must be one of {LOSS_WEIGHTINGS}, got {self.loss_weighting!r}")
        if self.window_padding not in WINDOW_PADDINGS:
            raise ValueError(f"`window_padding` must be one of {WINDOW_PADDINGS}, got {self.window_padding!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"`lr_schedule` must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        if not 0.0 < self.lr_final_ratio <= 1.0:
            raise ValueError(f"`lr_final_ratio` must be in (0, 1], got {self.lr_final_ratio}")
        if self.plan_sampling not in PLAN_SAMPLING:
            raise ValueError(f"`plan_sampling` must be one of {PLAN_SAMPLING}, got {self.plan_sampling!r}")
        if self.n_obs_steps != 1:
            raise ValueError(f"`n_obs_steps` must be 1 (windows come from the delta indices), got {self.n_obs_steps}")

    def get_optimizer_preset(self) -> SPILAdamConfig:
        return SPILAdamConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig | None:
        if self.lr_schedule == "constant":
            return None  # as the original code
        # LeRobot's cosine schedule shrinks num_decay_steps to lerobot-train's --steps when that is fewer.
        return CosineDecayWithWarmupSchedulerConfig(
            num_warmup_steps=0, num_decay_steps=2**62, peak_lr=self.optimizer_lr,
            decay_lr=self.optimizer_lr * self.lr_final_ratio,
        )  # fmt: skip

    # ------------------------------------------------------------------------------------- observation setting

    @property
    def observation_setting(self) -> str:
        """``"images"`` when the input features hold a camera, ``"state"`` when they hold none (CALVIN's state
        setting). A config whose input features are not set yet (before ``make_policy``) reads as images."""
        return IMAGE_SETTING if self.image_features or not self.input_features else STATE_SETTING

    @property
    def perception_keys(self) -> tuple[str, ...]:
        """The batch keys f_Φ reads in this setting (the raw robot_obs is read besides, for the action frames)."""
        if self.observation_setting == IMAGE_SETTING:
            return (self.static_image_key, self.gripper_image_key) + ((STATE,) if self.state_features else ())
        return (STATE, ENV_STATE)

    @property
    def perceptual_dim(self) -> int:
        """Size of f_Φ's per-frame embedding: both cameras' features plus the optional state features, or the
        state setting's embedding."""
        if self.observation_setting == IMAGE_SETTING:
            return 2 * self.visual_features + self.state_features
        return self.state_obs_features

    def validate_features(self) -> None:
        """Check the input and output features for the observation setting they select; every problem at once."""
        name, inputs = self.type, sorted(self.input_features)
        problems = []
        state = self.input_features.get(STATE)
        if self.observation_setting == IMAGE_SETTING:
            missing = [k for k in (self.static_image_key, self.gripper_image_key) if k not in self.image_features]
            if missing:
                problems.append(
                    f"{name} needs the camera features {missing} (static and gripper cameras, see "
                    f"--policy.static_image_key/--policy.gripper_image_key); the inputs are {inputs}"
                )
            if state is None or state.shape[-1] < 6:
                problems.append(
                    f"{name} needs {STATE!r} holding the raw CALVIN robot_obs (TCP position and Euler angles in [0:6], "
                    f"{ROBOT_OBS_DIM} values) to convert actions to the TCP frame; got "
                    f"{None if state is None else tuple(state.shape)}"
                )
            elif self.state_features and state.shape[-1] < 7:
                problems.append(
                    f"state_features={self.state_features} reads the gripper width at {STATE}[6]; "
                    f"got {tuple(state.shape)}"
                )
        else:
            env_state = self.input_features.get(ENV_STATE)
            expected = {STATE: (ROBOT_OBS_DIM, "CALVIN robot_obs"), ENV_STATE: (SCENE_OBS_DIM, "CALVIN scene_obs")}
            for key, feature in ((STATE, state), (ENV_STATE, env_state)):
                size, what = expected[key]
                if feature is None or tuple(feature.shape) != (size,):
                    got = "it is missing" if feature is None else f"got shape {tuple(feature.shape)}"
                    problems.append(
                        f"{name} found no camera feature in the inputs, so it runs in CALVIN's state setting, which "
                        f"needs {key!r} ({what}, {size} values); {got}. The inputs are {inputs}: a state-setting "
                        f"dataset (lerobot-spil-collect --no-cameras) holds {STATE!r} and {ENV_STATE!r}; an "
                        "image-setting one holds "
                        f"{self.static_image_key!r} and {self.gripper_image_key!r}"
                    )
            if self.state_features:
                problems.append(
                    f"state_features={self.state_features} adds robot-state features to the camera embedding; in the "
                    f"state setting the perceptual encoder reads {STATE!r} itself: leave it 0"
                )
        action = self.output_features.get(ACTION)
        if action is None or tuple(action.shape) != (ACTION_DIM,):
            problems.append(
                f"{name} needs a {ACTION_DIM}-D {ACTION!r} (CALVIN rel_actions: translation 3, rotation 3, gripper 1); "
                f"got {None if action is None else tuple(action.shape)}"
            )
        if problems:
            raise ValueError("; ".join(problems))

    # ------------------------------------------------------------------------------------------ windows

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
