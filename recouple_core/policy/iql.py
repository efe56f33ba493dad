"""Implicit Q-learning (IQL) as the authors' release configures it (docs/method.md §7).

Per update, in the order of Kostrikov et al.'s reference code:

1. V(s) by expectile regression (τ = 0.7) toward min_k Q̄_k(s, a) of the two target heads;
2. the actor by advantage-weighted regression: mean of w·‖π(s) − a‖² over the batch, with
   w = min(exp(β·(min_k Q̄_k(s, a) − V(s))), 100), β = 3, with V as step 1 left it
   (not the release's: ``IQLConfig.actor_extraction="filtered"``: w = 1[adv > 0], normalised
   by the batch's share kept; ``"crr"``: the same with adv = Q̄(s, a) − Q̄(s, π(s)), the
   actor's own action as the baseline instead of V);
3. both Q heads by squared error to r + γ·V(s') (the same V), with no terminal mask;
4. the target heads by Polyak averaging, Q̄ ← (1 − 0.005)·Q̄ + 0.005·Q.

Adam 3e-4 for every network, the actor's learning rate on a cosine schedule over the run.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from recouple_core.offline.transitions import TransitionData
from recouple_core.policy.config import IQLConfig
from recouple_core.policy.losses import actor_weights, expectile_loss, q_target
from recouple_core.policy.networks import DeterministicActor, TwinQ, ValueNet
from recouple_core.policy.training import (
    Batch,
    PeriodicEvaluation,
    TransitionTensors,
    run_updates,
)


class IQL:
    """The IQL networks, their optimisers and one update.

    Args:
        obs_dim: O.
        act_dim: A.
        config: Hyper-parameters.
    """

    def __init__(self, obs_dim: int, act_dim: int, config: IQLConfig) -> None:
        device = torch.device(config.device)
        self.config = config
        self.q = TwinQ(obs_dim, act_dim, config.hidden).to(device)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.value = ValueNet(obs_dim, config.hidden).to(device)
        self.actor = DeterministicActor(obs_dim, act_dim, config.hidden, config.dropout).to(device)
        # Fused Adam: the same per-parameter update as the default, in one kernel per optimiser.
        self.q_opt = torch.optim.Adam(self.q.parameters(), lr=config.lr, fused=True)
        self.value_opt = torch.optim.Adam(self.value.parameters(), lr=config.lr, fused=True)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.lr, fused=True)
        self.actor_schedule = (
            torch.optim.lr_scheduler.CosineAnnealingLR(self.actor_opt, T_max=config.steps)
            if config.cosine_actor_lr
            else None
        )

    def update(self, batch: Batch, metrics: bool = False) -> dict[str, float]:
        """One update of V, the actor, Q and the target heads on ``batch``.

        Returns:
            With ``metrics``: the losses, V's batch mean before its step (how far the return
            has propagated: r / (1 − γ) at most), the mean advantage weight and the advantages'
            standard deviation. Otherwise ``{}`` (no tensor is read back).
        """
        target_q = self.target_q(batch)  # the target heads do not change until the last step
        value_loss, value = self._update_value(batch, target_q)
        with torch.no_grad():  # the updated V at s and s', in one pass
            new_value, next_value = self.value(torch.cat([batch.obs, batch.next_obs])).chunk(2)
            advantage = target_q - new_value
        actor_loss, weight = self._update_actor(batch, advantage, target_q)
        q_loss = self._update_q(batch, next_value)
        self._update_target()
        if not metrics:
            return {}
        return {
            "value_loss": float(value_loss),
            "value_mean": float(value.mean()),
            "actor_loss": float(actor_loss),
            "mean_weight": float(weight.mean()),
            "advantage_std": float(advantage.std()) if len(advantage) > 1 else 0.0,
            "q_loss": float(q_loss),
        }

    @torch.no_grad()
    def target_q(self, batch: Batch) -> torch.Tensor:
        """min_k Q̄_k(s, a) of the target heads, (B,), without gradient."""
        return self.q_target(batch.obs, batch.actions).min(0).values

    def _update_value(
        self, batch: Batch, target_q: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One step of V toward the expectile of ``target_q`` (B,); the loss and V(s) (B,)
        before the step, detached."""
        value = self.value(batch.obs)
        loss = expectile_loss(target_q - value, self.config.expectile)
        _step(self.value_opt, loss)
        return loss.detach(), value.detach()

    def _update_actor(
        self, batch: Batch, advantage: torch.Tensor, target_q: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One advantage-weighted step of the actor (``advantage``: (B,) Q̄(s, a) − V(s)); the
        loss and the weights (B,), detached.

        With ``actor_extraction="crr"`` the advantage is instead ``target_q`` (B,: Q̄(s, a))
        minus Q̄(s, π(s)) at the actor's own action of this step (dropout on: one sample of
        CRR's mean over the policy's actions)."""
        c = self.config
        action = self.actor(batch.obs)
        if c.actor_extraction == "crr":
            if target_q is None:
                raise ValueError("the crr extraction needs target_q, Q̄(s, a) of the batch")
            with torch.no_grad():
                advantage = target_q - self.q_target(batch.obs, action.detach()).min(0).values
        weight = actor_weights(advantage, c.actor_extraction, c.beta, c.max_weight)
        error = (action - batch.actions).square().sum(-1)  # (B,)
        loss = (weight * error).mean()
        _step(self.actor_opt, loss)
        if self.actor_schedule is not None:
            self.actor_schedule.step()
        return loss.detach(), weight

    def _update_q(self, batch: Batch, next_value: torch.Tensor) -> torch.Tensor:
        """One step of both Q heads toward r + γ·V(s') (``next_value``: (B,), no gradient);
        the loss (summed over the heads), detached."""
        target = q_target(batch.rewards, next_value, self.config.discount)
        loss = (self.q(batch.obs, batch.actions) - target).square().sum(0).mean()
        _step(self.q_opt, loss)
        return loss.detach()

    @torch.no_grad()
    def _update_target(self) -> None:
        for target, online in zip(self.q_target.parameters(), self.q.parameters(), strict=True):
            target.lerp_(online, self.config.polyak)


def _step(optimizer: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()


def train_iql(
    data: TransitionData,
    config: IQLConfig,
    rng: np.random.Generator,
    *,
    progress: bool = True,
    evaluation: PeriodicEvaluation | None = None,
) -> tuple[IQL, list[dict[str, float]]]:
    """Train IQL on ``data``'s reward column for ``config.steps`` updates.

    Network initialisation and the actor's dropout draw from torch's global generator (seed it
    at the entry point, :func:`recouple_core.seeding.seed_everything`); minibatches from ``rng``.

    Args:
        data: Transitions; actions should lie in [-1, 1] (the actor's tanh range).
        config: Hyper-parameters.
        rng: Minibatch sampling.
        progress: Show a progress bar.
        evaluation: Evaluates the actor every ``evaluation.every`` updates and after the last
            (into ``evaluation.records``); the returned actor is the final one either way.

    Returns:
        The trained learner (its ``actor`` is the policy) and the logged metrics.
    """
    learner = IQL(data.obs_dim, data.act_dim, config)
    tensors = TransitionTensors(data, config.device)
    history = run_updates(
        learner.update,
        tensors,
        steps=config.steps,
        batch_size=config.batch_size,
        rng=rng,
        progress=progress,
        desc="IQL",
        after_update=None
        if evaluation is None
        else lambda step: evaluation.after_update(step, config.steps, learner.actor),
    )
    learner.actor.eval()
    return learner, history
