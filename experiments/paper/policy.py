"""Offline RL on Meta-World play data: the pieces the policy table and bench/policy_metaworld.py
share (docs/offline_rl.md).

- :func:`play_transitions`: a task's play segments of the Meta-World suite (4000 × T = 32, the
  suite's own draw) as transitions with the environment reward min-max normalised to [0, 1],
  for a policy observing the goal hidden or visible;
- :func:`train_policy`: IQL or BC at a :class:`PolicyBudget`, the final policy evaluated on
  seeded episodes (optionally a learning curve every ``eval_every`` updates, selecting nothing);
- :func:`expert_success`: the scripted expert's success on the same evaluation episodes, told
  the goal (sighted) or only the goal range's centre (blind): ceilings of the two observations.

Evaluation seeds are ``EVAL_SEED + training seed`` (1000, 1001, ...): apart from the
collection's seeds, and the same for every method, so methods are compared on the same episodes.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from recouple_core.offline.relabel import minmax_normalise
from recouple_core.offline.transitions import TransitionData
from recouple_core.policy.bc import train_bc
from recouple_core.policy.checkpoint import save_policy
from recouple_core.policy.config import BCConfig, IQLConfig
from recouple_core.policy.iql import train_iql
from recouple_core.policy.training import PeriodicEvaluation
from recouple_core.seeding import seed_everything

EVAL_SEED = 1000


@dataclass(frozen=True)
class PolicyBudget:
    """Offline RL budget of a profile.

    Attributes:
        steps: IQL and BC updates.
        hidden: Hidden widths of every network.
        episodes: Evaluation episodes per policy (and per curve point).
        eval_every: Updates between curve points (0: the final policy only).
        max_steps: Step limit of an evaluation episode (Meta-World: 500).
        description: What the profile cuts, for the report.
    """

    steps: int
    hidden: tuple[int, ...]
    episodes: int
    eval_every: int
    max_steps: int
    description: str


POLICY_BUDGETS = {
    "tiny": PolicyBudget(
        4, (16, 16), 2, 2, 20, "tiny: 4 updates, [16, 16], 2 episodes of 20 steps (a smoke test)"
    ),
    "quick": PolicyBudget(
        40_000,
        (128, 128),
        20,
        0,
        500,
        "quick: 40k IQL/BC updates (the release: 250k), [128, 128] networks (the release: "
        "[512, 512]), 20 episodes of 500 steps on the final policy",
    ),
    "paper": PolicyBudget(
        250_000,
        (512, 512),
        20,
        2000,
        500,
        "paper: the release's 250k updates, [512, 512], 20 episodes every 2000 updates "
        "(the final policy reported)",
    ),
}


MANISKILL_POLICY_BUDGETS = {
    "tiny": PolicyBudget(
        4, (16, 16), 2, 2, 10, "tiny: 4 updates, [16, 16], 2 episodes of 10 steps (a smoke test)"
    ),
    "quick": PolicyBudget(
        20_000,
        (128, 128),
        20,
        0,
        50,
        "quick: 20k IQL/BC updates (the release: 150k), [128, 128] networks (the release: "
        "[512, 512]), 20 episodes of 50 steps on the final policy",
    ),
    "paper": PolicyBudget(
        150_000,
        (512, 512),
        20,
        2000,
        50,
        "paper: the release's 150k updates, [512, 512], 20 episodes every 2000 updates "
        "(the final policy reported)",
    ),
}
"""The ManiSkill policy table's budgets (episodes of 50 steps, as the suite's)."""


def play_transitions(
    episodes: Sequence[Any],
    task: str,
    *,
    segments: int,
    suite_seed: int,
    observation: str = "goal-hidden",
) -> TransitionData:
    """``task``'s play segments as transitions, the environment reward min-max normalised.

    The segments are drawn from the task's training ``episodes`` as the Meta-World suite
    draws its play segments (``suite.play_rng``), so they are the suite's own.

    Args:
        episodes: The task's training episodes (``suite.episodes[(task, "train")]``, or
            :func:`task_episodes`).
        task: Short task name.
        segments: Play segments to draw (the suite: 4000).
        suite_seed: The suite seed the episodes were collected with.
        observation: ``goal-hidden`` (as the episodes are stored) or ``goal-visible`` (goal
            slots filled with each episode's goal).
    """
    from recouple_core.simulators.metaworld.goals import policy_episodes
    from recouple_core.simulators.metaworld.pairs import play_segments
    from recouple_core.simulators.metaworld.suite import play_rng
    from recouple_core.simulators.metaworld.tasks import task_spec

    seen = policy_episodes(episodes, task, observation)
    play = play_segments(seen, segments, play_rng(suite_seed, task))
    composition = dict(zip(*np.unique(play.policy, return_counts=True), strict=True))
    data = TransitionData.from_segments(
        play.obs,
        play.actions,
        play.next_obs,
        play.rewards,
        task_text=task_spec(task).text,
        meta={
            "task": task,
            "suite_seed": suite_seed,
            "segments": len(play),
            "segment_length": int(play.obs.shape[1]),
            "composition": {str(k): int(v) for k, v in composition.items()},
            "observation": observation,
        },
    )
    return data.with_rewards(minmax_normalise(data.env_rewards), reward="environment, min-max")


def task_episodes(cache_dir: Path, task: str, suite_seed: int, *, workers: int = 2) -> list[Any]:
    """``task``'s training episodes at the paper's counts, cached in ``cache_dir``.

    The same episodes as the Meta-World suite's (every episode's seed derives from the suite
    seed, the task, the split and its index), without collecting the other tasks: for a
    one-task check (bench/policy_metaworld.py).
    """
    from recouple_core.simulators.metaworld.collection import collect_jobs, plan_jobs
    from recouple_core.simulators.metaworld.store import load_episodes, save_episodes
    from recouple_core.simulators.metaworld.suite import PROFILES

    path = cache_dir / f"{task}-train-seed{suite_seed}.npz"
    if path.is_file():
        return load_episodes(path, task)
    jobs = plan_jobs([task], {"train": PROFILES["paper"].train}, suite_seed)
    episodes = collect_jobs(jobs, workers=workers)[0][(task, "train")]
    save_episodes(path, episodes)
    return episodes


def train_policy(
    data: TransitionData,
    algo: str,
    seed: int,
    budget: PolicyBudget,
    out: Path,
    *,
    task: str,
    workers: int = 2,
    progress: bool = False,
    suite: str = "metaworld",
    eval_seed: int | None = None,
    overrides: dict[str, Any] | None = None,
    inspect: Callable[[Any], dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Train one policy of ``algo`` (``iql`` or ``bc``) on ``data``, save it to ``out`` and
    evaluate the final policy on ``budget.episodes`` episodes seeded ``eval_seed`` (default
    ``EVAL_SEED + seed``, the tables' episodes; a diagnosis uses other ones). A diagnosis may
    also change the config (``overrides``: fields of :class:`IQLConfig` or :class:`BCConfig`)
    and read the trained learner (``inspect``: its returned entries join the result).

    ``suite`` says where: ``metaworld`` (``task`` there, the observation the data records) or
    ``maniskill`` (the colour-swapped ``task``, :mod:`recouple_core.simulators.maniskill.play`).

    Returns:
        ``algo, seed, success, mean_return, train_s, eval_s`` and ``curve`` (the periodic
        evaluations, empty when ``budget.eval_every`` is 0; their last point is the final
        policy, which is then not evaluated a second time; ``train_s`` includes the curve's
        evaluations).
    """
    observation = str(data.meta.get("observation", "goal-hidden"))
    eval_seed = EVAL_SEED + seed if eval_seed is None else eval_seed
    evaluate_final, evaluator = _evaluation(suite, task, budget, eval_seed, workers, observation)
    evaluation = None
    if budget.eval_every:
        evaluate = evaluator(out.parent / f".{out.name}-snapshot")
        evaluation = PeriodicEvaluation(budget.eval_every, evaluate, echo=progress)
    learner, path, train_s = fit_policy(
        data, algo, seed, budget, out, progress=progress, evaluation=evaluation, overrides=overrides
    )
    curve = evaluation.records if evaluation is not None else []
    if curve and curve[-1]["step"] == budget.steps:
        # The curve's last point is this policy on the same episodes: no second evaluation.
        final, eval_s = curve[-1], 0.0
    else:
        result = evaluate_final(path)
        final = {"success_rate": result.success_rate, "mean_return": float(result.returns.mean())}
        eval_s = result.wall_s
    return {
        "algo": algo,
        "seed": seed,
        "success": final["success_rate"],
        "mean_return": final["mean_return"],
        "train_s": round(train_s, 1),
        "eval_s": round(eval_s, 1),
        "curve": curve,
        **(inspect(learner) if inspect is not None else {}),
    }


def fit_policy(
    data: TransitionData,
    algo: str,
    seed: int,
    budget: PolicyBudget,
    out: Path,
    *,
    device: str = "cpu",
    progress: bool = False,
    evaluation: PeriodicEvaluation | None = None,
    overrides: dict[str, Any] | None = None,
) -> tuple[Any, Path, float]:
    """Train one policy of ``algo`` on ``data`` from ``seed`` and save its actor to ``out``.

    :func:`train_policy`'s seeding, configuration and checkpoint without its evaluation, so
    that a policy can be trained where no simulator is (the device kit's policy jobs).

    Args:
        data: The transitions, their reward column the one the learner uses.
        algo: ``iql`` or ``bc``.
        seed: Training seed.
        budget: Updates (``steps``) and hidden widths of the networks.
        out: The checkpoint directory (replaced).
        device: Torch device of the learner (unless ``overrides`` names one).
        progress: Show a progress bar.
        evaluation: Periodic evaluation of the actor (its records join the checkpoint).
        overrides: Fields of :class:`IQLConfig` or :class:`BCConfig` to change.

    Returns:
        The trained learner, the checkpoint's path and the training seconds.

    Raises:
        ValueError: ``algo`` is neither ``iql`` nor ``bc``.
    """
    observation = str(data.meta.get("observation", "goal-hidden"))
    fields = {"device": device, **(overrides or {})}
    rng = seed_everything(seed)
    start = time.time()
    config: IQLConfig | BCConfig
    learner: Any
    if algo == "iql":
        config = IQLConfig(steps=budget.steps, hidden=budget.hidden, **fields)
        learner, history = train_iql(data, config, rng, progress=progress, evaluation=evaluation)
    elif algo == "bc":
        config = BCConfig(steps=budget.steps, hidden=budget.hidden, **fields)
        learner, history = train_bc(data, config, rng, progress=progress, evaluation=evaluation)
    else:
        raise ValueError(f"algo: expected 'iql' or 'bc', got {algo!r}")
    train_s = time.time() - start
    path = save_policy(
        out,
        learner.actor,
        algorithm=algo,
        extra={
            "train": config.to_dict(),
            "seed": seed,
            "observation": observation,
            "data": {"meta": dict(data.meta), "n_transitions": data.n_transitions},
            "history": history,
            "evaluations": evaluation.records if evaluation is not None else [],
        },
    )
    return learner, path, train_s


def _evaluation(
    suite: str, task: str, budget: PolicyBudget, seed: int, workers: int, observation: str
) -> tuple[Callable[[Path], Any], Callable[[Path], Callable[[Any], dict[str, float]]]]:
    """The suite's final evaluation of a checkpoint, and its periodic evaluator's factory (of
    the scratch directory), both on ``budget.episodes`` episodes seeded ``seed``."""
    common: dict[str, Any] = {"episodes": budget.episodes, "seed": seed, "workers": workers}
    common["max_steps"] = budget.max_steps
    if suite == "metaworld":
        from recouple_core.simulators.metaworld import policy_rollout as metaworld

        return (
            lambda path: metaworld.evaluate_policy(path, task, **common),
            lambda scratch: metaworld.metaworld_evaluator(
                task, scratch, observation=observation, **common
            ),
        )
    if suite == "maniskill":
        from recouple_core.simulators.maniskill import play as maniskill

        return (
            lambda path: maniskill.evaluate_policy(path, task, **common),
            lambda scratch: maniskill.maniskill_evaluator(task, scratch, **common),
        )
    raise ValueError(f"suite: expected 'metaworld' or 'maniskill', got {suite!r}")


def expert_success(task: str, episodes: int, seed: int, *, sighted: bool) -> float:
    """Success of the noiseless scripted expert on the evaluation episodes seeded ``seed``.

    ``sighted``: the expert sees the goal (the ceiling of a goal-visible policy); otherwise it is
    told only the centre of the goal range (roughly the ceiling of a goal-blind policy).
    """
    from recouple_core.simulators.metaworld.episode import GOAL_SLICE, make_env, make_expert
    from recouple_core.simulators.metaworld.policy_rollout import episode_seeds, rollout

    expert = make_expert(task)
    probe = make_env(task, 0)
    centre = ((probe.goal_space.low + probe.goal_space.high) / 2).astype(np.float32)
    probe.close()

    def act(obs: np.ndarray) -> np.ndarray:
        seen = obs.copy()
        if not sighted:
            seen[GOAL_SLICE] = centre
        return np.asarray(expert.get_action(seen), np.float32)

    observation = "goal-visible" if sighted else "goal-hidden"
    outcomes = [
        rollout(act, task, int(s), observation=observation)[0]
        for s in episode_seeds(seed, episodes)
    ]
    return float(np.mean(outcomes))
