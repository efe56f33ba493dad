"""A multimodal behaviour model: a Gaussian mixture over actions (not the release's actor).

A diagnosis of the swapped ManiSkill tasks (docs/offline_rl.md, "A multimodal actor"): the play
data hold several behaviours at one state (the oracle on each cube, noisy and random actions),
and a deterministic actor fitted to them by (weighted) MSE lands between the modes. A mixture of
``M`` Gaussians keeps the modes apart:

    π(a | s) = Σ_m w_m(s) · N(a; μ_m(s), diag σ_m(s)²),

with ``w = softmax`` of the network's logits, ``μ = tanh`` of its outputs (inside the action
box) and log σ clamped to [``LOG_STD_MIN``, ``LOG_STD_MAX``]. It is fitted by maximum
likelihood on the data's actions (behaviour cloning of the whole mix; the reward column is not
used).

:class:`ModeSelector` acts with it without sampling: its candidates at a state are the ``M``
component means (noise-free versions of each mode), and a critic picks the one of the highest
Q(s, a): IDQL's selection (Hansen-Estruch et al. 2023) with the behaviour model's modes as the
samples. Without a critic it takes the mean of the most probable component (the control: the
mixture's own best guess, no reward involved).

``O`` is the observation width, ``A`` the action width, ``M`` the components, ``B`` the batch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from recouple_core.offline.transitions import TransitionData
from recouple_core.policy.config import BCConfig
from recouple_core.policy.networks import mlp
from recouple_core.policy.select import Critic, Selecting, best_candidate
from recouple_core.policy.training import Batch, TransitionTensors, run_updates

LOG_STD_MIN, LOG_STD_MAX = -5.0, 0.5


class MixtureActor(nn.Module):
    """A state-conditioned mixture of ``components`` diagonal Gaussians over actions.

    Args:
        obs_dim: O.
        act_dim: A.
        hidden: Hidden widths of the shared network.
        components: M.
        dropout: Dropout after each hidden ReLU (0: none).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int],
        components: int,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        if components < 1:
            raise ValueError(f"components must be at least 1, got {components}")
        self.obs_dim, self.act_dim, self.components = obs_dim, act_dim, components
        self.net = mlp(obs_dim, components * (1 + 2 * act_dim), hidden, dropout)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Log mixing weights (B, M), means (B, M, A) in (-1, 1) and log stds (B, M, A)."""
        m, a = self.components, self.act_dim
        out = self.net(obs)
        logits, mean, log_std = out[:, :m], out[:, m : m + m * a], out[:, m + m * a :]
        shape = (len(obs), m, a)
        log_std = log_std.reshape(shape).clamp(LOG_STD_MIN, LOG_STD_MAX)
        return logits.log_softmax(-1), torch.tanh(mean.reshape(shape)), log_std

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log π(a | s), (B,), for states (B, O) and actions (B, A)."""
        log_w, mean, log_std = self(obs)
        z = (actions[:, None] - mean) / log_std.exp()
        per = -0.5 * z.square() - log_std - 0.5 * math.log(2 * math.pi)  # (B, M, A)
        return torch.logsumexp(log_w + per.sum(-1), dim=-1)


class MixtureBC:
    """The mixture, its optimiser and one maximum-likelihood update.

    Args:
        obs_dim: O.
        act_dim: A.
        config: BC's hyper-parameters (steps, batch, widths, rate, dropout, device).
        components: M.
    """

    def __init__(self, obs_dim: int, act_dim: int, config: BCConfig, components: int) -> None:
        self.actor = MixtureActor(obs_dim, act_dim, config.hidden, components, config.dropout)
        self.actor.to(torch.device(config.device))
        self.optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.lr)

    def update(self, batch: Batch, metrics: bool = False) -> dict[str, float]:
        """One Adam step on the mean negative log-likelihood of ``batch``'s actions."""
        loss = -self.actor.log_prob(batch.obs, batch.actions).mean()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return {"nll": float(loss.detach())} if metrics else {}


def train_mixture_bc(
    data: TransitionData,
    config: BCConfig,
    components: int,
    rng: np.random.Generator,
    *,
    progress: bool = True,
) -> tuple[MixtureBC, list[dict[str, float]]]:
    """Fit the mixture to all of ``data``'s actions (the reward column is not used).

    Args:
        data: Transitions.
        config: BC's hyper-parameters.
        components: M.
        rng: Minibatch sampling (initialisation draws from torch's seeded global generator).
        progress: Show a progress bar.

    Returns:
        The trained learner (its ``actor`` in eval mode) and the logged losses.
    """
    learner = MixtureBC(data.obs_dim, data.act_dim, config, components)
    history = run_updates(
        learner.update,
        TransitionTensors(data, config.device),
        steps=config.steps,
        batch_size=config.batch_size,
        rng=rng,
        progress=progress,
        desc="mixture BC",
    )
    learner.actor.eval()
    return learner, history


class ModeSelector(Selecting):
    """A policy taking one of a mixture's component means at each state.

    Args:
        mixture: The behaviour model (put in eval mode).
        critic: Q(s, a) → (B,) to pick the best mean; ``None``: the most probable component's.
    """

    def __init__(self, mixture: MixtureActor, critic: Critic | None = None) -> None:
        self.mixture, self.critic = mixture.eval(), critic

    @torch.no_grad()
    def select(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Actions (B, A) for states (B, O), the chosen component (B,) and the most probable
        component (B,)."""
        states = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        log_w, means, _ = self.mixture(states)
        top = log_w.argmax(1)
        choice = top if self.critic is None else best_candidate(self.critic, states, means)
        action = means[torch.arange(len(states)), choice]
        return action.numpy(), choice.numpy(), top.numpy()
