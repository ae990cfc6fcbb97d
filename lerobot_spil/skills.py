"""Base-skill labelling of action windows (paper eq. 1): translation, rotation, grasp.

Two variants, chosen by ``variant``:

``"paper"`` (default) — soft probabilities, paper eq. 1::

    p(y|x) = w_y · Σ_i |a_i^y|  /  Σ_k w_k · Σ_i |a_i^k|

with ``|a_i^trans| = ‖t_i‖₂``, ``|a_i^rot| = ‖r_i‖₂`` (the magnitude of each step's displacement / rotation)
and the magic weights ``w`` as *multipliers*. For the grasp term the literal ``|g_i|`` is useless for
CALVIN's binary gripper action (±1 at every step, so every window would get the same grasp mass ``N_h``);
``gripper_measure="change"`` (default) counts gripper *activity* ``Σ_i |g_{i+1} − g_i|`` as the original code
does, ``gripper_measure="magnitude"`` keeps the literal reading. A window with no motion at all (every term
0) gets the uniform distribution.

``"code"`` — the released SPIL code (``SkillGenerator.skill_classifier``): hard one-hot labels::

    energy      = Σ_t |a_t[0:6]|                      # per dimension, over the window
    translation = ‖energy[0:3]‖₂ / w_trans
    rotation    = ‖energy[3:6]‖₂ / w_rot              # set to −1 when < rotation_eps (tiny rotations)
    grasp       = Σ_t |g_{t+1} − g_t| / w_grasp
    label       = one_hot(argmax(translation, rotation, grasp))    # ties → translation

Here the same magic-weight values act as *divisors*. Both variants ignore padded steps (``is_pad``).
"""

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor

BASE_SKILLS = ("translation", "rotation", "grasp")
# The paper's magic weights (w_trans, w_rot, w_grasp); the original code's `magic_scale` has the same values.
MAGIC_WEIGHTS = (1.4, 3.0, 0.75)
LABEL_VARIANTS = ("paper", "code")
GRIPPER_MEASURES = ("change", "magnitude")
# Rotation energy below which the original code suppresses the rotation class (its `eps`).
ROTATION_EPS = 0.05


def label_base_skills(
    actions: Tensor,
    is_pad: Tensor | None = None,
    *,
    variant: str = "paper",
    weights: tuple[float, float, float] | list[float] = MAGIC_WEIGHTS,
    gripper_measure: str = "change",
    rotation_eps: float = ROTATION_EPS,
) -> Tensor:
    """Base-skill labels q(y|x) of action windows, eq. 1.

    Args:
        actions: (…, T, 7) action windows x = (a_0 … a_{T−1}) (translation 3, rotation 3, gripper 1), in the
            frame the skills are learned in (the original code labels TCP-frame actions).
        is_pad: optional (…, T) bool, True where a step is padding; padded steps contribute nothing.
        variant: "paper" (soft probabilities, default) or "code" (hard one-hot labels); see the module doc.
        weights: magic weights (w_trans, w_rot, w_grasp): multipliers for "paper", divisors for "code".
        gripper_measure: "paper" variant only: "change" (Σ|g_{i+1} − g_i|) or "magnitude" (Σ|g_i|).
        rotation_eps: "code" variant only: rotation energies below this lose the argmax.

    Returns:
        (…, 3) float tensor of probabilities over ``BASE_SKILLS`` (rows sum to 1).
    """
    if variant not in LABEL_VARIANTS:
        raise ValueError(f"label variant must be one of {LABEL_VARIANTS}, got {variant!r}")
    if gripper_measure not in GRIPPER_MEASURES:
        raise ValueError(f"gripper_measure must be one of {GRIPPER_MEASURES}, got {gripper_measure!r}")
    if len(weights) != 3 or any(w <= 0 for w in weights):
        raise ValueError(f"weights must be 3 positive numbers (translation, rotation, grasp), got {weights}")
    if actions.ndim < 2 or actions.shape[-1] != 7:
        raise ValueError(f"actions must have shape (..., T, 7), got {tuple(actions.shape)}")
    valid = (
        torch.ones(actions.shape[:-1], dtype=torch.bool, device=actions.device)
        if is_pad is None
        else ~is_pad.to(torch.bool)
    )
    if valid.shape != actions.shape[:-1]:
        raise ValueError(f"is_pad must have shape {tuple(actions.shape[:-1])}, got {tuple(is_pad.shape)}")
    a = actions.to(torch.float32) * valid.unsqueeze(-1)
    g = actions[..., 6].to(torch.float32)
    pair_valid = valid[..., 1:] & valid[..., :-1]
    gripper_change = ((g[..., 1:] - g[..., :-1]).abs() * pair_valid).sum(-1)
    w = torch.as_tensor(weights, dtype=torch.float32, device=actions.device)

    if variant == "paper":
        # eq. 1 (base-skill label): p(y|x) ∝ w_y Σ_i |a_i^y|.
        grasp = gripper_change if gripper_measure == "change" else a[..., 6].abs().sum(-1)
        mass = torch.stack([a[..., 0:3].norm(dim=-1).sum(-1), a[..., 3:6].norm(dim=-1).sum(-1), grasp], dim=-1) * w
        total = mass.sum(-1, keepdim=True)
        uniform = torch.full_like(mass, 1.0 / 3.0)
        return torch.where(total > 0, mass / total.clamp_min(torch.finfo(mass.dtype).tiny), uniform)

    # Original code's variant: hard labels, weights as divisors, tiny rotations suppressed.
    energy = a[..., 0:6].abs().sum(-2)
    translation = energy[..., 0:3].norm(dim=-1) / w[0]
    rotation = energy[..., 3:6].norm(dim=-1) / w[1]
    rotation = torch.where(rotation < rotation_eps, torch.full_like(rotation, -1.0), rotation)
    grasp = gripper_change / w[2]
    scores = torch.stack([translation, rotation, grasp], dim=-1)
    return F.one_hot(scores.argmax(-1), num_classes=3).to(torch.float32)
