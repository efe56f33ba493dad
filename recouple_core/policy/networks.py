"""The networks of IQL and BC: ReLU MLPs with orthogonal initialisation.

``O`` is the observation width, ``A`` the action width, ``B`` the batch.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from torch import nn


def _orthogonal_init(module: nn.Module) -> None:
    if isinstance(module, nn.Linear):
        nn.init.orthogonal_(module.weight, gain=1.0)
        nn.init.zeros_(module.bias)


def mlp(in_dim: int, out_dim: int, hidden: Sequence[int], dropout: float = 0.0) -> nn.Sequential:
    """Linear → ReLU (→ Dropout) per hidden width, then a linear output layer.

    Args:
        in_dim: Input width.
        out_dim: Output width.
        hidden: Hidden widths, e.g. (512, 512).
        dropout: Dropout probability after each hidden ReLU (0: no dropout layer).

    Returns:
        The network, orthogonally initialised (gain 1) with zero biases.
    """
    layers: list[nn.Module] = []
    width = in_dim
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        if dropout > 0:
            layers.append(nn.Dropout(dropout))
        width = h
    layers.append(nn.Linear(width, out_dim))
    net = nn.Sequential(*layers)
    net.apply(_orthogonal_init)
    return net


class TwinQ(nn.Module):
    """K independent Q heads Q_k(s, a) on concat(s, a) (IQL: K = 2), computed together.

    Layer l of all heads is one stacked weight (K, in, out) and bias (K, 1, out), so each layer
    is one batched matmul over the heads and one optimiser sees every head's parameters. The
    heads start as K separate :func:`mlp` networks would (the same draws, in the same order).

    Args:
        obs_dim: O.
        act_dim: A.
        hidden: Hidden widths of each head.
        members: K.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int], members: int = 2) -> None:
        super().__init__()
        heads = [mlp(obs_dim + act_dim, 1, hidden) for _ in range(members)]
        widths = [obs_dim + act_dim, *hidden, 1]
        self.weights = nn.ParameterList(
            nn.Parameter(torch.empty(members, i, o)) for i, o in itertools.pairwise(widths)
        )
        self.biases = nn.ParameterList(nn.Parameter(torch.empty(members, 1, o)) for o in widths[1:])
        self.load_heads(heads)

    @torch.no_grad()
    def load_heads(self, heads: Sequence[nn.Sequential]) -> None:
        """Copy K separate :func:`mlp` heads (no dropout) into the stacked layers."""
        layers = [[m for m in head if isinstance(m, nn.Linear)] for head in heads]
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases, strict=True)):
            for k, head in enumerate(layers):
                weight[k].copy_(head[i].weight.T)
                bias[k, 0].copy_(head[i].bias)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """All heads' values, (K, B), from obs (B, O) and act (B, A)."""
        x = torch.cat([obs, act], dim=-1).expand(len(self.weights[0]), -1, -1)  # (K, B, O + A)
        last = len(self.weights) - 1
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(bias, x, weight)  # (K, B, out)
            if i < last:
                x = x.relu()
        return x.squeeze(-1)


class ValueNet(nn.Module):
    """State value V(s).

    Args:
        obs_dim: O.
        hidden: Hidden widths.
    """

    def __init__(self, obs_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.net = mlp(obs_dim, 1, hidden)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """V(s), (B,), from obs (B, O)."""
        return self.net(obs).squeeze(-1)


class DeterministicActor(nn.Module):
    """Deterministic policy a = tanh(f(s)), with dropout in the hidden layers while training.

    Args:
        obs_dim: O.
        act_dim: A.
        hidden: Hidden widths.
        dropout: Dropout after each hidden ReLU (the release's IQL actor: 0.1).
    """

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: Sequence[int], dropout: float = 0.0
    ) -> None:
        super().__init__()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.hidden_dims, self.dropout = tuple(int(h) for h in hidden), float(dropout)
        self.net = mlp(obs_dim, act_dim, self.hidden_dims, dropout)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Actions in (-1, 1), (B, A), from obs (B, O)."""
        return torch.tanh(self.net(obs))
