"""Acting by choosing among the play data's actions at nearby states (not the release's).

A diagnosis of the swapped ManiSkill tasks (docs/offline_rl.md, "Critic-guided selection"):
the release's IQL actor averages the oracles' modes, while its critic ranks actions at one state
well. :class:`CandidateSelector` acts without fitting an actor to the modes:

- the candidates at a state s are the data actions of the K play transitions whose states are
  nearest to s (Euclidean, on the raw observation), plus optionally an actor's own action;
- with a critic, the action is the candidate of the highest Q(s, a) (IDQL's selection,
  Hansen-Estruch et al. 2023, with the data's neighbours as the behaviour model's samples);
- without one, the nearest state's action (a 1-nearest-neighbour BC: the control).

The object holds tensors and modules only, so it pickles into worker processes.
"""

from __future__ import annotations

import abc
from collections.abc import Callable

import numpy as np
import torch

Critic = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def nearest(
    queries: torch.Tensor, points: torch.Tensor, k: int, chunk: int = 65_536
) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` rows of ``points`` (N, O) nearest to each query (B, O), nearest first:
    distances (B, k) and indices (B, k). ``torch.cdist`` over ``chunk`` points at a time."""
    if not 1 <= k <= len(points):
        raise ValueError(f"k: expected 1..{len(points)}, got {k}")
    best_d = torch.empty(len(queries), 0, dtype=queries.dtype)
    best_i = torch.empty(len(queries), 0, dtype=torch.long)
    for start in range(0, len(points), chunk):
        d = torch.cdist(queries, points[start : start + chunk])
        d, i = d.topk(min(k, d.shape[1]), dim=1, largest=False)
        best_d, order = torch.cat([best_d, d], 1).topk(
            min(k, best_d.shape[1] + d.shape[1]), dim=1, largest=False, sorted=True
        )
        best_i = torch.cat([best_i, i + start], 1).gather(1, order)
    return best_d, best_i


def best_candidate(critic: Critic, states: torch.Tensor, cands: torch.Tensor) -> torch.Tensor:
    """The position (B,) of the highest Q(s, a) among each state's candidates (B, C, A) for
    states (B, O); the first of equal values."""
    b, c, a = cands.shape
    q = critic(states.repeat_interleave(c, 0), cands.reshape(b * c, a))
    return q.reshape(b, c).argmax(1)


class Selecting(abc.ABC):
    """A policy whose ``select(obs (B, O))`` returns the actions (B, A) first; ``act`` is
    :meth:`Policy.act`'s interface on top of it."""

    @abc.abstractmethod
    def select(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Actions (B, A) for states (B, O), then two per-state records of the choice."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Action for a state, (O,) → (A,) or (B, O) → (B, A), as :meth:`Policy.act`."""
        obs = np.asarray(obs, dtype=np.float32)
        action, _, _ = self.select(obs.reshape(-1, obs.shape[-1]))
        return action.reshape(*obs.shape[:-1], action.shape[-1])


class CandidateSelector(Selecting):
    """A policy choosing among the data's actions at the ``k`` nearest states.

    Args:
        obs: The play transitions' states, (N, O).
        actions: Their actions, (N, A).
        k: Neighbours per state.
        critic: Q(s, a) → (B,) to pick the best candidate; ``None``: the nearest state's action.
        actor: An actor whose own action joins the candidates (last), or ``None``.
        chunk: Points per ``cdist`` call.
    """

    def __init__(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        k: int,
        *,
        critic: Critic | None = None,
        actor: torch.nn.Module | None = None,
        chunk: int = 65_536,
    ) -> None:
        self.obs = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        self.actions = torch.as_tensor(np.asarray(actions, dtype=np.float32))
        if len(self.obs) != len(self.actions):
            raise ValueError(f"obs and actions: {len(self.obs)} and {len(self.actions)} rows")
        self.k, self.critic, self.actor, self.chunk = k, critic, actor, chunk
        if actor is not None:
            actor.eval()

    @torch.no_grad()
    def candidates(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The neighbours' indices (B, k), nearest first, and the candidate actions
        (B, k [+ 1], A): theirs, then the actor's own if there is an actor."""
        _, index = nearest(obs, self.obs, self.k, self.chunk)
        cands = self.actions[index]
        if self.actor is not None:
            cands = torch.cat([cands, self.actor(obs)[:, None]], 1)
        return index, cands

    @torch.no_grad()
    def select(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Actions (B, A) for states (B, O), the chosen candidate's position (B,: ``k`` is the
        actor's action) and the neighbours' indices (B, k) in the data."""
        states = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        index, cands = self.candidates(states)
        if self.critic is None:
            choice = torch.zeros(len(states), dtype=torch.long)
        else:
            choice = best_candidate(self.critic, states, cands)
        action = cands[torch.arange(len(states)), choice]
        return action.numpy(), choice.numpy(), index.numpy()


def min_q(twin: torch.nn.Module) -> Critic:
    """The critic min_k Q_k(s, a) of a :class:`TwinQ` (IQL's value target's Q)."""
    return _MinQ(twin)


class _MinQ:
    """A picklable min over a :class:`TwinQ`'s heads."""

    def __init__(self, twin: torch.nn.Module) -> None:
        self.twin = twin

    def __call__(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.twin(obs, act).min(0).values
