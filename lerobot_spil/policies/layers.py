"""Network building blocks shared by both SPIL stages (the original code's MLPs and recurrent nets)."""

import torch
from torch import Tensor, nn

RNN_TYPES = ("rnn", "gru", "lstm")


def make_mlp(in_dim: int, hidden_dim: int, hidden_layers: int, out_dim: int) -> nn.Sequential:
    """``hidden_layers`` × (Linear + ReLU), then a Linear to ``out_dim``."""
    layers: list[nn.Module] = []
    dim = in_dim
    for _ in range(hidden_layers):
        layers += [nn.Linear(dim, hidden_dim), nn.ReLU()]
        dim = hidden_dim
    layers.append(nn.Linear(dim, out_dim))
    return nn.Sequential(*layers)


def make_rnn(kind: str, input_size: int, hidden_size: int, num_layers: int) -> nn.Module:
    """A batch-first recurrent net: ``"rnn"`` is the original code's ``rnn_decoder`` (ReLU Elman RNN)."""
    if kind not in RNN_TYPES:
        raise ValueError(f"recurrent net type must be one of {RNN_TYPES}, got {kind!r}")
    if kind == "rnn":
        return ReLURNN(input_size, hidden_size, num_layers)
    return {"gru": nn.GRU, "lstm": nn.LSTM}[kind](input_size, hidden_size, num_layers, batch_first=True)


class _ReLURecurrence(torch.autograd.Function):
    """h_t = relu(p_t + h_{t-1}·W_hhᵀ) for t = 1…S, from the input pre-activations p (B, S, H) and h_0 (B, H).

    Backward runs back-propagation through time over the hidden state only and forms W_hh's gradient in one
    matmul over all steps, where autograd through a step loop would form and add one (H, H) matrix per step.
    """

    @staticmethod
    def forward(ctx, p: Tensor, w_hh: Tensor, h0: Tensor) -> Tensor:
        w = w_hh.to(p.dtype)
        out = torch.empty_like(p)
        h = h0.to(p.dtype)
        for t in range(p.shape[1]):
            h = torch.addmm(p[:, t], h, w.T).relu_()
            out[:, t] = h
        ctx.save_for_backward(out, w, h0)
        ctx.w_dtype = w_hh.dtype
        return out

    @staticmethod
    def backward(ctx, grad_out: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        out, w, h0 = ctx.saved_tensors
        grad_out = grad_out.to(out.dtype)
        grad_pre = torch.empty_like(out)  # dL/d(pre-activation) per step = dL/dp
        carry = None  # dL/dh_{t} through the recurrence, from step t + 1
        for t in reversed(range(out.shape[1])):
            g = grad_out[:, t] if carry is None else grad_out[:, t] + carry
            g = g * (out[:, t] > 0)
            grad_pre[:, t] = g
            carry = g @ w
        previous = torch.cat([h0.to(out.dtype)[:, None], out[:, :-1]], dim=1)
        grad_w = grad_pre.flatten(0, 1).T @ previous.flatten(0, 1)
        return grad_pre, grad_w.to(ctx.w_dtype), carry.to(h0.dtype)


class ReLURNN(nn.RNN):
    """The batch-first ReLU Elman RNN (``nn.RNN(nonlinearity="relu")``, same parameters and state dict) with a
    faster CPU training path: each layer's input projection runs as one matmul over all steps and the recurrence
    as :class:`_ReLURecurrence`. Other devices (cuDNN) and inference use ``nn.RNN`` itself."""

    def __init__(self, input_size: int, hidden_size: int, num_layers: int):
        super().__init__(input_size, hidden_size, num_layers, nonlinearity="relu", batch_first=True)

    def forward(self, x: Tensor, hx: Tensor | None = None) -> tuple[Tensor, Tensor]:
        if x.device.type != "cpu" or x.ndim != 3 or self.dropout or not torch.is_grad_enabled():
            return super().forward(x, hx)  # cuDNN, or no backward to speed up (torch's fused loop is faster then)
        batch = x.shape[0]
        if hx is None:
            hx = x.new_zeros(self.num_layers, batch, self.hidden_size)
        last = []
        for layer in range(self.num_layers):
            w_ih, w_hh = getattr(self, f"weight_ih_l{layer}"), getattr(self, f"weight_hh_l{layer}")
            bias = getattr(self, f"bias_ih_l{layer}") + getattr(self, f"bias_hh_l{layer}")
            p = torch.nn.functional.linear(x, w_ih, bias)  # all steps at once
            x = _ReLURecurrence.apply(p, w_hh, hx[layer])
            last.append(x[:, -1])
        return x, torch.stack(last)
