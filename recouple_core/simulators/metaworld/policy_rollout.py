"""Seeded evaluation rollouts of a trained policy in Meta-World (docs/offline_rl.md).

The policy sees what it was trained on: by default what the play data holds, the observation
with the goal slots (36:39) zeroed; a policy trained with ``observation="goal-visible"`` (its
checkpoint's ``observation`` entry, :mod:`recouple_core.simulators.metaworld.goals`) sees the
goal. An episode runs up to 500 steps and counts as a success if ``info["success"]`` is reached at
any step (it then stops). Episode ``i`` of an evaluation with seed ``s`` is initialised from a
seed derived from (s, i), so the result does not depend on the number of worker processes.
Workers are spawned (torch is loaded in the parent) and each loads the policy once.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from recouple_core.policy.checkpoint import Policy, load_policy, save_policy
from recouple_core.policy.networks import DeterministicActor
from recouple_core.simulators.evaluation import (
    EvalResult,
    episode_seeds,
    map_with_policy,
    worker_policy,
)
from recouple_core.simulators.metaworld.episode import (
    ACT_DIM,
    GOAL_SLICE,
    MAX_STEPS,
    _quiet,
    make_env,
)
from recouple_core.simulators.metaworld.goals import check_observation
from recouple_core.simulators.metaworld.tasks import task_spec

OBS_DIM = 39


def rollout(
    act: Callable[[np.ndarray], np.ndarray],
    task: str,
    seed: int,
    max_steps: int = MAX_STEPS,
    observation: str = "goal-hidden",
) -> tuple[bool, float]:
    """One episode in ``task`` initialised by ``seed``: (success, return).

    Args:
        act: Maps a (39,) float32 observation to a (4,) action.
        task: Short task name.
        seed: Initialisation seed.
        max_steps: Step limit.
        observation: ``goal-hidden`` (goal slots zeroed) or ``goal-visible``.
    """
    hide_goal = check_observation(observation) == "goal-hidden"
    env = make_env(task, seed)
    try:
        obs, _ = env.reset()
        total = 0.0
        with _quiet():
            for _ in range(max_steps):
                seen = np.asarray(obs, dtype=np.float32).copy()
                if hide_goal:
                    seen[GOAL_SLICE] = 0.0
                obs, reward, _, _, info = env.step(np.clip(act(seen), -1.0, 1.0))
                total += float(reward)
                if info["success"]:
                    return True, total
        return False, total
    finally:
        env.close()


def policy_observation(policy: Policy) -> str:
    """The observation a policy checkpoint was trained on (``goal-hidden`` if it says none)."""
    return check_observation(str(policy.config.get("observation", "goal-hidden")))


def _run(job: tuple[str, int, int, str]) -> tuple[bool, float]:
    task, seed, max_steps, observation = job
    return rollout(worker_policy().act, task, seed, max_steps, observation)


def evaluate_policy(
    path: str | Path,
    task: str,
    *,
    episodes: int = 20,
    seed: int = 0,
    workers: int = 2,
    max_steps: int = MAX_STEPS,
    observation: str | None = None,
) -> EvalResult:
    """Success rate of the policy checkpoint at ``path`` over ``episodes`` seeded episodes.

    Args:
        path: A directory written by :func:`recouple_core.policy.save_policy`.
        task: Short Meta-World task name ("pick-place", ...).
        episodes: Number of episodes E.
        seed: Evaluation seed (episode seeds derive from it).
        workers: Processes rolling out episodes (1: in this process).
        max_steps: Step limit per episode.
        observation: What the policy sees (default: its checkpoint's ``observation``).

    Raises:
        ValueError: For an unknown task or observation, or a policy not of Meta-World's
            widths (39 → 4).
    """
    task_spec(task)
    policy = load_policy(path)
    observation = check_observation(observation or policy_observation(policy))
    actor = policy.actor
    if (actor.obs_dim, actor.act_dim) != (OBS_DIM, ACT_DIM):
        raise ValueError(
            f"{path}: the policy maps {actor.obs_dim} → {actor.act_dim}, Meta-World needs "
            f"{OBS_DIM} → {ACT_DIM}"
        )
    start = time.time()
    seeds = episode_seeds(seed, episodes)
    jobs = [(task, int(s), max_steps, observation) for s in seeds]
    outcomes = map_with_policy(path, _run, jobs, workers)
    return EvalResult(
        successes=np.array([ok for ok, _ in outcomes]),
        returns=np.array([ret for _, ret in outcomes]),
        seeds=seeds,
        wall_s=time.time() - start,
    )


def metaworld_evaluator(
    task: str,
    scratch: str | Path,
    *,
    episodes: int = 20,
    seed: int = 0,
    workers: int = 2,
    observation: str = "goal-hidden",
    max_steps: int = MAX_STEPS,
) -> Callable[[DeterministicActor], dict[str, float]]:
    """An ``evaluate`` for :class:`recouple_core.policy.training.PeriodicEvaluation`.

    Each call writes the actor to the checkpoint directory ``scratch`` (replaced each time)
    and runs :func:`evaluate_policy` on the same seeded episodes, so the points of a learning
    curve differ only by the policy.

    Returns:
        A function of the actor giving ``success_rate`` and ``mean_return``.
    """
    task_spec(task)
    check_observation(observation)

    def evaluate(actor: DeterministicActor) -> dict[str, float]:
        path = save_policy(scratch, actor, algorithm="snapshot", extra={"observation": observation})
        result = evaluate_policy(
            path,
            task,
            episodes=episodes,
            seed=seed,
            workers=workers,
            max_steps=max_steps,
            observation=observation,
        )
        return {"success_rate": result.success_rate, "mean_return": float(result.returns.mean())}

    return evaluate
