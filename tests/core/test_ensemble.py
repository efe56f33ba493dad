"""Bootstrap ensembles: seeded resamples, members that differ, scores and their spread."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from recouple_core.config import TrainConfig
from recouple_core.encoders.language import load_language_encoder
from recouple_core.inference import EnsembleScorer, RewardScorer
from recouple_core.testing import make_random_pairs
from recouple_core.training.ensemble import bootstrap_indices, fit_ensemble

ENC = load_language_encoder("hashing:16")


def _config(method: str = "recouple-ec", seed: int = 3) -> TrainConfig:
    return TrainConfig(
        method=method, max_updates=30, batch_size=16, seed=seed, eval_every=30, hidden=(16, 16)
    )


def test_bootstrap_indices_are_seeded_per_member() -> None:
    first = bootstrap_indices(50, 0, seed=7)
    assert first.shape == (50,) and first.min() >= 0 and first.max() < 50
    np.testing.assert_array_equal(first, bootstrap_indices(50, 0, seed=7))
    assert not np.array_equal(first, bootstrap_indices(50, 1, seed=7))
    assert not np.array_equal(first, bootstrap_indices(50, 0, seed=8))
    assert len(np.unique(first)) < 50  # drawn with replacement
    with pytest.raises(ValueError, match="n_pairs"):
        bootstrap_indices(0, 0, seed=0)


def _weights(model: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in model.parameters()])


def test_members_differ_and_the_ensemble_reproduces(rng: np.random.Generator) -> None:
    data = make_random_pairs(rng, 48)
    members = fit_ensemble(data, {}, _config(), ENC, 3)
    again = fit_ensemble(data, {}, _config(), ENC, 3)
    assert len(members) == 3
    for a, b in zip(members, again, strict=True):
        assert torch.equal(_weights(a), _weights(b))
    assert not torch.equal(_weights(members[0]), _weights(members[1]))


def test_ensemble_scores_are_each_members_scores(rng: np.random.Generator) -> None:
    data = make_random_pairs(rng, 32)
    members = fit_ensemble(data, {}, _config(), ENC, 2)
    obs, act = data.obs_a[:5], data.act_a[:5]
    task, reason = data.task_texts[0], "moves the block further"
    scores = EnsembleScorer(members, ENC).score(obs, act, task, reason)
    assert scores.returns.shape == (2, 5) and scores.aligned is not None
    for k, member in enumerate(members):
        one = RewardScorer(member, ENC).score(obs, act, task, reason)
        np.testing.assert_array_equal(scores.returns[k], one.returns)
        np.testing.assert_array_equal(scores.aligned[k], one.aligned)
    np.testing.assert_allclose(
        scores.std, np.abs(scores.returns[0] - scores.returns[1]) / 2, rtol=1e-5
    )
    assert EnsembleScorer(members, ENC).score(obs, act, task).aligned is None


def test_bad_ensembles_are_refused(rng: np.random.Generator) -> None:
    data = make_random_pairs(rng, 16)
    with pytest.raises(ValueError, match="ensemble_size"):
        fit_ensemble(data, {}, _config(), ENC, 0)
    with pytest.raises(ValueError, match="one model per task"):
        fit_ensemble(data, {}, _config("bt"), ENC, 2)
    with pytest.raises(ValueError, match="at least one member"):
        EnsembleScorer([], ENC)
