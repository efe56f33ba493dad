"""The pure pieces of IQL's objectives (Kostrikov et al. 2022, as the authors' release sets them).

All functions take and return tensors of shape (B,) unless said otherwise.
"""

from __future__ import annotations

import torch


def expectile_loss(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """Asymmetric squared loss of ``diff = target − prediction``, averaged over the batch.

    Each element costs |τ − 1(diff < 0)|·diff²: with τ > 0.5, under-estimates (diff > 0) cost
    more than over-estimates, so the minimiser is an upper expectile of the target.

    Args:
        diff: (B,) target minus prediction.
        expectile: τ in (0, 1); 0.5 gives half the mean squared error.

    Returns:
        A scalar tensor.

    >>> float(expectile_loss(torch.tensor([2.0, -2.0]), 0.7))
    2.0
    """
    weight = torch.where(diff < 0, 1.0 - expectile, expectile)
    return (weight * diff.square()).mean()


def awr_weights(advantage: torch.Tensor, beta: float, max_weight: float) -> torch.Tensor:
    """Advantage weights exp(β·adv), clipped above at ``max_weight``.

    Args:
        advantage: (B,) Q(s, a) − V(s), without gradient.
        beta: Inverse temperature β (the release: 3).
        max_weight: Upper clip (the release: 100).

    Returns:
        (B,) non-negative weights.
    """
    return torch.exp(beta * advantage).clamp(max=max_weight)


def q_target(reward: torch.Tensor, next_value: torch.Tensor, discount: float) -> torch.Tensor:
    """The Q target r + γ·V(s'), with no terminal mask (the release bootstraps every step).

    Args:
        reward: (B,) rewards.
        next_value: (B,) V(s').
        discount: γ.

    Returns:
        (B,) targets.
    """
    return reward + discount * next_value
