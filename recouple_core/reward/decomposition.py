"""The rationale decomposition of docs/method.md §2, as pure functions.

e∥ = (e·ψ / ‖ψ‖²) ψ and e⊥ = e − e∥; with the task embedding θ the return splits into
R∥ = (φ·ψ)(ψ·θ)/‖ψ‖² and R⊥ = R − R∥. A zero or missing ψ never reaches a division: those
entries get R∥ = 0, R⊥ = R, and callers route them to the no-reason loss (docs/method.md §4).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

# ‖ψ‖² below this counts as "no rationale" (MiniLM vectors have norm 1).
MIN_REASON_NORM2 = 1e-12


class SegmentValues(NamedTuple):
    """Per-segment values entering the losses; each tensor has shape (B,).

    Attributes:
        total: R(τ) = φ·θ.
        aligned: R∥(τ), the part of R along the rationale (0 where there is none).
        orthogonal: R⊥(τ) = R − R∥.
        reason_score: q(τ) = φ·ψ, the RFP baseline's reason feature.
    """

    total: torch.Tensor
    aligned: torch.Tensor
    orthogonal: torch.Tensor
    reason_score: torch.Tensor


def valid_reasons(psi: torch.Tensor) -> torch.Tensor:
    """(B,) bool: rows of ψ (B, D) that are non-zero and finite."""
    return torch.isfinite(psi).all(-1) & ((psi * psi).sum(-1) > MIN_REASON_NORM2)


def project_onto(x: torch.Tensor, direction: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Split ``x`` into its part along ``direction`` and the orthogonal rest.

    Args:
        x: (..., D) vectors.
        direction: (..., D) non-zero directions, broadcastable against ``x``.

    Returns:
        (aligned, orthogonal), both shaped like ``x``, with aligned + orthogonal == x.

    Raises:
        ValueError: If a direction has zero norm.
    """
    norm2 = (direction * direction).sum(-1, keepdim=True)
    if bool((norm2 <= MIN_REASON_NORM2).any()):
        raise ValueError("project_onto: a direction has zero norm")
    aligned = (x * direction).sum(-1, keepdim=True) / norm2 * direction
    return aligned, x - aligned


def decompose_return(
    phi: torch.Tensor, theta: torch.Tensor, psi: torch.Tensor, has_reason: torch.Tensor
) -> SegmentValues:
    """Segment values from the trajectory, task and reason embeddings.

    Args:
        phi: Trajectory embeddings φ, (B, D).
        theta: Task embeddings θ, (B, D).
        psi: Reason embeddings ψ, (B, D); rows without a rationale may be zero.
        has_reason: (B,) bool; False rows get R∥ = q = 0.

    Returns:
        :class:`SegmentValues` of (B,) tensors.
    """
    total = (phi * theta).sum(-1)  # (B,)
    has_reason = has_reason & valid_reasons(psi)
    safe_psi = torch.where(has_reason.unsqueeze(-1), psi, torch.zeros_like(psi))
    norm2 = torch.where(has_reason, (safe_psi * safe_psi).sum(-1), torch.ones_like(total))
    reason_score = (phi * safe_psi).sum(-1)  # (B,)
    aligned = reason_score * (safe_psi * theta).sum(-1) / norm2  # (B,)
    return SegmentValues(total, aligned, total - aligned, reason_score)
