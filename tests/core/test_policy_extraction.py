"""IQL's actor extraction: the release's AWR (the default, unchanged) and binary advantage
filtering (CRR's indicator), against hand-computed values."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import torch

from recouple_core.policy.config import IQLConfig
from recouple_core.policy.iql import IQL, train_iql
from recouple_core.policy.losses import actor_weights, awr_weights, filtered_weights
from recouple_core.policy.training import Batch
from recouple_core.seeding import seed_everything
from tests.core.test_policy import CHAIN, chain_data


def test_filtered_weights_by_hand() -> None:
    # Two of four kept (adv > 0; 0 itself is not), each weighing 4 / 2.
    adv = torch.tensor([0.5, -1.0, 0.0, 2.0])
    assert filtered_weights(adv).tolist() == [2.0, 0.0, 0.0, 2.0]
    # One of five: 5; all kept: 1 each; none kept: all 0 (no NaN).
    one = filtered_weights(torch.tensor([-3.0, -0.1, 1e-3, -2.0, -1.0]))
    assert one.tolist() == pytest.approx([0.0, 0.0, 5.0, 0.0, 0.0])
    assert filtered_weights(torch.tensor([0.1, 7.0, 3.0])).tolist() == [1.0, 1.0, 1.0]
    assert filtered_weights(torch.tensor([-1.0, 0.0])).tolist() == [0.0, 0.0]


def test_actor_weights_default_is_the_release_awr() -> None:
    adv = torch.tensor([0.0, 1.0, -1.0, 2.0])
    awr = actor_weights(adv, "awr", beta=3.0, max_weight=100.0)
    assert torch.equal(awr, awr_weights(adv, 3.0, 100.0))
    assert awr.tolist() == pytest.approx([1.0, math.exp(3.0), math.exp(-3.0), 100.0])
    # Filtering ignores β and the clip.
    filtered = actor_weights(adv, "filtered", beta=3.0, max_weight=1e-3)
    assert filtered.tolist() == [0.0, 2.0, 0.0, 2.0]
    # crr weighs as filtered does (its advantage differs: IQL computes it).
    assert torch.equal(actor_weights(adv, "crr", 3.0, 100.0), filtered)
    with pytest.raises(ValueError, match="unknown actor extraction"):
        actor_weights(adv, "softmax", 3.0, 100.0)


def test_config_default_validation_and_round_trip() -> None:
    assert IQLConfig().actor_extraction == "awr"
    config = IQLConfig(steps=5, hidden=(8,), actor_extraction="filtered")
    assert IQLConfig.from_dict(config.to_dict()) == config
    # A checkpoint's config from before the option loads as the release's AWR.
    old = {k: v for k, v in IQLConfig().to_dict().items() if k != "actor_extraction"}
    assert IQLConfig.from_dict(old).actor_extraction == "awr"
    assert IQLConfig(actor_extraction="crr").actor_extraction == "crr"
    with pytest.raises(ValueError, match="actor_extraction must be one of awr, filtered, crr"):
        IQLConfig(actor_extraction="softmax")


def test_filtered_actor_loss_is_the_mean_error_of_the_kept_actions(
    rng: np.random.Generator,
) -> None:
    seed_everything(0)
    learner = IQL(3, 2, IQLConfig(steps=10, hidden=(8,), dropout=0.0, actor_extraction="filtered"))
    obs = torch.as_tensor(rng.normal(size=(6, 3)), dtype=torch.float32)
    actions = torch.as_tensor(rng.uniform(-1, 1, size=(6, 2)), dtype=torch.float32)
    batch = Batch(obs, actions, torch.zeros(6), obs)
    advantage = torch.tensor([0.3, -0.2, 5.0, -4.0, 0.0, 0.01])  # rows 0, 2, 5 kept
    with torch.no_grad():
        error = (learner.actor(obs) - actions).square().sum(-1)
    loss, weights = learner._update_actor(batch, advantage)
    assert weights.tolist() == [2.0, 0.0, 2.0, 0.0, 0.0, 2.0]
    assert float(loss) == pytest.approx(float(error[[0, 2, 5]].mean()), rel=1e-6)


def test_default_extraction_trains_exactly_as_before(rng: np.random.Generator) -> None:
    data = chain_data(rng, n=64)
    runs = []
    common: dict[str, Any] = {"steps": 5, "hidden": (8,), "batch_size": 16}
    for config in (IQLConfig(**common), IQLConfig(**common, actor_extraction="awr")):
        seed_everything(0)
        learner, _ = train_iql(data, config, np.random.default_rng(1), progress=False)
        runs.append(learner.actor.state_dict())
    for key, value in runs[0].items():
        assert torch.equal(value, runs[1][key]), key


@pytest.mark.parametrize("extraction", ["filtered", "crr"])
def test_selecting_iql_finds_the_optimal_action_on_the_chain(
    rng: np.random.Generator, extraction: str
) -> None:
    seed_everything(0)
    data = chain_data(rng)
    fast: dict[str, Any] = {"hidden": (32, 32), "batch_size": 128, "lr": 3e-3}
    config = IQLConfig(steps=400, discount=0.7, polyak=0.1, actor_extraction=extraction, **fast)
    iql, _ = train_iql(data, config, rng, progress=False)
    with torch.no_grad():
        actions = iql.actor(torch.eye(CHAIN))[:, 0]
    assert (actions > 0.05).all(), actions


class _FirstActionQ(torch.nn.Module):
    """Both heads Q(s, a) = a₀: the data's action is kept where a₀ > π(s)₀."""

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return actions[:, 0].expand(2, -1)


def test_crr_actor_keeps_the_actions_rated_above_the_actors_own(
    rng: np.random.Generator,
) -> None:
    seed_everything(0)
    learner = IQL(3, 2, IQLConfig(steps=10, hidden=(8,), dropout=0.0, actor_extraction="crr"))
    learner.q_target = _FirstActionQ()  # type: ignore[assignment]
    obs = torch.as_tensor(rng.normal(size=(8, 3)), dtype=torch.float32)
    actions = torch.as_tensor(rng.uniform(-1, 1, size=(8, 2)), dtype=torch.float32)
    batch = Batch(obs, actions, torch.zeros(8), obs)
    with torch.no_grad():
        policy = learner.actor(obs)
        error = (policy - actions).square().sum(-1)
    kept = actions[:, 0] > policy[:, 0]
    assert 0 < int(kept.sum()) < 8
    # The advantage passed in (Q̄ − V) is ignored: the baseline is the actor's own action.
    loss, weights = learner._update_actor(batch, torch.full((8,), -1.0), actions[:, 0])
    expected = kept.float() * 8 / int(kept.sum())
    torch.testing.assert_close(weights, expected)
    assert float(loss) == pytest.approx(float(error[kept].mean()), rel=1e-6)
    with pytest.raises(ValueError, match="needs target_q"):
        learner._update_actor(batch, torch.zeros(8))
