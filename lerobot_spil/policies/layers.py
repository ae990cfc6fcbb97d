"""Network building blocks shared by both SPIL stages (the original code's MLPs and recurrent nets)."""

from torch import nn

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
        return nn.RNN(input_size, hidden_size, num_layers, nonlinearity="relu", batch_first=True)
    return {"gru": nn.GRU, "lstm": nn.LSTM}[kind](input_size, hidden_size, num_layers, batch_first=True)
