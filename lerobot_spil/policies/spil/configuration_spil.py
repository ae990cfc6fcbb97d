"""Configuration of SPIL stage 2: language-conditioned imitation learning with base skill priors (type ``spil``)."""

from dataclasses import dataclass
from typing import Any

from lerobot.configs import PreTrainedConfig

from lerobot_spil.policies.configuration_hulc_encoder import HULCEncoderConfig, SPILAdamConfig
from lerobot_spil.policies.layers import RNN_TYPES

SKILL_REGULARIZERS = ("nll", "kl")

__all__ = ["SPILAdamConfig", "SPILConfig"]


@PreTrainedConfig.register_subclass("spil")
@dataclass
class SPILConfig(HULCEncoderConfig):
    """SPIL: HULC's encoder f_Φ plus skill embedding selector f_λ, base skill selector f_ω, and the frozen skill
    generator f_θ and base skill locator f_κ of a stage-1 (``spil_skill_prior``) checkpoint.

    f_Φ, the training windows, the plan KL and contrastive weights and replanning are the fields of
    :class:`~lerobot_spil.policies.configuration_hulc_encoder.HULCEncoderConfig`, shared with ``hulc``; the
    observation setting (cameras, or CALVIN's state setting) follows the dataset's features. The loss is eq. 4 of
    the paper (reconstruction − γ1·base-skill regulariser − γ2·categorical regulariser) plus HULC's plan KL and,
    on language windows, its contrastive vision–language loss, weighed as the released code weighs them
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
        loss_weighting (shared): "code" averages the play and the language windows' losses, (L_play + L_lang) / 2, with
            the γ1, γ2 terms inside L_lang and the categorical term at the code's scale (mean over the 3 classes
            of q·log(q/p), q clipped at 1e-3); the contrastive term is added outside the average. "pooled": one
            mean over all windows, γ1·L_skill + γ2·KL(q‖p) added on top, so that against the action loss γ1
            weighs 2× and γ2 6× what the code gives them.
        replan_every (shared): env steps between plans at inference (code: 30). A replan happens at the first
            skill boundary at or after it.
    """

    # Stage 1 (frozen f_θ, f_κ).
    skill_prior_path: str | None = None
    skill_prior_revision: str | None = None  # Hub revision when skill_prior_path is a Hub id
    skill_prior_config: dict[str, Any] | None = None
    skill_horizon: int | None = None  # N_h (paper: 5; ablations 4 and 6 need priors trained with them)
    latent_dim: int | None = None  # N_z (paper: 20)
    action_frame: str = "tcp"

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

    # Loss: eq. 4 + HULC terms, weighed by the shared loss_weighting (see Args).
    # Ablation "w/o base skills" (Table I): no f_ω, no base-skill and categorical regularisers.
    use_base_skills: bool = True
    gamma_1: float = 5e-3  # γ1, base-skill regulariser (paper and code: 5e-3; ablation 1e-2)
    gamma_2: float = 1e-5  # γ2, categorical regulariser (paper and code: 1e-5; ablation 1e-4)
    base_skill_prior: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)  # p(y) over translation, rotation, grasp
    # Base-skill regulariser L_skill: "nll" of the selected z under p_κ(z|y=k) (released code: f_λ outputs a
    # point z) or the paper's "kl" D_KL(q(z|x,c) ‖ p_κ(z|y=k)) with f_λ predicting a Gaussian. The code's
    # choice is the tested default; "kl" samples z during training and decodes its mean at inference.
    skill_regularizer: str = "nll"
    pose_loss_weight: float = 0.85  # Huber loss on the 6 pose dims (code: 0.85)
    gripper_loss_weight: float = 0.15  # hinge loss on the gripper dim (code: 0.15)
    huber_delta: float = 1.0

    def __post_init__(self):
        super().__post_init__()
        for name in ("skill_horizon", "latent_dim"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"`{name}` must be >= 1 or None (take it from the prior), got {value}")
        positive = (
            "skill_selector_hidden_dim", "skill_selector_layers", "base_skill_selector_hidden_dim",
            "base_skill_selector_layers", "language_encoder_hidden_dim", "language_encoder_dim",
        )  # fmt: skip
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"`{name}` must be >= 1, got {getattr(self, name)}")
        for name in ("gamma_1", "gamma_2", "pose_loss_weight", "gripper_loss_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"`{name}` must be >= 0, got {getattr(self, name)}")
        prior = tuple(self.base_skill_prior)
        if len(prior) != 3 or any(p <= 0 for p in prior) or abs(sum(prior) - 1.0) > 1e-4:
            raise ValueError(
                f"`base_skill_prior` p(y) must be 3 positive probabilities summing to 1 (translation, rotation, "
                f"grasp), got {self.base_skill_prior}"
            )
        choices = {
            "selector_rnn_type": (self.selector_rnn_type, RNN_TYPES),
            "skill_regularizer": (self.skill_regularizer, SKILL_REGULARIZERS),
            "action_frame": (self.action_frame, ("tcp", "world")),
        }
        for name, (value, allowed) in choices.items():
            if value not in allowed:
                raise ValueError(f"`{name}` must be one of {allowed}, got {value!r}")
