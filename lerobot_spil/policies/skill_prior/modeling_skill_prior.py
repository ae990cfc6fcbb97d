"""SPIL stage 1: skill VAE with base skill priors (paper eq. 2, Algorithm 1) as a LeRobot policy.

- ``SkillEncoder``      q_φ(z|x): action window → Gaussian skill embedding.
- ``SkillGenerator``    f_θ = p_θ(x|z): skill embedding → N_h actions (in ``config.action_frame``, raw units).
- ``BaseSkillLocator``  f_κ = p_κ(z|y): one Gaussian per base skill (translation, rotation, grasp).
- ``SkillPriorModel``   the three networks and the terms of eq. 2 (``compute_loss``); ``skill_elbo_loss`` weighs them.
- ``SkillPriorPolicy``  the thin LeRobot wrapper: batch → eq. 2 loss and logs; save/load via safetensors.
"""

import copy
import logging

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import OBS_STATE
from torch import Tensor, nn
from torch.distributions import Independent, Normal

from lerobot_spil.action_frames import frame_to_world
from lerobot_spil.datasets.sampler import BatchRecipe, register_batch_recipe
from lerobot_spil.policies.kl_balancing import balanced_kl
from lerobot_spil.policies.layers import make_mlp, make_rnn
from lerobot_spil.skills import BASE_SKILLS, label_base_skills

from .configuration_skill_prior import SkillPriorConfig
from .windows import pad_after, prepare_windows, robot_obs_reference

logger = logging.getLogger(__name__)


class SkillEncoder(nn.Module):
    """q_φ(z|x): a unidirectional RNN over the window; its output at the last real step gives (mu, scale)."""

    def __init__(self, config: SkillPriorConfig):
        super().__init__()
        self.rnn = make_rnn(config.rnn_type, config.action_dim, config.encoder_hidden_dim, config.encoder_layers)
        self.mu = nn.Linear(config.encoder_hidden_dim, config.latent_dim)
        self.scale = nn.Sequential(nn.Linear(config.encoder_hidden_dim, config.latent_dim), nn.Softplus())
        self.min_scale = config.min_scale

    def forward(self, x: Tensor, lengths: Tensor) -> tuple[Tensor, Tensor]:
        """x (B, T, 7), lengths (B,) → mu, scale (B, N_z). Steps after ``lengths`` never reach the output."""
        out = self.rnn(x)[0]  # (B, T, H)
        last = out[torch.arange(x.shape[0], device=x.device), lengths - 1]
        return self.mu(last), self.scale(last) + self.min_scale


class SkillGenerator(nn.Module):
    """f_θ = p_θ(x|z): z tiled over the N_h steps, an RNN, and a linear head to 7-D actions."""

    def __init__(self, config: SkillPriorConfig):
        super().__init__()
        self.skill_horizon = config.skill_horizon
        self.rnn = make_rnn(config.rnn_type, config.latent_dim, config.decoder_hidden_dim, config.decoder_layers)
        self.head = nn.Linear(config.decoder_hidden_dim, config.action_dim)

    def forward(self, z: Tensor) -> Tensor:
        """z (B, N_z) → actions (B, N_h, 7) in the prior's action frame."""
        tiled = z[:, None, :].expand(-1, self.skill_horizon, -1).contiguous()
        return self.head(self.rnn(tiled)[0])


class BaseSkillLocator(nn.Module):
    """f_κ = p_κ(z|y): two MLPs on the one-hot base-skill codes give the mean and scale of each Gaussian."""

    def __init__(self, config: SkillPriorConfig):
        super().__init__()
        n = len(BASE_SKILLS)
        self.register_buffer("one_hot", torch.eye(n), persistent=False)
        self.mu = make_mlp(n, config.locator_hidden_dim, config.locator_layers, config.latent_dim)
        self.scale = nn.Sequential(
            make_mlp(n, config.locator_hidden_dim, config.locator_layers, config.latent_dim), nn.Softplus()
        )
        self.min_scale = config.min_scale
        # He initialisation keeps the three one-hot codes apart through the ReLU stack. PyTorch's default
        # Linear init shrinks their differences ~2.5× per layer, so the three Gaussians would start on top of
        # each other: a symmetric point of eq. 2 that the base-skill regulariser never leaves.
        for layer in [*self.mu, *self.scale[0]]:
            if isinstance(layer, nn.Linear):
                nn.init.kaiming_normal_(layer.weight, nonlinearity="relu")
                nn.init.zeros_(layer.bias)

    def forward(self) -> tuple[Tensor, Tensor]:
        """(mu, scale), each (3, N_z), rows in ``BASE_SKILLS`` order."""
        return self.mu(self.one_hot), self.scale(self.one_hot) + self.min_scale


class SkillPriorModel(nn.Module):
    """Encoder, skill generator and base skill locator (the three networks of Algorithm 1), and the terms of
    eq. 2 they are trained with."""

    def __init__(self, config: SkillPriorConfig):
        super().__init__()
        self.config = config
        self.encoder = SkillEncoder(config)
        self.generator = SkillGenerator(config)
        self.locator = BaseSkillLocator(config)

    def labels(self, x: Tensor, lengths: Tensor) -> Tensor:
        """eq. 1: q(y=k|x) (B, 3) of skill-frame windows x (B, N_h, 7) with ``lengths`` real steps."""
        is_pad = torch.arange(x.shape[1], device=x.device)[None, :] >= lengths[:, None]
        c = self.config
        return label_base_skills(
            x, is_pad, variant=c.label_variant, weights=tuple(c.label_weights),
            gripper_measure=c.label_gripper, rotation_eps=c.label_rotation_eps,
        )  # fmt: skip

    def augment(self, x: Tensor, lengths: Tensor) -> Tensor:
        """Window augmentation of the original code: keep the first L ~ U{min_skill_len … N_h} actions."""
        c = self.config
        keep = torch.randint(c.min_skill_len, c.skill_horizon + 1, lengths.shape, device=x.device)
        apply = torch.rand(lengths.shape, device=x.device) < c.augment_prob
        keep = torch.where(apply, torch.minimum(keep, lengths), lengths)
        return pad_after(x, keep)

    def compute_loss(self, batch: dict[str, Tensor]) -> tuple[dict[str, Tensor], dict[str, float]]:
        """The terms of eq. 2 on a batch of action windows, ``reconstruction`` (Huber or MSE, mean over the real
        steps and dims), ``kl_reg`` (KL to N(0, I)) and ``kl_skill`` (the base-skill regulariser), and the logs
        (plain floats: the terms and the share of each base skill among the labels)."""
        c = self.config
        x, lengths = prepare_windows(batch, c)
        if self.training and c.window_augmentation:
            x = self.augment(x, lengths)
        steps = torch.arange(c.skill_horizon, device=x.device)
        valid = steps[None, :] < lengths[:, None]  # (B, T): the loss ignores steps past the episode end
        labels = self.labels(x, lengths)  # eq. 1: q(y=k|x)

        mu, scale = self.encoder(x, lengths)
        q = Independent(Normal(mu, scale), 1)
        z = q.rsample()
        x_hat = self.generator(z)
        if c.reconstruction_loss == "huber":
            err = F.huber_loss(x_hat, x, reduction="none", delta=c.huber_delta)
        else:
            err = F.mse_loss(x_hat, x, reduction="none")
        mask = valid[..., None].to(err.dtype)
        rec = (err * mask).sum() / (mask.sum() * err.shape[-1]).clamp_min(1)

        # eq. 2 regulariser: KL(q_φ(z|x) ‖ N(0, I)).
        standard = Independent(Normal(torch.zeros_like(q.mean), torch.ones_like(q.mean)), 1)
        kl_reg = balanced_kl(q, standard, c.kl_balancing_mix).mean()
        # eq. 2 base-skill regulariser: Σ_k q(y=k|x) KL(q_φ(z|x) ‖ p_κ(z|y=k)).
        p_mu, p_scale = self.locator()
        q_k = Independent(Normal(q.mean[:, None], q.stddev[:, None]), 1)  # (B, 1) batch shape
        p_k = Independent(Normal(p_mu[None], p_scale[None]), 1)  # (1, 3)
        kl_k = balanced_kl(q_k, p_k, c.kl_balancing_mix)  # (B, 3)
        weights = labels
        if c.locator_class_weights is not None:
            weights = weights * torch.as_tensor(c.locator_class_weights, dtype=weights.dtype, device=weights.device)
        kl_skill = (weights * kl_k).sum(-1).mean()

        terms = {"reconstruction": rec, "kl_reg": kl_reg, "kl_skill": kl_skill}
        logs = {
            "reconstruction_loss": rec.item(),
            "kl_loss": kl_reg.item(),
            "skill_kl_loss": kl_skill.item(),
            **{f"label_share_{name}": share.item() for name, share in zip(BASE_SKILLS, labels.mean(0), strict=True)},
        }
        return terms, logs

    def encode(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        """Posterior mean and scale (B, N_z) of the batch's action windows, and their labels q(y|x) (B, 3)."""
        x, lengths = prepare_windows(batch, self.config)
        mu, scale = self.encoder(x, lengths)
        return mu, scale, self.labels(x, lengths)

    def reconstruct(self, batch: dict[str, Tensor]) -> Tensor:
        """The batch's action windows through the posterior mean and f_θ, back in the world frame (B, N_h, 7),
        converted with the same robot_obs that put them into the skill frame."""
        x, lengths = prepare_windows(batch, self.config)
        mu, _ = self.encoder(x, lengths)
        x_hat = self.generator(mu)
        if self.config.action_frame == "world":
            return x_hat
        return frame_to_world(x_hat, robot_obs_reference(batch, self.config), "tcp", self.config.euler_convention)


def skill_elbo_loss(terms: dict[str, Tensor], config: SkillPriorConfig) -> Tensor:
    """The stage-1 objective from :meth:`SkillPriorModel.compute_loss`'s terms."""
    # eq. 2 (skill ELBO, negated): L_rec + β1·L_reg + β2·L_skill.
    return terms["reconstruction"] + config.beta_1 * terms["kl_reg"] + config.beta_2 * terms["kl_skill"]


class SkillPriorPolicy(PreTrainedPolicy):
    """Skill prior of SPIL stage 1, trained with ``lerobot-train --policy.type=spil_skill_prior``.

    It is not a controller: it has no observation-conditioned head. Stage 2 (``spil``) loads
    ``model.generator`` and ``model.locator`` frozen (``checkpoint.load_skill_networks``) and selects skill
    embeddings from observations.
    """

    config_class = SkillPriorConfig
    name = "spil_skill_prior"

    def __init__(self, config: SkillPriorConfig, dataset_meta=None, **kwargs):
        # Images are never used: the policy's config (a copy; the given one is left as it is) keeps only the
        # inputs the prior reads, so its config.json describes exactly that (and stage 2 does not mistake them
        # for the prior's inputs).
        config = copy.copy(config)
        config.input_features = {k: v for k, v in config.input_features.items() if k == OBS_STATE}
        super().__init__(config)
        config.validate_features()
        if dataset_meta is not None:
            self._check_episode_lengths(dataset_meta)
            if config.play_only:  # lerobot-train's sampler then draws play episodes only
                register_batch_recipe(BatchRecipe.for_dataset(dataset_meta, self.name, play=None, language=0))
        self.model = SkillPriorModel(config)

    def _check_episode_lengths(self, dataset_meta) -> None:
        lengths = [int(n) for n in dataset_meta.episodes["length"]]
        horizon = self.config.skill_horizon
        if lengths and max(lengths) < horizon:
            raise ValueError(
                f"a skill window of skill_horizon={horizon} actions is longer than every episode of dataset "
                f"'{dataset_meta.repo_id}' (longest: {max(lengths)} frames); lower --policy.skill_horizon"
            )
        short = [i for i, n in enumerate(lengths) if n < horizon]
        if short:
            what = "are never sampled" if self.config.drop_incomplete_windows else "give padded windows (masked)"
            logger.warning(
                "%d episode(s) of '%s' are shorter than skill_horizon=%d and %s: episodes %s",
                len(short), dataset_meta.repo_id, horizon, what, short[:10],
            )  # fmt: skip

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        """Nothing to reset: the prior keeps no state between calls."""

    def encode(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        """Posterior mean and scale (B, N_z) of the batch's action windows, and their labels q(y|x) (B, 3)."""
        return self.model.encode(batch)

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        """eq. 2 loss of a batch of action windows and its logs (plain floats)."""
        terms, logs = self.model.compute_loss(batch)
        return skill_elbo_loss(terms, self.config), logs

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """Reconstruction of the batch's action windows (posterior mean → generator), in the world frame.

        This is what the prior makes of a given skill: (B, N_h, 7) world-frame rel actions, converted back with
        the same robot_obs that put the window into the skill frame.
        """
        return self.model.reconstruct(batch)

    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The prior has no observation-conditioned head, so it cannot act in an environment."""
        raise RuntimeError(
            "spil_skill_prior is SPIL's stage-1 skill prior (a VAE over action windows); it does not choose actions "
            "from observations. Train stage 2 on top of it (`lerobot-train --policy.type=spil` with this checkpoint "
            "as its skill prior) and evaluate that policy instead."
        )
