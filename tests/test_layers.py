"""Shared network blocks: the ReLU RNN's CPU training path is the same function as torch's nn.RNN."""

import pytest
import torch
from torch import nn

from lerobot_spil.policies.layers import ReLURNN, make_rnn


def _pair(seed: int = 0) -> tuple[ReLURNN, nn.RNN]:
    torch.manual_seed(seed)
    fast = ReLURNN(10, 16, 2)
    reference = nn.RNN(10, 16, 2, nonlinearity="relu", batch_first=True)
    reference.load_state_dict(fast.state_dict())  # same parameter names: checkpoints load either way
    return fast, reference


@pytest.mark.parametrize("with_hidden", [False, True])
def test_relu_rnn_matches_torch_rnn_outputs_and_every_gradient(with_hidden):
    fast, reference = _pair()
    x = torch.randn(3, 7, 10, requires_grad=True)
    h0 = torch.randn(2, 3, 16, requires_grad=True) if with_hidden else None
    inputs = [x] + ([h0] if with_hidden else [])
    grads = []
    for net in (fast, reference):
        out, h_n = net(x, h0)
        loss = out.sin().sum() + h_n.cos().sum()  # a loss that reaches every step and the final state
        grads.append(torch.autograd.grad(loss, inputs + list(net.parameters())))
        if net is fast:
            fast_out, fast_h = out, h_n
    torch.testing.assert_close(fast_out, out)
    torch.testing.assert_close(fast_h, h_n)
    for g_fast, g_ref in zip(*grads, strict=True):
        torch.testing.assert_close(g_fast, g_ref, rtol=1e-5, atol=1e-5)


def test_relu_rnn_under_bf16_autocast_tracks_float32():
    fast, _ = _pair(1)
    x = torch.randn(4, 5, 10)
    expected, _ = fast(x)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out, _ = fast(x)
        out.float().square().sum().backward()
    assert out.dtype == torch.bfloat16
    torch.testing.assert_close(out.float(), expected, rtol=0.05, atol=0.05)
    assert all(p.grad is not None and p.grad.dtype == torch.float32 and torch.isfinite(p.grad).all()
               for p in fast.parameters())  # fmt: skip


def test_make_rnn_rejects_unknown_types():
    with pytest.raises(ValueError, match="'transformer'"):
        make_rnn("transformer", 4, 8, 1)
