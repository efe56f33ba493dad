"""``recouple_core.policy.select``: the K nearest states' actions as candidates, the critic's
choice among them, and the nearest-neighbour control, on hand-made points."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from recouple_core.policy.networks import TwinQ
from recouple_core.policy.select import CandidateSelector, min_q, nearest

# Five states on a line and their 1-d actions; the query 0.9 is nearest to 1, then 0, then 2.
OBS = np.array([[0.0], [1.0], [2.0], [3.0], [10.0]], dtype=np.float32)
ACTIONS = np.array([[0.1], [0.2], [0.3], [0.4], [0.5]], dtype=np.float32)


def q_prefers(target: float):  # type: ignore[no-untyped-def]
    """A critic whose Q(s, a) = −|a − target| (the state ignored)."""
    return lambda obs, act: -(act[:, 0] - target).abs()


def test_nearest_in_chunks_matches_a_full_sort() -> None:
    rng = np.random.default_rng(0)
    points = torch.as_tensor(rng.normal(size=(103, 4)), dtype=torch.float32)
    queries = torch.as_tensor(rng.normal(size=(5, 4)), dtype=torch.float32)
    dist, index = nearest(queries, points, 7, chunk=10)
    full = torch.cdist(queries, points).argsort(1)[:, :7]
    assert torch.equal(index, full)
    assert torch.allclose(dist, torch.cdist(queries, points).gather(1, full))
    with pytest.raises(ValueError):
        nearest(queries, points, 104)


def test_candidates_are_the_k_nearest_states_actions_nearest_first() -> None:
    selector = CandidateSelector(OBS, ACTIONS, 3, chunk=2)
    index, cands = selector.candidates(torch.tensor([[0.9]]))
    assert index.tolist() == [[1, 0, 2]]
    assert cands[0, :, 0].tolist() == pytest.approx([0.2, 0.1, 0.3])


def test_without_a_critic_the_nearest_states_action() -> None:
    selector = CandidateSelector(OBS, ACTIONS, 3)
    assert selector.act(np.array([0.9])) == pytest.approx([0.2])
    assert selector.act(np.array([[2.8], [9.0]]))[:, 0] == pytest.approx([0.4, 0.5])


def test_the_critic_picks_its_best_candidate_among_the_k_nearest_only() -> None:
    # The critic likes 0.5 best, but state 10 is not among 0.9's 3 nearest: 0.3 is its best there.
    selector = CandidateSelector(OBS, ACTIONS, 3, critic=q_prefers(0.5))
    action, choice, index = selector.select(np.array([[0.9]]))
    assert action[0] == pytest.approx([0.3])
    assert choice.tolist() == [2] and index.tolist() == [[1, 0, 2]]
    # With all five, it takes 0.5.
    assert CandidateSelector(OBS, ACTIONS, 5, critic=q_prefers(0.5)).act(np.array([0.9])) == (
        pytest.approx([0.5])
    )


def test_the_actors_action_joins_the_candidates_last() -> None:
    actor = torch.nn.Linear(1, 1)
    with torch.no_grad():
        actor.weight.zero_()
        actor.bias.fill_(-0.7)
    selector = CandidateSelector(OBS, ACTIONS, 2, critic=q_prefers(-1.0), actor=actor)
    action, choice, _ = selector.select(np.array([[0.9]]))
    assert action[0] == pytest.approx([-0.7]) and choice.tolist() == [2]
    # A critic preferring 0.1 picks the data's action over the actor's.
    selector.critic = q_prefers(0.1)
    assert selector.select(np.array([[0.9]]))[1].tolist() == [1]


def test_min_q_is_the_heads_minimum_and_the_selector_pickles() -> None:
    torch.manual_seed(0)
    twin = TwinQ(1, 1, [8])
    obs, act = torch.tensor([[0.9], [2.0]]), torch.tensor([[0.1], [-0.3]])
    assert torch.equal(min_q(twin)(obs, act), twin(obs, act).min(0).values)
    selector = CandidateSelector(OBS, ACTIONS, 3, critic=min_q(twin))
    again = pickle.loads(pickle.dumps(selector))
    assert again.act(np.array([0.9])) == pytest.approx(selector.act(np.array([0.9])))
