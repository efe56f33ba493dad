"""Every loss of docs/method.md §3, with the sparse-rationale mask and tie labels of §4.

A loss receives the :class:`SegmentValues` of segments A and B, the label y ∈ {0, 0.5, 1}
(1: A ≻ B) and a mask of pairs that carry a rationale. Pairs with a rationale take the method's
loss, pairs without take BCE(R_A − R_B); the result is a mean over all pairs of the batch. Every
BCE's logit is (value of A − value of B) and its target is y, so ties are soft targets 0.5.

Methods are classes registered by name in :data:`LOSSES`; adding a method is one class.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import torch
from torch.nn import functional as F

from recouple_core.reward.decomposition import SegmentValues


@dataclass(frozen=True)
class LossWeights:
    """Hyper-parameters of the ReCouPLe losses (docs/method.md §3 defaults).

    Attributes:
        alpha: Ratio threshold α (0.4; 0.2 is the other tested value).
        lambda_ratio: Weight of the ratio regulariser.
        lambda_eq: Weight of EC's equality term.
        lambda_ineq: Weight of IC's inequality terms.
    """

    alpha: float = 0.4
    lambda_ratio: float = 0.1
    lambda_eq: float = 1.0
    lambda_ineq: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"alpha must be in [0, 1], got {self.alpha}")
        for name in ("lambda_ratio", "lambda_eq", "lambda_ineq"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be non-negative, got {getattr(self, name)}")


class LossOutput(NamedTuple):
    """The scalar loss and detached per-term means for logging.

    The terms stay tensors (on the loss's device) so that a training step never waits for the
    device; ``float()`` them where they are logged.
    """

    loss: torch.Tensor
    terms: dict[str, torch.Tensor]


def bce(logit: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """Per-pair binary cross-entropy with logits, (B,)."""
    return F.binary_cross_entropy_with_logits(logit, label, reduction="none")


def ratio(values: SegmentValues) -> torch.Tensor:
    """|R∥| / (|R∥| + |R⊥| + 1e-8) per segment, (B,)."""
    par, perp = values.aligned.abs(), values.orthogonal.abs()
    return par / (par + perp + 1e-8)


class RewardLoss(ABC):
    """A preference loss. Subclasses define :meth:`reason_terms` for pairs with a rationale.

    Args:
        weights: ReCouPLe hyper-parameters.
    """

    name: ClassVar[str]
    uses_reasons: ClassVar[bool] = True

    def __init__(self, weights: LossWeights | None = None) -> None:
        self.weights = weights or LossWeights()

    def __call__(
        self,
        a: SegmentValues,
        b: SegmentValues,
        label: torch.Tensor,
        has_reason: torch.Tensor,
    ) -> LossOutput:
        """Mean loss over the B pairs.

        Args:
            a: Values of segment A, (B,) each.
            b: Values of segment B, (B,) each.
            label: (B,) float targets in {0, 0.5, 1}.
            has_reason: (B,) bool, pairs that carry a rationale.
        """
        plain = bce(a.total - b.total, label)  # (B,)
        terms = {"bt": plain}
        if self.uses_reasons:
            terms = self.reason_terms(a, b, label)
            with_reason = torch.stack(list(terms.values())).sum(0)  # (B,)
            per_pair = torch.where(has_reason, with_reason, plain)
        else:
            per_pair = plain
        logged = {k: v.detach().mean() for k, v in terms.items()}
        return LossOutput(per_pair.mean(), logged)

    @abstractmethod
    def reason_terms(
        self, a: SegmentValues, b: SegmentValues, label: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Weighted per-pair terms (each (B,)) whose sum is the loss of a pair with a reason."""

    def ratio_term(self, a: SegmentValues, b: SegmentValues) -> torch.Tensor:
        """λ_ratio · [ReLU(Ratio(τ_A) − α) + ReLU(Ratio(τ_B) − α)], (B,)."""
        alpha = self.weights.alpha
        return self.weights.lambda_ratio * (F.relu(ratio(a) - alpha) + F.relu(ratio(b) - alpha))


class BradleyTerryLoss(RewardLoss):
    """BCE(R_A − R_B); reasons ignored (BT and BT-Multi)."""

    name = "bt"
    uses_reasons = False

    def reason_terms(
        self, a: SegmentValues, b: SegmentValues, label: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Not used: this loss ignores rationales."""
        return {"bt": bce(a.total - b.total, label)}


class ReasonFeatureLoss(RewardLoss):
    """RFP: BCE(q_A − q_B) + 0.5·BCE(R_A − R_B), with q(τ) = φ(τ)·ψ."""

    name = "rfp"

    def reason_terms(
        self, a: SegmentValues, b: SegmentValues, label: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Reason-score BCE and half the plain BCE."""
        return {
            "reason": bce(a.reason_score - b.reason_score, label),
            "bt": 0.5 * bce(a.total - b.total, label),
        }


class RecoupleECLoss(RewardLoss):
    """ReCouPLe-EC: BCE(ΔR∥) + λ_eq·(ΔR⊥)² + λ_ratio·L_ratio."""

    name = "recouple-ec"

    def reason_terms(
        self, a: SegmentValues, b: SegmentValues, label: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Aligned BCE, equality of the orthogonal parts, ratio regulariser."""
        return {
            "aligned": bce(a.aligned - b.aligned, label),
            "equality": self.weights.lambda_eq * (a.orthogonal - b.orthogonal) ** 2,
            "ratio": self.ratio_term(a, b),
        }


class RecoupleICLoss(RewardLoss):
    """ReCouPLe-IC (paper form): BCE(ΔR∥) + λ_ineq·[BCE(ΔR∥ − ΔR⊥) + BCE(ΔR)] + λ_ratio·L_ratio.

    The inequality term is −log σ(ΔR∥ − ΔR⊥) with signed differences.
    """

    name = "recouple-ic"
    include_aligned_term: ClassVar[bool] = True

    def reason_terms(
        self, a: SegmentValues, b: SegmentValues, label: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Aligned BCE (paper form only), inequality, total BCE, ratio regulariser."""
        d_par, d_perp = a.aligned - b.aligned, a.orthogonal - b.orthogonal
        lam = self.weights.lambda_ineq
        terms = {
            "inequality": lam * bce(d_par - d_perp, label),
            "total": lam * bce(a.total - b.total, label),
            "ratio": self.ratio_term(a, b),
        }
        if self.include_aligned_term:
            terms = {"aligned": bce(d_par, label), **terms}
        return terms


class RecoupleICReleasedLoss(RecoupleICLoss):
    """ReCouPLe-IC as the authors released it: without the first BCE(ΔR∥) term."""

    name = "recouple-ic-released"
    include_aligned_term = False


class NoConsistencyLoss(RewardLoss):
    """Ablation: BCE(ΔR∥) + λ_ratio·L_ratio."""

    name = "no-consistency"

    def reason_terms(
        self, a: SegmentValues, b: SegmentValues, label: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Aligned BCE and ratio regulariser."""
        return {"aligned": bce(a.aligned - b.aligned, label), "ratio": self.ratio_term(a, b)}


class NoConsistencyNoRatioLoss(RewardLoss):
    """Ablation: BCE(ΔR∥) only."""

    name = "no-consistency-no-ratio"

    def reason_terms(
        self, a: SegmentValues, b: SegmentValues, label: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Aligned BCE."""
        return {"aligned": bce(a.aligned - b.aligned, label)}


LOSSES: dict[str, type[RewardLoss]] = {
    cls.name: cls
    for cls in (
        BradleyTerryLoss,
        ReasonFeatureLoss,
        RecoupleECLoss,
        RecoupleICLoss,
        RecoupleICReleasedLoss,
        NoConsistencyLoss,
        NoConsistencyNoRatioLoss,
    )
}
