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


def filtered_weights(advantage: torch.Tensor) -> torch.Tensor:
    """Binary advantage filtering, 1[adv > 0], normalised by the batch's share of kept samples.

    The indicator is CRR's binary weight (Wang et al. 2020, "Critic Regularized Regression",
    f = 1[A(s, a) > 0]): the actor imitates only the actions the critic rates above V, each
    with the same weight, so a kept action's loss does not grow with its advantage (the
    exponential's upper tail, which high-variance actions have the longest of, carries no extra
    weight). A deviation from the authors' release (docs/offline_rl.md).

    Normalisation (ours): each kept sample weighs B / (number kept), so the batch mean of
    w·error is the mean error over the kept samples (behaviour cloning of them), whatever
    their number; a batch with none kept gives zero weights (no gradient from it, though
    Adam's momentum still moves the actor).

    Args:
        advantage: (B,) Q(s, a) − V(s), without gradient.

    Returns:
        (B,) non-negative weights, mean 1 (or all 0).

    >>> filtered_weights(torch.tensor([0.5, -1.0, 0.0, 2.0])).tolist()
    [2.0, 0.0, 0.0, 2.0]
    """
    keep = (advantage > 0).to(advantage.dtype)
    # All zero stays all zero: 0 / eps.
    return keep / keep.mean().clamp(min=torch.finfo(advantage.dtype).eps)


def actor_weights(
    advantage: torch.Tensor, extraction: str, beta: float, max_weight: float
) -> torch.Tensor:
    """The actor's per-sample weights for ``extraction`` (``IQLConfig.actor_extraction``).

    ``crr`` weighs as ``filtered`` does; what differs is the advantage it is given, Q̄(s, a) −
    Q̄(s, π(s)) with the actor's own action as the baseline (CRR's binary weight with its
    advantage estimate, Wang et al. 2020, one sample of the policy; ``IQL`` computes it).

    Args:
        advantage: (B,) Q(s, a) − V(s) (``crr``: Q(s, a) − Q(s, π(s))), without gradient.
        extraction: ``awr`` (the release: :func:`awr_weights`), ``filtered`` or ``crr``
            (:func:`filtered_weights`; ``beta`` and ``max_weight`` are then unused).
        beta: β of ``awr``.
        max_weight: The clip of ``awr``.

    Returns:
        (B,) non-negative weights.

    Raises:
        ValueError: On an unknown extraction.
    """
    if extraction == "awr":
        return awr_weights(advantage, beta, max_weight)
    if extraction in ("filtered", "crr"):
        return filtered_weights(advantage)
    raise ValueError(f"unknown actor extraction {extraction!r}; known: awr, filtered, crr")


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
