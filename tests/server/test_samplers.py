"""Samplers: uniform pairs, and the active samplers' choice from a scored pool."""

from __future__ import annotations

import uuid

import numpy as np
import pytest

from server.annotation.samplers import (
    ACTIVE_SAMPLERS,
    POOL_FACTOR,
    Candidate,
    PairProposal,
    PoolScores,
    SegmentRef,
    propose_pairs,
)

CANDIDATES = [Candidate(uuid.UUID(int=i + 1), 20) for i in range(6)]


def _pool(m: int) -> list[PairProposal]:
    return [
        PairProposal(SegmentRef(uuid.UUID(int=1), i, i + 4), SegmentRef(uuid.UUID(int=2), i, i + 4))
        for i in range(m)
    ]


def _scores(diffs: list[list[float]], features: np.ndarray | None = None) -> PoolScores:
    """Members' return differences R_k(A) − R_k(B) per pair (B's returns are 0)."""
    a = np.array(diffs, dtype=float)
    feats = np.zeros((a.shape[1], 2)) if features is None else features
    return PoolScores(a, np.zeros_like(a), None, None, feats)


def test_disagreement_keeps_the_pairs_members_disagree_on_most() -> None:
    # Pair 0: both members agree; pair 1: opposite by 1; pair 2: opposite by 3; pair 3: by 0.5.
    scores = _scores([[2.0, 1.0, 3.0, 0.5], [2.0, -1.0, -3.0, -0.5]])
    chosen = ACTIVE_SAMPLERS["disagreement"].select(_pool(4), scores, 2)
    assert [p.a.start for p in chosen] == [2, 1]
    sigmoid = 1 / (1 + np.exp(-3.0))
    assert chosen[0].score == pytest.approx(sigmoid - 0.5)  # std of {σ(3), σ(−3)}


def test_information_gain_prefers_confident_disagreement_over_shared_doubt() -> None:
    # Pair 0: both members at 1/2 (doubt, no disagreement); pair 1: confident and opposed.
    scores = _scores([[0.0, 4.0], [0.0, -4.0]])
    (chosen,) = ACTIVE_SAMPLERS["information-gain"].select(_pool(2), scores, 1)
    assert chosen.a.start == 1 and chosen.score is not None and chosen.score > 0.5


def test_kcenter_picks_spread_out_pairs_among_the_better_half() -> None:
    # The better half of six pairs is 2, 4, 5 (by disagreement); pair 4 sits next to pair 2.
    diffs = [0.1, 0.2, 3.0, 0.3, 2.0, 1.9]
    features = np.array([[9, 9], [9, 9], [0, 0], [9, 9], [0.1, 0], [5, 5]])
    scores = _scores([diffs, [-d for d in diffs]], features)
    chosen = ACTIVE_SAMPLERS["kcenter-disagreement"].select(_pool(6), scores, 2)
    assert [p.a.start for p in chosen] == [2, 5]  # the best, then the far one, not its twin 4
    plain = ACTIVE_SAMPLERS["disagreement"].select(_pool(6), scores, 2)
    assert [p.a.start for p in plain] == [2, 4]


def test_reason_gap_needs_a_reason_and_small_ensembles_are_refused() -> None:
    with pytest.raises(ValueError, match="needs a rationale"):
        ACTIVE_SAMPLERS["reason-gap"].select(_pool(2), _scores([[1.0, 0.0]]), 1)
    with pytest.raises(ValueError, match="ensemble of at least 2"):
        ACTIVE_SAMPLERS["disagreement"].select(_pool(2), _scores([[1.0, 0.0]]), 1)
    one = PoolScores(
        np.array([[2.0, 2.0]]),
        np.zeros((1, 2)),
        np.array([[2.0, 0.0]]),
        np.zeros((1, 2)),
        np.zeros((2, 1)),
    )
    (chosen,) = ACTIVE_SAMPLERS["reason-gap"].select(_pool(2), one, 1)
    assert chosen.a.start == 1  # the reason sees no difference where the total sees 2


def test_propose_pairs_scores_a_pool_ten_times_the_batch() -> None:
    seen: list[int] = []

    def scorer(pool: list[PairProposal]) -> PoolScores:
        seen.append(len(pool))
        k = np.arange(len(pool), dtype=float)
        return _scores([list(k), list(-k)])

    rng = np.random.default_rng(0)
    chosen = propose_pairs("disagreement", CANDIDATES, 3, 4, rng, scorer)
    assert seen == [3 * POOL_FACTOR] and len(chosen) == 3
    assert all(p.score is not None for p in chosen)
    uniform = propose_pairs("disagreement", CANDIDATES, 3, 4, np.random.default_rng(0), None)
    assert len(uniform) == 3 and all(p.score is None for p in uniform)
    with pytest.raises(ValueError, match="unknown sampler 'nope'"):
        propose_pairs("nope", CANDIDATES, 3, 4, rng, None)
