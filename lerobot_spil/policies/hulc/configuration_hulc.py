"""Configuration of HULC (type ``hulc``), the baseline of SPIL's Table I: HULC's encoder f_Φ with a per-step
action decoder (lukashermann/hulc, ``LogisticDecoderRNN``)."""

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig

from lerobot_spil.action_frames import EULER_CONVENTIONS
from lerobot_spil.policies.configuration_hulc_encoder import HULCEncoderConfig
from lerobot_spil.policies.layers import RNN_TYPES

DECODER_PERCEPTION = ("gripper", "all")


@PreTrainedConfig.register_subclass("hulc")
@dataclass
class HULCConfig(HULCEncoderConfig):
    """HULC: f_Φ (perception, goals, latent plans: the fields of
    :class:`~lerobot_spil.policies.configuration_hulc_encoder.HULCEncoderConfig`, shared with ``spil``) and an
    action decoder that emits one action per step, conditioned on the plan, the latent goal and the current
    perceptual embedding.

    Same data, windows, batches (``play_batch_size`` + ``language_batch_size``), padding and observation settings
    as ``spil`` (cameras, or CALVIN's state setting when the dataset has no camera feature). The loss is HULC's:
    the negative log-likelihood of the actions under a discretised logistic mixture (6 pose dims) plus a
    cross-entropy on the gripper (two classes) and the plan KL, weighed over the play and language windows as
    ``loss_weighting`` says, and on language windows the contrastive vision–language loss. Defaults are HULC's
    released code (``hulc_default.yaml``, ``loss/default.yaml``, ``default_training.yaml``).

    Args (grouped as the fields below):
        action_frame: "tcp" (HULC's gripper_control: actions are learnt in the gripper frame of each step and
            turned back into world-frame rel actions for the env) or "world".
        euler_convention: how robot_obs[3:6] becomes a rotation ("xyz": the true gripper frame; "XYZ": the
            original code's reading), see ``lerobot_spil.action_frames``.
        decoder_perception: what the decoder sees of the perceptual embedding in the image setting: "gripper"
            (the gripper camera's features only, HULC's perceptual_emb_slice [64, 128]) or "all". The state
            setting's embedding has no parts: the decoder always sees all of it.
        action_bins: bins of the discretisation over [-1, 1] per pose dim (HULC's num_classes).
        replan_every (shared): env steps between plans at inference (code: 30); the decoder's hidden state is
            cleared at each plan.
    """

    # Action decoder (LogisticDecoderRNN).
    action_frame: str = "tcp"
    euler_convention: str = "xyz"
    decoder_perception: str = "gripper"
    decoder_rnn_type: str = "rnn"  # "rnn" (ReLU Elman, code's rnn_decoder), "gru" or "lstm"
    decoder_hidden_dim: int = 2048
    decoder_layers: int = 2
    n_mixtures: int = 10  # logistic components per pose dim
    action_bins: int = 10  # discretisation of [-1, 1]: bins of width 2 / (action_bins − 1)
    log_scale_min: float = -7.0  # lower clamp of each component's log scale
    gripper_alpha: float = 1.0  # weight of the gripper cross-entropy

    # HULC's loss weights and optimiser (overriding the SPIL values of the shared fields).
    plan_kl_beta: float = 0.01  # β, the plan KL weight (HULC loss/default.yaml)
    clip_beta: float = 3.0  # contrastive loss weight (HULC clip_auxiliary_loss_beta)
    optimizer_lr: float = 2e-4  # Adam, constant (HULC default_training.yaml)

    def __post_init__(self):
        super().__post_init__()
        for name in ("decoder_hidden_dim", "decoder_layers", "n_mixtures"):
            if getattr(self, name) < 1:
                raise ValueError(f"`{name}` must be >= 1, got {getattr(self, name)}")
        if self.action_bins < 2:
            raise ValueError(f"`action_bins` must be >= 2 (bins over [-1, 1]), got {self.action_bins}")
        if self.gripper_alpha < 0:
            raise ValueError(f"`gripper_alpha` must be >= 0, got {self.gripper_alpha}")
        choices = {
            "action_frame": (self.action_frame, ("tcp", "world")),
            "euler_convention": (self.euler_convention, EULER_CONVENTIONS),
            "decoder_perception": (self.decoder_perception, DECODER_PERCEPTION),
            "decoder_rnn_type": (self.decoder_rnn_type, RNN_TYPES),
        }
        for name, (value, allowed) in choices.items():
            if value not in allowed:
                raise ValueError(f"`{name}` must be one of {allowed}, got {value!r}")
