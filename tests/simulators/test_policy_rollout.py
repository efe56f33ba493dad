"""Seeded evaluation rollouts of policies in Meta-World."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from recouple_core.offline.transitions import TransitionData
from recouple_core.policy.bc import train_bc
from recouple_core.policy.checkpoint import load_policy, save_policy
from recouple_core.policy.config import BCConfig
from recouple_core.policy.networks import DeterministicActor
from recouple_core.policy.training import PeriodicEvaluation
from recouple_core.seeding import seed_everything
from recouple_core.simulators.metaworld.episode import collect_episode, make_env
from recouple_core.simulators.metaworld.goals import episode_goals, policy_episodes
from recouple_core.simulators.metaworld.policy_rollout import (
    episode_seeds,
    evaluate_policy,
    metaworld_evaluator,
    policy_observation,
    rollout,
)

pytestmark = pytest.mark.sim


def test_the_policy_sees_the_goal_hidden() -> None:
    seen: list[np.ndarray] = []

    def act(obs: np.ndarray) -> np.ndarray:
        seen.append(obs)
        return np.full(4, 0.3, np.float32)

    success, _ = rollout(act, "pick-place", seed=5, max_steps=6)
    assert not success and len(seen) == 6
    assert all(o.shape == (39,) and o.dtype == np.float32 for o in seen)
    assert all(np.all(o[36:39] == 0.0) for o in seen)
    assert not np.array_equal(seen[0], seen[-1])  # the arm moved


def test_evaluation_is_seeded_and_independent_of_workers(tmp_path: Path) -> None:
    seed_everything(0)
    path = save_policy(tmp_path / "p", DeterministicActor(39, 4, (16,)), algorithm="bc", extra={})
    one = evaluate_policy(path, "pick-place", episodes=2, seed=3, workers=1, max_steps=15)
    two = evaluate_policy(path, "pick-place", episodes=2, seed=3, workers=2, max_steps=15)
    np.testing.assert_array_equal(one.returns, two.returns)
    np.testing.assert_array_equal(one.seeds, episode_seeds(3, 2))
    assert one.returns[0] != one.returns[1]  # two different initialisations
    other = evaluate_policy(path, "pick-place", episodes=2, seed=4, workers=1, max_steps=15)
    assert not np.array_equal(other.returns, one.returns)
    assert one.success_rate == 0.0 and one.successes.shape == (2,)


def test_a_goal_visible_policy_sees_the_episode_goal() -> None:
    seen: list[np.ndarray] = []

    def act(obs: np.ndarray) -> np.ndarray:
        seen.append(obs)
        return np.zeros(4, np.float32)

    rollout(act, "pick-place", seed=5, max_steps=3, observation="goal-visible")
    env = make_env("pick-place", 5)
    goal = np.asarray(env.reset()[0][36:39], np.float32)
    env.close()
    assert np.any(goal != 0) and all(np.array_equal(o[36:39], goal) for o in seen)
    with pytest.raises(ValueError, match="observation: expected one of"):
        rollout(act, "pick-place", seed=5, max_steps=3, observation="full")


def test_episode_goals_are_the_recorded_goals_and_a_wrong_seed_is_caught() -> None:
    episodes = [
        collect_episode("pick-place", policy=p, seed=s, record_states=True, max_steps=8)
        for p, s in (("expert", 11), ("other-init", 12), ("random", 13), ("sibling", 14))
    ]
    goals = episode_goals(episodes, "pick-place")
    recorded = np.array([ep.states[0, 38:41] for ep in episodes])  # the goal site's position
    np.testing.assert_allclose(goals, recorded, atol=1e-6)
    assert len({tuple(g) for g in goals.tolist()}) == 4  # four different goals
    visible = policy_episodes(episodes, "pick-place", "goal-visible")
    for ep, vis, goal in zip(episodes, visible, goals, strict=True):
        assert np.all(ep.obs[:, 36:39] == 0)  # the stored episodes are left as they are
        np.testing.assert_array_equal(vis.obs[:, 36:39], np.broadcast_to(goal, (len(ep), 3)))
        np.testing.assert_array_equal(vis.obs[:, :36], ep.obs[:, :36])
    assert policy_episodes(episodes, "pick-place", "goal-hidden") == episodes
    with pytest.raises(ValueError, match="does not reproduce its first observation"):
        episode_goals([replace(episodes[0], seed=99)], "pick-place")


def test_a_checkpoint_says_what_its_policy_observes(tmp_path: Path) -> None:
    seed_everything(0)
    actor = DeterministicActor(39, 4, (16,))
    hidden = save_policy(tmp_path / "h", actor, algorithm="bc", extra={})
    visible = save_policy(
        tmp_path / "v", actor, algorithm="bc", extra={"observation": "goal-visible"}
    )
    assert policy_observation(load_policy(hidden)) == "goal-hidden"
    assert policy_observation(load_policy(visible)) == "goal-visible"
    # Same episodes, same weights: only what the policy sees differs, so the returns do.
    a = evaluate_policy(hidden, "pick-place", episodes=2, seed=3, workers=1, max_steps=15)
    b = evaluate_policy(visible, "pick-place", episodes=2, seed=3, workers=1, max_steps=15)
    assert not np.array_equal(a.returns, b.returns)
    c = evaluate_policy(
        hidden,
        "pick-place",
        episodes=2,
        seed=3,
        workers=1,
        max_steps=15,
        observation="goal-visible",
    )
    np.testing.assert_array_equal(b.returns, c.returns)


def test_periodic_metaworld_evaluation_of_a_training_run(tmp_path: Path) -> None:
    rng = seed_everything(0)
    obs = rng.normal(size=(40, 39)).astype(np.float32)
    data = TransitionData(obs, rng.uniform(-1, 1, (40, 4)), rng.random(40), obs, np.arange(40))
    evaluate = metaworld_evaluator(
        "pick-place", tmp_path / "snap", episodes=2, seed=3, workers=1, max_steps=10
    )
    evaluation = PeriodicEvaluation(2, evaluate)
    learner, _ = train_bc(
        data, BCConfig(steps=4, hidden=(8,)), rng, progress=False, evaluation=evaluation
    )
    assert [r["step"] for r in evaluation.records] == [2.0, 4.0]
    final = save_policy(tmp_path / "final", learner.actor, algorithm="bc", extra={})
    again = evaluate_policy(final, "pick-place", episodes=2, seed=3, workers=1, max_steps=10)
    assert evaluation.records[-1]["mean_return"] == pytest.approx(float(again.returns.mean()))
    assert evaluation.records[0]["mean_return"] != evaluation.records[-1]["mean_return"]
