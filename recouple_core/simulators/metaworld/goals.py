"""What a downstream policy observes: the goal hidden (as the reward data) or visible.

The reward models always see the observation with the goal slots (36:39) zeroed (docs/benchmarks.md
§2). A policy trained on the play data is a separate choice (docs/offline_rl.md):

- ``goal-hidden``: the play data's observations as stored, goal slots zeroed. A policy cannot
  know where to place the puck, so its success is capped near the goal-blind expert's.
- ``goal-visible``: the goal slots hold the episode's goal, as in Meta-World's full observation.
  The stored episodes do not keep the goal, but an episode's goal is fixed by its seed: a reset
  of ``make_env(task, seed)`` reproduces the episode's initialisation, whose goal is read from
  the observation (:func:`episode_goals`; the object position is checked against the stored
  first observation, so a mismatch cannot pass silently).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from recouple_core.simulators.metaworld.episode import GOAL_SLICE, Episode, make_env, reseed

OBSERVATIONS = ("goal-hidden", "goal-visible")
"""The policy observations :func:`policy_episodes` and the evaluation rollouts know."""


def check_observation(observation: str) -> str:
    """``observation`` if known.

    Raises:
        ValueError: Naming the known observations.
    """
    if observation not in OBSERVATIONS:
        raise ValueError(f"observation: expected one of {OBSERVATIONS}, got {observation!r}")
    return observation


def episode_goals(episodes: Sequence[Episode], task: str) -> np.ndarray:
    """(E, 3) float32 goal of every episode of ``task``, from a seeded reset of its simulator.

    Raises:
        ValueError: If a reset does not reproduce an episode's first observation (outside the
            goal slots), i.e. the episode's seed no longer determines its initialisation.
    """
    env = make_env(task, 0)
    goals = np.empty((len(episodes), 3), dtype=np.float32)
    try:
        for i, ep in enumerate(episodes):
            reseed(env, ep.seed)
            obs = np.asarray(env.reset()[0], dtype=np.float32)
            seen = obs.copy()
            seen[GOAL_SLICE] = 0.0
            if not np.allclose(seen, ep.obs[0], atol=1e-5):
                raise ValueError(
                    f"episode {i} (seed {ep.seed}): a seeded reset does not reproduce its first "
                    "observation, so its goal cannot be recovered"
                )
            goals[i] = obs[GOAL_SLICE]
    finally:
        env.close()
    return goals


def policy_episodes(episodes: Sequence[Episode], task: str, observation: str) -> list[Episode]:
    """The episodes as a policy of ``observation`` sees them (goal slots filled or zeroed)."""
    if check_observation(observation) == "goal-hidden":
        return list(episodes)
    out = []
    for ep, goal in zip(episodes, episode_goals(episodes, task), strict=True):
        obs = ep.obs.copy()
        obs[:, GOAL_SLICE] = goal
        out.append(replace(ep, obs=obs))
    return out
