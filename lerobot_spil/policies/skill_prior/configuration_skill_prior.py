"""Configuration of SPIL stage 1: continuous skill embeddings with base skill priors (type ``spil_skill_prior``)."""

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig

from lerobot_spil.action_frames import ACTION_FRAMES, EULER_CONVENTIONS
from lerobot_spil.policies.layers import RNN_TYPES
from lerobot_spil.policies.renamed_fields import RenamedField, apply_renamed_fields
from lerobot_spil.skills import GRIPPER_MEASURES, LABEL_VARIANTS, MAGIC_WEIGHTS, ROTATION_EPS

RECONSTRUCTION_LOSSES = ("huber", "mse")
FRAME_REFERENCES = ("first", "per_step")
RENAMED_FIELDS = (
    RenamedField("kl_beta", "beta_1"),
    RenamedField("skill_beta", "beta_2"),
    RenamedField(
        "kl_balance",
        "kl_balancing_mix",
        lambda balance: round(1.0 - balance, 12),  # 0.8 → 0.2, not 0.19999999999999996
        ", which weighed the posterior side (kl_balancing_mix = 1 − kl_balance)",
    ),
)


@PreTrainedConfig.register_subclass("spil_skill_prior")
@dataclass
class SkillPriorConfig(PreTrainedConfig):
    """Skill VAE with base skill priors (paper section "Continuous Skill Embeddings with Base Skill Priors").

    An action window x = (a_0 … a_{N_h−1}) of 7-D relative actions is encoded by q(z|x) into a skill embedding
    z ∈ R^{N_z}; the skill generator p(x|z) decodes it back; the base skill locator p(z|y) places one Gaussian
    per base skill (translation, rotation, grasp) in the latent space. Trained with eq. 2. Stage 2 (``spil``)
    loads the frozen generator and locator and reads ``skill_horizon``, ``latent_dim``, ``action_dim`` and
    ``action_frame`` from this config.

    Only ``observation.state`` (the raw CALVIN robot_obs, for the frame conversion) and ``action`` are used;
    both stay un-normalised (IDENTITY) so the generator's output space is the raw rel-action space.
    """

    # Window / spaces.
    skill_horizon: int = 5  # N_h: actions per skill (paper and code: 5)
    latent_dim: int = 20  # N_z: skill embedding size (paper and code: 20)
    action_dim: int = 7  # translation 3, rotation 3, gripper 1 (CALVIN rel_actions)
    # Frame the skills live in: "tcp" (gripper frame, as the original code: skills are pose-independent) or
    # "world" (the dataset's own frame). Stage 2 refuses a prior whose frame differs from its own.
    action_frame: str = "tcp"
    # Euler convention of robot_obs[3:6]: "xyz" extrinsic (PyBullet/CALVIN and this project's sim: the true
    # TCP frame) or "XYZ" (intrinsic; what the original code's pytorch3d call uses). See action_frames.py.
    euler_convention: str = "xyz"
    # Which robot_obs converts a window to the TCP frame: "first" (the window's first frame, as at inference
    # where all N_h decoded actions are turned into world actions with the current pose) or "per_step"
    # (each action with its own frame's robot_obs, as the original training code; loads N_h states).
    frame_reference: str = "first"
    # Sample only windows that fit inside their episode (drops the last N_h − 1 start frames of each episode
    # from the sampler). Padded steps are masked out of the loss either way.
    drop_incomplete_windows: bool = True
    # Learn skills from the play episodes only: a dataset's language episodes are copies of play windows, so
    # drawing them too would repeat those windows (~39% of stage-1 windows on CALVIN D). False: every episode.
    play_only: bool = True

    # Architecture (original code: 2-layer ReLU Elman RNNs with 256 units, locator MLPs 5×128).
    rnn_type: str = "rnn"  # "rnn" (ReLU Elman, as the code), "gru" or "lstm"
    encoder_hidden_dim: int = 256
    encoder_layers: int = 2
    decoder_hidden_dim: int = 256
    decoder_layers: int = 2
    locator_hidden_dim: int = 128
    locator_layers: int = 5  # hidden Linear+ReLU layers of each locator MLP (mu and scale)
    min_scale: float = 1e-4  # added to every Softplus scale so that KL terms stay finite

    # Loss, eq. 2: reconstruction + β1·KL(q‖N(0,I)) + β2·Σ_k q(y=k|x)·KL(q‖p(z|y=k)).
    reconstruction_loss: str = "huber"  # "huber" (code: HuberLoss, δ=1, all 7 dims) or "mse"
    huber_delta: float = 1.0
    # β1 of eq. 2, the weight of KL(q‖N(0,I)). Paper: 1e-4; the code's default is 1e-6 (its logged runs use
    # 7e-5…2e-4). The paper's value keeps q(z|x) close to N(0, I) without hurting reconstruction on CALVIN-scale
    # actions.
    beta_1: float = 1e-4
    # β2 of eq. 2, the weight of the base-skill regulariser. Paper and code: 1e-5, for ~100 epochs of CALVIN. The
    # locator is only trained by this term (Adam's per-parameter scaling lets it follow at full speed even so),
    # but pulling the encodings into the three clusters takes long at 1e-5: short runs on small data want
    # 1e-3…1e-2 (the authors' logged runs use 1e-2; the end-to-end test 3e-3).
    beta_2: float = 1e-5
    # α of KL balancing on both KL terms of eq. 2 (lerobot_spil/policies/kl_balancing.py, as stage 2's plan KL):
    # α·KL(sg(q)‖p) + (1−α)·KL(q‖sg(p)), α of the gradient to the prior side. None = plain KL (paper; default).
    # The original SPIL code's prior_seeking_balance 0.8 (0.8 of the gradient to q) is kl_balancing_mix=0.2.
    kl_balancing_mix: float | None = None
    # Per-class weights of the base-skill regulariser (code: [0.16, 0.48, 0.36]); None = 1 for all (paper).
    locator_class_weights: tuple[float, float, float] | None = None

    # Base-skill labels q(y|x), eq. 1 (see lerobot_spil/skills.py).
    label_variant: str = "paper"  # "paper": soft probabilities; "code": hard argmax of the released code
    label_weights: tuple[float, float, float] = MAGIC_WEIGHTS  # w_trans, w_rot, w_grasp (paper = code values)
    label_gripper: str = "change"  # "paper" variant: "change" Σ|g_{i+1}−g_i| or "magnitude" Σ|g_i| (literal)
    label_rotation_eps: float = ROTATION_EPS  # "code" variant: rotation energies below this never win

    # Window augmentation of the original code: with probability `augment_prob` a window keeps only its first
    # L ~ U{min_skill_len … N_h} actions, the rest padded with zero motion and the last gripper value; the
    # padded steps are trained on (they teach short skills). Off by default (the paper does not describe it).
    window_augmentation: bool = False
    min_skill_len: int = 2
    augment_prob: float = 1.0  # the code augments every window (uniform L, so 1/4 keep full length)

    # Optimiser: Adam with a constant LR. 2e-4 is the skill VAE's own training config in the released code;
    # the paper's 1e-4 is listed for the whole method without separating the two stages.
    optimizer_lr: float = 2e-4
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )
    # A stage-1 checkpoint is a building block for stage 2; pushing is opt-in.
    push_to_hub: bool = False

    # Old names, read only from configs saved before the rename and moved onto the new fields (a warning;
    # lerobot_spil/policies/renamed_fields.py): kl_beta → beta_1, skill_beta → beta_2, and kl_balance, which
    # weighed the posterior side, → kl_balancing_mix = 1 − kl_balance. Always None once the config is built.
    kl_beta: float | None = None
    skill_beta: float | None = None
    kl_balance: float | None = None

    def __post_init__(self):
        super().__post_init__()
        apply_renamed_fields(self, RENAMED_FIELDS)
        positive = {
            "skill_horizon": self.skill_horizon,
            "latent_dim": self.latent_dim,
            "encoder_hidden_dim": self.encoder_hidden_dim,
            "encoder_layers": self.encoder_layers,
            "decoder_hidden_dim": self.decoder_hidden_dim,
            "decoder_layers": self.decoder_layers,
            "locator_hidden_dim": self.locator_hidden_dim,
        }
        for name, value in positive.items():
            if value < 1:
                raise ValueError(f"`{name}` must be >= 1, got {value}")
        if self.locator_layers < 0:
            raise ValueError(f"`locator_layers` must be >= 0, got {self.locator_layers}")
        if self.action_dim != 7:
            raise ValueError(f"`action_dim` must be 7 (translation 3, rotation 3, gripper 1), got {self.action_dim}")
        choices = {
            "action_frame": (self.action_frame, ACTION_FRAMES),
            "euler_convention": (self.euler_convention, EULER_CONVENTIONS),
            "frame_reference": (self.frame_reference, FRAME_REFERENCES),
            "rnn_type": (self.rnn_type, RNN_TYPES),
            "reconstruction_loss": (self.reconstruction_loss, RECONSTRUCTION_LOSSES),
            "label_variant": (self.label_variant, LABEL_VARIANTS),
            "label_gripper": (self.label_gripper, GRIPPER_MEASURES),
        }
        for name, (value, allowed) in choices.items():
            if value not in allowed:
                raise ValueError(f"`{name}` must be one of {allowed}, got {value!r}")
        for name in ("beta_1", "beta_2", "min_scale", "huber_delta", "optimizer_lr"):
            if getattr(self, name) < 0:
                raise ValueError(f"`{name}` must be >= 0, got {getattr(self, name)}")
        if self.kl_balancing_mix is not None and not 0.0 <= self.kl_balancing_mix <= 1.0:
            raise ValueError(f"`kl_balancing_mix` must be in [0, 1] or None, got {self.kl_balancing_mix}")
        if len(self.label_weights) != 3 or any(w <= 0 for w in self.label_weights):
            raise ValueError(f"`label_weights` must be 3 positive numbers, got {self.label_weights}")
        if self.locator_class_weights is not None and (
            len(self.locator_class_weights) != 3 or any(w < 0 for w in self.locator_class_weights)
        ):
            raise ValueError(
                f"`locator_class_weights` must be 3 numbers >= 0 or None, got {self.locator_class_weights}"
            )
        if not 1 <= self.min_skill_len <= self.skill_horizon:
            raise ValueError(
                f"`min_skill_len` must be in [1, skill_horizon={self.skill_horizon}], got {self.min_skill_len}"
            )
        if not 0.0 <= self.augment_prob <= 1.0:
            raise ValueError(f"`augment_prob` must be in [0, 1], got {self.augment_prob}")
        if self.n_obs_steps != 1:
            raise ValueError(
                f"`n_obs_steps` must be 1 (the prior reads one robot_obs per window), got {self.n_obs_steps}"
            )

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> None:
        return None  # constant LR, as the original code

    def validate_features(self) -> None:
        """The prior needs a 7-D ``action`` and, for the TCP frame, ``observation.state`` (raw robot_obs)."""
        action = self.output_features.get("action")
        if action is None:
            raise ValueError(
                "spil_skill_prior needs an 'action' feature; the dataset/policy features are "
                f"{sorted(self.output_features)}"
            )
        if tuple(action.shape) != (self.action_dim,):
            raise ValueError(
                f"spil_skill_prior needs a {self.action_dim}-D 'action' (relative end-effector deltas: translation 3, "
                f"rotation 3, gripper 1); this dataset's 'action' has shape {tuple(action.shape)}"
            )
        if self.action_frame == "tcp":
            state = self.input_features.get("observation.state")
            if state is None or state.shape[-1] < 6:
                shape = None if state is None else tuple(state.shape)
                raise ValueError(
                    "action_frame='tcp' needs 'observation.state' holding the raw robot_obs (TCP position and Euler "
                    f"angles in [0:6], CALVIN layout of 15); got {shape}. Use --policy.action_frame=world otherwise."
                )

    @property
    def drop_n_last_frames(self) -> int:
        """Read by lerobot-train's EpisodeAwareSampler: start frames whose window would run past the episode."""
        return self.skill_horizon - 1 if self.drop_incomplete_windows else 0

    @property
    def observation_delta_indices(self) -> list[int] | None:
        # "first": the sample's own frame is the window's first frame, so no extra (image) frames are loaded.
        return None if self.frame_reference == "first" else list(range(self.skill_horizon))

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.skill_horizon))

    @property
    def reward_delta_indices(self) -> None:
        return None
