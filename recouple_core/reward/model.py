"""The reward model: a trajectory encoder read out by a frozen task (and rationale) embedding.

Multi-task methods use r_t = e(s_t, a_t)·θ with θ = LM(task text), D = the encoder's width.
The single-task BT baseline is the same model with D = 1 and θ = 1: a scalar reward MLP.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from recouple_core.encoders.trajectory import TrajectoryEncoder, build_trajectory_encoder
from recouple_core.reward.decomposition import SegmentValues, decompose_return, valid_reasons


class RewardModel(nn.Module):
    """Trainable reward r_t = e(s_t, a_t)·θ, with the rationale decomposition on top.

    Args:
        encoder: The per-step encoder (its output width must equal the language width D).
        conditioned: False for the single-task scalar baseline (D = 1, θ ≡ 1).
        discount: γ of the trajectory embedding φ = Σ_t γ^t e_t (docs/method.md: 1.0).
    """

    def __init__(
        self, encoder: TrajectoryEncoder, *, conditioned: bool = True, discount: float = 1.0
    ) -> None:
        super().__init__()
        if not conditioned and encoder.embed_dim != 1:
            raise ValueError("an unconditioned (scalar) reward model needs embed_dim = 1")
        if not 0.0 < discount <= 1.0:
            raise ValueError(f"discount must be in (0, 1], got {discount}")
        self.encoder = encoder
        self.conditioned = conditioned
        self.discount = discount

    @property
    def embed_dim(self) -> int:
        """Width D of e_t, θ and ψ."""
        return int(self.encoder.embed_dim)

    def _theta(self, theta: torch.Tensor | None, batch: int, like: torch.Tensor) -> torch.Tensor:
        if not self.conditioned:
            return torch.ones(batch, 1, dtype=like.dtype, device=like.device)
        if theta is None or theta.shape != (batch, self.embed_dim):
            shape = None if theta is None else tuple(theta.shape)
            raise ValueError(f"task embedding: expected ({batch}, {self.embed_dim}), got {shape}")
        return theta

    def segment_values(
        self,
        obs: torch.Tensor,
        act: torch.Tensor,
        theta: torch.Tensor | None,
        psi: torch.Tensor | None = None,
        has_reason: torch.Tensor | None = None,
    ) -> SegmentValues:
        """Return and its decomposition for a batch of segments.

        Args:
            obs: (B, T, O) states or (B, T, H, W, 3) uint8 frames.
            act: (B, T, A) actions.
            theta: (B, D) task embeddings (ignored by the scalar baseline).
            psi: (B, D) rationale embeddings, or None.
            has_reason: (B,) bool mask of rows whose ψ is real.

        Returns:
            :class:`SegmentValues` of (B,) tensors.
        """
        phi = self.encoder.segment_embedding(obs, act, self.discount)  # (B, D)
        theta = self._theta(theta, phi.shape[0], phi)
        if psi is None or not self.conditioned:
            zeros = torch.zeros_like(phi[:, 0])
            total = (phi * theta).sum(-1)
            return SegmentValues(total, zeros, total, zeros)
        if has_reason is None:
            has_reason = valid_reasons(psi)
        return decompose_return(phi, theta, psi, has_reason)

    def step_rewards(
        self, obs: torch.Tensor, act: torch.Tensor, theta: torch.Tensor | None
    ) -> torch.Tensor:
        """Per-step rewards r_t = e_t·θ, (B, T).

        Computed as h_t·(Wᵀθ) + b·θ from the last hidden layer h_t and the head (W, b), the
        same sum in another order: the (T, H) × (H, D) product of the head is never formed,
        which saves about 40% of a 512-512-384 scorer's work (equal to e_t·θ up to float
        rounding, tested).
        """
        h = self.encoder.hidden(obs, act)  # (B, T, H)
        head = self.encoder.head
        theta = self._theta(theta, h.shape[0], h)
        w = theta @ head.weight  # (B, H)
        return torch.einsum("bth,bh->bt", h, w) + (theta @ head.bias).unsqueeze(-1)

    def step_decomposition(
        self, obs: torch.Tensor, act: torch.Tensor, theta: torch.Tensor, psi: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Per-step (r, r∥, r⊥), each (B, T), along non-zero rationales ψ (B, D)."""
        emb = self.encoder.step_embeddings(obs, act)  # (B, T, D)
        theta = self._theta(theta, emb.shape[0], emb)
        if not bool(valid_reasons(psi).all()):
            raise ValueError("step_decomposition: every rationale embedding must be non-zero")
        total = torch.einsum("btd,bd->bt", emb, theta)
        coef = (psi * theta).sum(-1) / (psi * psi).sum(-1)  # (B,)
        aligned = torch.einsum("btd,bd->bt", emb, psi) * coef.unsqueeze(-1)
        return total, aligned, total - aligned

    def config(self) -> dict[str, Any]:
        """Everything needed to rebuild the architecture."""
        return {
            "encoder": self.encoder.config(),
            "conditioned": self.conditioned,
            "discount": self.discount,
        }

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> RewardModel:
        """Rebuild an (untrained) model from :meth:`config`."""
        return cls(
            build_trajectory_encoder(config["encoder"]),
            conditioned=config["conditioned"],
            discount=config["discount"],
        )
