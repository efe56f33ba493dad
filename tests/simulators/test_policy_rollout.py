"""Seeded evaluation rollouts of policies in Meta-World."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path

import numpy as np
import pytest

from recouple_core.policy.checkpoint import save_policy
from recouple_core.policy.networks import DeterministicActor
from recouple_core.seeding import seed_everything
from recouple_core.simulators.metaworld.policy_rollout import (
    episode_seeds,
    evaluate_policy,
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
