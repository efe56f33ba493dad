"""Scoring trajectories with a trained model: per-step rewards, returns, and, given a
rationale, the parts of the return along it and orthogonal to it."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from recouple_core.checkpoint import Checkpoint
from recouple_core.encoders.language import LanguageEncoder
from recouple_core.reward.model import RewardModel


@dataclass(frozen=True)
class ScoreResult:
    """Scores of N trajectories of T steps.

    Attributes:
        step_rewards: (N, T) per-step rewards r_t = e_t·θ.
        returns: (N,) segment returns R = Σ_t r_t.
        aligned: (N,) R∥ along the rationale, when one was given.
        orthogonal: (N,) R⊥ = R − R∥, when a rationale was given.
        step_aligned: (N, T) per-step r∥, when a rationale was given.
    """

    step_rewards: np.ndarray
    returns: np.ndarray
    aligned: np.ndarray | None = None
    orthogonal: np.ndarray | None = None
    step_aligned: np.ndarray | None = None


class RewardScorer:
    """Batched scoring with a model and the language encoder it was trained with.

    Args:
        model: The reward model.
        encoder: Language encoder of the same spec as in training (ignored by scalar BT models).
    """

    def __init__(self, model: RewardModel, encoder: LanguageEncoder | None) -> None:
        if model.conditioned and encoder is None:
            raise ValueError("a language-conditioned model needs its language encoder")
        if model.conditioned and encoder is not None and encoder.dim != model.embed_dim:
            raise ValueError(f"encoder width {encoder.dim} != model width {model.embed_dim}")
        self.model = model.eval()
        self.encoder = encoder
        self.device = next(model.parameters()).device

    @classmethod
    def from_checkpoint(cls, checkpoint: Checkpoint, encoder: LanguageEncoder) -> RewardScorer:
        """A scorer for a loaded checkpoint."""
        return cls(checkpoint.model, encoder)

    def _embed(self, texts: Sequence[str], n: int) -> torch.Tensor | None:
        if not self.model.conditioned or self.encoder is None:
            return None
        if len(texts) == 1:
            texts = list(texts) * n
        if len(texts) != n:
            raise ValueError(f"expected 1 or {n} texts, got {len(texts)}")
        return torch.as_tensor(self.encoder.encode(list(texts)), device=self.device)

    @torch.no_grad()
    def score(
        self,
        obs: np.ndarray,
        act: np.ndarray,
        task_text: str | Sequence[str],
        rationale: str | Sequence[str] | None = None,
    ) -> ScoreResult:
        """Score N trajectories.

        Args:
            obs: (N, T, O) states or (N, T, H, W, 3) uint8 frames (one trajectory: (T, ...)).
            act: (N, T, A) actions, or (T, A).
            task_text: One task text for all, or one per trajectory.
            rationale: Optional rationale (one, or one per trajectory) for the decomposition.

        Raises:
            ValueError: On shapes that do not match the model.
        """
        obs_t, act_t = self._inputs(obs, act)
        n = obs_t.shape[0]
        theta = self._embed([task_text] if isinstance(task_text, str) else task_text, n)
        rewards = self.model.step_rewards(obs_t, act_t, theta)  # (N, T)
        result = ScoreResult(rewards.cpu().numpy(), rewards.sum(1).cpu().numpy())
        if rationale is None or theta is None:
            return result
        psi = self._embed([rationale] if isinstance(rationale, str) else rationale, n)
        assert psi is not None
        _, step_par, _ = self.model.step_decomposition(obs_t, act_t, theta, psi)
        aligned = step_par.sum(1)
        return ScoreResult(
            result.step_rewards,
            result.returns,
            aligned.cpu().numpy(),
            (rewards.sum(1) - aligned).cpu().numpy(),
            step_par.cpu().numpy(),
        )

    @torch.no_grad()
    def embed(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """(N, D) trajectory embeddings φ = Σ_t γ^t e_t of N trajectories (shapes as :meth:`score`).

        Raises:
            ValueError: On shapes that do not match the model.
        """
        obs_t, act_t = self._inputs(obs, act)
        phi = self.model.encoder.segment_embedding(obs_t, act_t, self.model.discount)
        return np.asarray(phi.cpu().numpy())

    def _inputs(self, obs: np.ndarray, act: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        config = self.model.encoder.config()
        obs_shape, act_dim = tuple(config["obs_shape"]), int(config["act_dim"])
        obs, act = np.asarray(obs), np.asarray(act)
        if obs.shape[-len(obs_shape) :] == obs_shape and obs.ndim == len(obs_shape) + 1:
            obs, act = obs[None], act[None]
        if obs.ndim != len(obs_shape) + 2 or tuple(obs.shape[2:]) != obs_shape:
            raise ValueError(f"obs: expected (N, T, {obs_shape}), got {obs.shape}")
        if act.shape != (*obs.shape[:2], act_dim):
            raise ValueError(f"act: expected {(*obs.shape[:2], act_dim)}, got {act.shape}")
        if obs.dtype.kind == "f" and not np.isfinite(obs).all():
            raise ValueError("obs: contains NaN or Inf")
        if not np.isfinite(act).all():
            raise ValueError("act: contains NaN or Inf")
        dtype = torch.uint8 if config["kind"] == "image" else torch.float32
        return (
            torch.as_tensor(obs, dtype=dtype, device=self.device),
            torch.as_tensor(act, dtype=torch.float32, device=self.device),
        )


@dataclass(frozen=True)
class EnsembleScores:
    """Returns of N trajectories under each of K ensemble members.

    Attributes:
        returns: (K, N) segment returns R_k.
        aligned: (K, N) the parts R∥_k along the rationale, when one was given.
    """

    returns: np.ndarray
    aligned: np.ndarray | None = None

    @property
    def std(self) -> np.ndarray:
        """(N,) the members' standard deviation of each return (ddof 0)."""
        return np.asarray(self.returns.std(axis=0))


class EnsembleScorer:
    """Scores trajectories with every member of a bootstrap ensemble.

    Args:
        members: K reward models of one configuration (the same encoder spec and shapes).
        encoder: Their language encoder.

    Raises:
        ValueError: If there are no members.
    """

    def __init__(self, members: Sequence[RewardModel], encoder: LanguageEncoder | None) -> None:
        if not members:
            raise ValueError("an ensemble needs at least one member")
        self.scorers = [RewardScorer(m, encoder) for m in members]

    def score(
        self,
        obs: np.ndarray,
        act: np.ndarray,
        task_text: str | Sequence[str],
        rationale: str | Sequence[str] | None = None,
    ) -> EnsembleScores:
        """Score N trajectories with each member (arguments as :meth:`RewardScorer.score`)."""
        results = [s.score(obs, act, task_text, rationale) for s in self.scorers]
        returns = np.stack([r.returns for r in results])
        if any(r.aligned is None for r in results):
            return EnsembleScores(returns)
        return EnsembleScores(returns, np.stack([np.asarray(r.aligned) for r in results]))
