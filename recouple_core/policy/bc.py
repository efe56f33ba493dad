"""Behaviour cloning: a deterministic tanh actor regressed onto the data's actions (MSE)."""

from __future__ import annotations

import numpy as np
import torch

from recouple_core.offline.transitions import TransitionData
from recouple_core.policy.config import BCConfig
from recouple_core.policy.networks import DeterministicActor
from recouple_core.policy.training import (
    Batch,
    PeriodicEvaluation,
    TransitionTensors,
    run_updates,
)


class BC:
    """The BC actor, its optimiser and one update.

    Args:
        obs_dim: O.
        act_dim: A.
        config: Hyper-parameters.
    """

    def __init__(self, obs_dim: int, act_dim: int, config: BCConfig) -> None:
        self.actor = DeterministicActor(obs_dim, act_dim, config.hidden, config.dropout)
        self.actor.to(torch.device(config.device))
        self.optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.lr, fused=True)

    def update(self, batch: Batch, metrics: bool = False) -> dict[str, float]:
        """One Adam step on mean ‖π(s) − a‖² over ``batch``; returns the loss with
        ``metrics``, else ``{}``."""
        loss = (self.actor(batch.obs) - batch.actions).square().sum(-1).mean()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return {"bc_loss": float(loss.detach())} if metrics else {}


def train_bc(
    data: TransitionData,
    config: BCConfig,
    rng: np.random.Generator,
    *,
    progress: bool = True,
    evaluation: PeriodicEvaluation | None = None,
) -> tuple[BC, list[dict[str, float]]]:
    """Train BC on ``data`` (the reward column is not used).

    Args:
        data: Transitions.
        config: Hyper-parameters.
        rng: Minibatch sampling (initialisation draws from torch's seeded global generator).
        progress: Show a progress bar.
        evaluation: Evaluates the actor every ``evaluation.every`` updates and after the last
            (into ``evaluation.records``); the returned actor is the final one either way.

    Returns:
        The trained learner (its ``actor`` is the policy) and the logged losses.
    """
    learner = BC(data.obs_dim, data.act_dim, config)
    tensors = TransitionTensors(data, config.device)
    history = run_updates(
        learner.update,
        tensors,
        steps=config.steps,
        batch_size=config.batch_size,
        rng=rng,
        progress=progress,
        desc="BC",
        after_update=None
        if evaluation is None
        else lambda step: evaluation.after_update(step, config.steps, learner.actor),
    )
    learner.actor.eval()
    return learner, history
