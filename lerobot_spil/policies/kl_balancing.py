"""KL balancing (DreamerV2; HULC's ``kl_balancing_mix``), the one definition both SPIL stages use.

A KL(q‖p) between a posterior q and a prior p that are both trained pulls each towards the other. Balancing
splits the gradient without changing the value: with mix α,

    α·KL(sg(q)‖p) + (1 − α)·KL(q‖sg(p))        (sg = stop-gradient)

so α of the gradient trains the prior side p and 1 − α the posterior side q. Stage 1 uses it (optionally) on
eq. 2's KL terms (q = the skill posterior q_φ(z|x), p = N(0, I) or the base skill locator p_κ(z|y=k)); stage 2
and HULC on the plan KL (q = plan recognition, p = plan proposal).

Categorical KLs are computed from log-probabilities (:func:`categorical_kl`), not with torch's
``kl_divergence``: that one returns inf wherever p's probability underflows to 0 in float32 (a logit gap of
~100) while q's does not, and that inf element has no gradient, so the prior is never pulled back there (the
logged plan KL of a 5,000-step demo run read inf from step 4,000 on).
"""

from torch import Tensor
from torch.distributions import Distribution, Independent, Normal, OneHotCategorical, kl_divergence


def stop_gradient(d: Independent) -> Independent:
    """The same distribution with its parameters detached: sg(d). Gaussians and (straight-through) one-hot
    categoricals, each wrapped in ``Independent``, as the two stages use them."""
    base = d.base_dist if isinstance(d, Independent) else None
    if isinstance(base, Normal):
        detached: Distribution = Normal(base.loc.detach(), base.scale.detach())
    elif isinstance(base, OneHotCategorical):  # also OneHotCategoricalStraightThrough, a subclass
        detached = type(base)(logits=base.logits.detach())
    else:
        raise TypeError(f"stop_gradient supports Independent(Normal) and Independent(OneHotCategorical), got {d!r}")
    return Independent(detached, d.reinterpreted_batch_ndims)


def categorical_kl(q: Independent, p: Independent) -> Tensor:
    """KL(q‖p) of two ``Independent`` one-hot categoricals, finite wherever the log-probabilities are:
    Σ q·(log q − log p) over the classes, summed over the reinterpreted dims."""
    kl = (q.base_dist.probs * (q.base_dist.logits - p.base_dist.logits)).sum(-1)
    return kl.sum(tuple(range(-q.reinterpreted_batch_ndims, 0))) if q.reinterpreted_batch_ndims else kl


def _kl(q: Independent, p: Independent) -> Tensor:
    if isinstance(q.base_dist, OneHotCategorical) and isinstance(p.base_dist, OneHotCategorical):
        return categorical_kl(q, p)
    return kl_divergence(q, p)


def balanced_kl(q: Independent, p: Independent, mix: float | None) -> Tensor:
    """KL(q‖p) per batch element; with KL balancing ``mix`` = α: α·KL(sg(q)‖p) + (1 − α)·KL(q‖sg(p)), the same
    value with α of the gradient to the prior p and 1 − α to the posterior q. ``mix=None``: the plain KL, whose
    gradient reaches both in full."""
    if mix is None:
        return _kl(q, p)
    return mix * _kl(stop_gradient(q), p) + (1 - mix) * _kl(q, stop_gradient(p))
