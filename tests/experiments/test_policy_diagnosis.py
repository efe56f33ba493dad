"""``bench/policy_maniskill_diagnosis.py``'s variants: which episodes each trains on, its IQL
settings, and the critic's table cells (no simulator: the play data are made up)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from recouple_core.offline.transitions import TransitionData

SCRIPT = Path(__file__).resolve().parents[2] / "bench" / "policy_maniskill_diagnosis.py"


@pytest.fixture(scope="module")
def diagnosis() -> ModuleType:
    spec = importlib.util.spec_from_file_location("policy_maniskill_diagnosis", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def play(returns: list[list[float]]) -> TransitionData:
    """Four sources of two 3-step episodes each; ``returns``: each episode's step rewards."""
    rewards = np.array(returns, dtype=np.float32)  # (8, 3)
    obs = np.arange(8 * 4 * 2, dtype=np.float32).reshape(8, 4, 2)
    data = TransitionData.from_segments(
        obs[:, :-1], np.zeros((8, 3, 1)), obs[:, 1:], rewards, task_text="t"
    )
    meta = {"composition": {"intended": 2, "other-cube": 2, "noisy": 2, "random": 2}}
    return TransitionData(
        data.obs, data.actions, data.rewards, data.next_obs, data.episode,
        env_rewards=data.rewards.copy(), task_text="t", meta=meta,
    )  # fmt: skip


def test_bc_top25_keeps_the_top_quarter_by_return_and_its_ties(diagnosis: ModuleType) -> None:
    # Returns 3, 2, 0, 0, 2, 1, 0, 0: the 75th percentile is 2, so the three at 2 or above.
    data = play([[1, 1, 1], [1, 1, 0], [0] * 3, [0] * 3, [0, 1, 1], [0, 0, 1], [0] * 3, [0] * 3])
    top = diagnosis.variant_data(data, "bc-top25")
    assert top.meta["episodes_kept"] == 3
    assert top.meta["episode_sources"] == ["intended", "intended", "noisy"]
    assert len(top.obs) == 9
    oracles = diagnosis.variant_data(data, "iql-env-oracles-crr")
    assert oracles.meta["episode_sources"] == ["intended"] * 2 + ["other-cube"] * 2
    assert diagnosis.variant_data(data, "iql-env-filtered") is data


def test_iql_overrides_of_the_selecting_variants(diagnosis: ModuleType) -> None:
    assert diagnosis.iql_overrides("iql-env", None) is None
    assert diagnosis.iql_overrides("bc-top25", 10.0) is None
    assert diagnosis.iql_overrides("iql-env-filtered", None) == {"actor_extraction": "filtered"}
    assert diagnosis.iql_overrides("iql-env-oracles-crr", 5.0) == {
        "actor_extraction": "crr",
        "beta": 5.0,
    }


def test_critic_cell_means_over_seeds_and_marks_what_a_run_lacks(diagnosis: ModuleType) -> None:
    runs = [
        {"adv_a": 0.1, "weight_a": 2.0, "positive_a": 0.5, "beatsuniform_a": 0.8},
        {"adv_a": 0.3, "weight_a": 1.0, "positive_a": 0.7, "beatsuniform_a": 0.6},
    ]
    assert diagnosis.critic_cell(runs, "a") == "0.20 / 1.5 / – / 0.60 / 0.70 / –"
    assert diagnosis.critic_cell(runs, "b") == "–"


def test_selection_stats_count_the_actor_and_the_picked_sources(diagnosis: ModuleType) -> None:
    sources = np.array(["a", "a", "b", "b"])
    index = np.array([[0, 2], [3, 1], [1, 0]])  # k = 2 neighbours per step, 3 steps
    choices = np.array([1, 2, 0])  # step 0: neighbour 2 (b); step 1: the actor; step 2: 1 (a)
    stats = diagnosis.selection_stats(choices, index, sources, 2)
    assert stats == {"picked_actor": 0.333, "picked_a": 0.5, "picked_b": 0.5, "picked_rank": 0.5}
    assert diagnosis.iql_overrides("iql-env-select", None) is None
    data = play([[0] * 3] * 8)
    assert diagnosis.variant_data(data, "knn-bc") is data
