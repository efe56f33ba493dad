"""``recouple_core.policy.mixture``: the mixture's likelihood against torch.distributions, its
fit keeping two modes apart where MSE BC averages them, and the mode selector's choices."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from torch import distributions as D

from recouple_core.offline.transitions import TransitionData
from recouple_core.policy.bc import train_bc
from recouple_core.policy.config import BCConfig
from recouple_core.policy.mixture import MixtureActor, ModeSelector, train_mixture_bc


def test_log_prob_is_the_mixtures_density() -> None:
    torch.manual_seed(0)
    actor = MixtureActor(3, 2, (16,), components=4)
    obs, act = torch.randn(6, 3), torch.rand(6, 2) * 2 - 1
    log_w, mean, log_std = actor(obs)
    assert log_w.shape == (6, 4) and mean.shape == log_std.shape == (6, 4, 2)
    assert torch.allclose(log_w.exp().sum(-1), torch.ones(6))
    reference = D.MixtureSameFamily(
        D.Categorical(logits=log_w), D.Independent(D.Normal(mean, log_std.exp()), 1)
    )
    assert torch.allclose(actor.log_prob(obs, act), reference.log_prob(act), atol=1e-5)


def test_components_must_be_positive() -> None:
    with pytest.raises(ValueError, match="components"):
        MixtureActor(3, 2, (16,), components=0)


def two_modes(n: int = 2000) -> TransitionData:
    """One state region, two behaviours: 70 % of the actions at +0.8, 30 % at −0.6 (1-d)."""
    rng = np.random.default_rng(0)
    obs = rng.uniform(-0.1, 0.1, size=(n, 2)).astype(np.float32)
    actions = np.where(rng.random(n) < 0.7, 0.8, -0.6)[:, None] + rng.normal(0, 0.02, (n, 1))
    return TransitionData(obs, actions, np.zeros(n), obs, np.arange(n) // 50)


def test_the_mixture_keeps_both_modes_where_mse_bc_averages_them() -> None:
    data, config = two_modes(), BCConfig(steps=1500, batch_size=256, hidden=(32, 32), lr=3e-3)
    torch.manual_seed(0)
    mixture, _ = train_mixture_bc(data, config, 3, np.random.default_rng(0), progress=False)
    torch.manual_seed(0)
    bc, _ = train_bc(data, config, np.random.default_rng(0), progress=False)
    state = np.zeros((1, 2), np.float32)
    # MSE BC lands between the modes (near their mean, 0.38), on neither.
    assert abs(float(bc.actor(torch.as_tensor(state)).detach()[0, 0]) - 0.38) < 0.1
    # The mixture's most probable mean is the majority's mode, and the critic can reach the other.
    assert ModeSelector(mixture.actor).act(state[0]) == pytest.approx([0.8], abs=0.05)
    prefers_negative = ModeSelector(mixture.actor, critic=lambda s, a: -a[:, 0])
    action, choice, top = prefers_negative.select(state)
    assert action[0] == pytest.approx([-0.6], abs=0.05)
    assert choice[0] != top[0]


def test_the_selector_pickles_and_acts_in_batches() -> None:
    torch.manual_seed(0)
    selector = ModeSelector(MixtureActor(2, 1, (8,), components=2), critic=None)
    clone = pickle.loads(pickle.dumps(selector))
    states = np.random.default_rng(1).normal(size=(4, 2)).astype(np.float32)
    assert clone.act(states) == pytest.approx(selector.act(states))
    assert selector.act(states).shape == (4, 1)
