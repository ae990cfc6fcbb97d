"""KL balancing, the one definition both stages use: the value is KL(q‖p) for every mix α, and α of its gradient
reaches the prior p, 1 − α the posterior q (so these tests fail if α were applied to the other side)."""

import math

import pytest
import torch
from torch.distributions import Independent, Normal, kl_divergence

from lerobot_spil.policies.hulc_encoder import plan_distribution
from lerobot_spil.policies.kl_balancing import balanced_kl, stop_gradient

MIX = 0.8  # not 0.5: a swapped α would give other gradients


def _gaussian_value_and_grads(params, mix):
    mu_q, scale_q, mu_p, scale_p = (t.clone().requires_grad_(True) for t in params)
    kl = balanced_kl(Independent(Normal(mu_q, scale_q), 1), Independent(Normal(mu_p, scale_p), 1), mix)
    kl.sum().backward()
    return kl.detach(), (mu_q.grad, scale_q.grad), (mu_p.grad, scale_p.grad)


def test_gaussian_kl_balancing_keeps_the_value_and_sends_mix_of_the_gradient_to_the_prior():
    gen = torch.Generator().manual_seed(0)
    params = [
        torch.randn(4, 3, generator=gen, dtype=torch.float64),
        torch.rand(4, 3, generator=gen, dtype=torch.float64) + 0.5,
        torch.randn(4, 3, generator=gen, dtype=torch.float64),
        torch.rand(4, 3, generator=gen, dtype=torch.float64) + 0.5,
    ]
    plain, q_grads, p_grads = _gaussian_value_and_grads(params, None)  # full gradient to both sides
    # The closed-form Gaussian KL, summed over the event dim: mix=None is the plain KL.
    mu_q, scale_q, mu_p, scale_p = params
    expected = (torch.log(scale_p / scale_q) + (scale_q**2 + (mu_q - mu_p) ** 2) / (2 * scale_p**2) - 0.5).sum(-1)
    torch.testing.assert_close(plain, expected)

    balanced, q_bal, p_bal = _gaussian_value_and_grads(params, MIX)
    torch.testing.assert_close(balanced, plain)
    for got, full in zip(q_bal, q_grads, strict=True):
        torch.testing.assert_close(got, (1 - MIX) * full)
    for got, full in zip(p_bal, p_grads, strict=True):
        torch.testing.assert_close(got, MIX * full)

    _, q_only, p_none = _gaussian_value_and_grads(params, 0.0)  # KL(q ‖ sg(p))
    assert all(torch.count_nonzero(g) == 0 for g in p_none) and all(torch.count_nonzero(g) > 0 for g in q_only)


def test_plan_kl_balancing_keeps_the_value_and_sends_mix_of_the_gradient_to_plan_proposal():
    """The plan KL of stage 2 / HULC (one-hot categoricals, q = plan recognition, p = plan proposal): its value is
    KL(q_rec ‖ p_prop) computed here from the probabilities; plan proposal gets mix of the gradient."""
    categoricals, classes = 3, 4
    gen = torch.Generator().manual_seed(0)
    rec0, prop0 = (torch.randn(5, categoricals * classes, generator=gen, dtype=torch.float64) for _ in range(2))

    def value_and_grads(mix):
        rec, prop = rec0.clone().requires_grad_(True), prop0.clone().requires_grad_(True)
        q, p = plan_distribution(rec, categoricals, classes), plan_distribution(prop, categoricals, classes)
        kl = balanced_kl(q, p, mix).mean()
        kl.backward()
        return kl, rec.grad, prop.grad

    q = rec0.view(5, categoricals, classes).softmax(-1)
    p = prop0.view(5, categoricals, classes).softmax(-1)
    expected = (q * (q.log() - p.log())).sum((-1, -2)).mean()
    kl_rec, rec_only, no_grad = value_and_grads(0.0)  # all of the gradient to recognition: KL(q ‖ sg(p))
    kl_prop, no_grad_either, prop_only = value_and_grads(1.0)  # all to proposal: KL(sg(q) ‖ p)
    kl_bal, rec_bal, prop_bal = value_and_grads(MIX)
    for kl in (kl_rec, kl_prop, kl_bal):  # float32 logits inside plan_distribution: equal up to float32 rounding
        assert kl.item() == pytest.approx(expected.item(), rel=1e-5)
    assert torch.count_nonzero(no_grad) == 0 and torch.count_nonzero(no_grad_either) == 0
    assert torch.count_nonzero(prop_only) > 0 and torch.count_nonzero(rec_only) > 0
    torch.testing.assert_close(rec_bal, (1 - MIX) * rec_only)
    torch.testing.assert_close(prop_bal, MIX * prop_only)


def test_plan_kl_stays_finite_and_pulls_proposal_where_its_probability_underflows():
    """A proposal that gives a class ~e^-150 (0 in float32) where recognition gives it half: the KL is large but
    finite (75 − ln 2 nats per categorical), and its gradient raises the proposal's logit of that class. torch's own
    categorical ``kl_divergence`` returns inf there, with no gradient to that class."""
    categoricals, classes = 2, 3
    rec = torch.tensor([[0.0, 0.0, -30.0] * categoricals])  # recognition: classes 0 and 1 equally likely
    prop = torch.tensor([[0.0, -150.0, -30.0] * categoricals], requires_grad=True)  # proposal: class 1 ~ e^-150
    q, p = plan_distribution(rec, categoricals, classes), plan_distribution(prop, categoricals, classes)
    assert torch.isinf(kl_divergence(q, p)).all()  # the torch quirk this guards against
    kl = balanced_kl(q, p, MIX)
    assert torch.isfinite(kl).all() and kl.item() == pytest.approx(categoricals * (0.5 * 150 - math.log(2)), rel=1e-4)
    kl.sum().backward()
    grad = prop.grad.view(categoricals, classes)
    assert (grad[:, 1] < -0.4 * MIX).all(), grad  # descent raises the starved class's logit


def test_stop_gradient_keeps_the_distribution_and_names_an_unsupported_one():
    loc = torch.randn(2, 3, requires_grad=True)
    d = Independent(Normal(loc, torch.ones(2, 3)), 1)
    sg = stop_gradient(d)
    assert not sg.base_dist.loc.requires_grad and sg.reinterpreted_batch_ndims == 1
    assert torch.equal(kl_divergence(d, sg).detach(), torch.zeros(2))
    with pytest.raises(TypeError, match="Independent\\(Normal\\)"):
        stop_gradient(Normal(loc, torch.ones(2, 3)))
