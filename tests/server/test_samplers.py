"""Samplers: uniform pairs, and the active samplers' choice from a scored pool."""

from __future__ import annotations

import uuid

import numpy as np
import pytest

from server.annotation.samplers import (
    ACTIVE_SAMPLERS,
    POOL_FACTOR,
    AnsweredPairs,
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


def test_tie_aware_disagreement_passes_over_pairs_like_those_answered_equal() -> None:
    # Pairs 0 and 1 are the most disputed; pair 0 looks like the answered ties (features near
    # (0, 0)), pair 1 like the ordered answers (near (5, 0)); pair 2 is less disputed.
    diffs = [3.0, 2.0, 1.0]
    features = np.array([[0.0, 0.1], [5.0, 0.0], [4.8, 0.0]])
    tied = [[0.01 * i, 0.0] for i in range(12)]  # |φ(A) − φ(B)| from 0 to 0.11
    ordered = [[5.0 + 0.01 * i, 0.0] for i in range(12)]  # from 5 to 5.11
    answered = AnsweredPairs(np.array(tied + ordered), np.array([True] * 12 + [False] * 12))
    plain = _scores([diffs, [-d for d in diffs]], features)
    scores = PoolScores(plain.returns_a, plain.returns_b, None, None, features, answered)
    plain_chosen = ACTIVE_SAMPLERS["disagreement"].select(_pool(3), scores, 2)
    assert [p.a.start for p in plain_chosen] == [0, 1]
    chosen = ACTIVE_SAMPLERS["tie-aware-disagreement"].select(_pool(3), scores, 3)
    assert [p.a.start for p in chosen] == [1, 2, 0]
    # Pair 0's 10 nearest answers are all ties (score 0); pairs 1 and 2's none.
    assert chosen[0].score == pytest.approx(1 / (1 + np.exp(-2.0)) - 0.5)  # std of σ(±2)
    assert chosen[2].score == 0.0
    with pytest.raises(ValueError, match="answered pairs"):
        ACTIVE_SAMPLERS["tie-aware-disagreement"].select(_pool(3), plain, 1)


def test_tie_margin_disagreement_passes_over_pairs_at_the_margins_answered_equal() -> None:
    # Two members' differences: pair 0 [0.5, −0.5] (margin 0), pair 1 [3.5, 0.5] (margin 2),
    # pair 2 [2.2, 1.8] (margin 2, members close). The answered ties sit at margins 0-0.11,
    # the ordered answers at 1.5-1.61: the fitted tie chance is 1 at margin 0 and 0 at 2.
    members = [[0.5, 3.5, 2.2], [-0.5, 0.5, 1.8]]
    plain = _scores(members)
    margins = np.array([0.01 * i for i in range(12)] + [1.5 + 0.01 * i for i in range(12)])
    answered = AnsweredPairs(np.zeros((24, 2)), np.array([True] * 12 + [False] * 12), margins)
    scores = PoolScores(plain.returns_a, plain.returns_b, None, None, plain.features, answered)
    sigmoid = lambda x: 1 / (1 + np.exp(-x))  # noqa: E731
    plain_chosen = ACTIVE_SAMPLERS["disagreement"].select(_pool(3), scores, 3)
    assert [p.a.start for p in plain_chosen] == [1, 0, 2]
    chosen = ACTIVE_SAMPLERS["tie-margin-disagreement"].select(_pool(3), scores, 3)
    assert [p.a.start for p in chosen] == [1, 2, 0]
    assert chosen[0].score == pytest.approx((sigmoid(3.5) - sigmoid(0.5)) / 2)
    assert chosen[1].score == pytest.approx((sigmoid(2.2) - sigmoid(1.8)) / 2)
    assert chosen[2].score == 0.0
    without = PoolScores(
        plain.returns_a,
        plain.returns_b,
        None,
        None,
        plain.features,
        AnsweredPairs(np.zeros((24, 2)), answered.ties),
    )
    with pytest.raises(ValueError, match="margins"):
        ACTIVE_SAMPLERS["tie-margin-disagreement"].select(_pool(3), without, 1)


def test_tie_aware_reason_gap_without_ties_is_reason_gap() -> None:
    gap = PoolScores(
        np.array([[2.0, 2.0, 1.0]]),
        np.zeros((1, 3)),
        np.array([[2.0, 0.0, -1.0]]),
        np.zeros((1, 3)),
        np.eye(3, 4),
        AnsweredPairs(np.ones((2, 4)), np.zeros(2, dtype=bool), np.array([0.0, 1.0])),
    )
    plain = ACTIVE_SAMPLERS["reason-gap"].select(_pool(3), gap, 3)
    for name in ("tie-aware-reason-gap", "tie-margin-reason-gap"):
        aware = ACTIVE_SAMPLERS[name].select(_pool(3), gap, 3)
        assert [(p.a.start, p.score) for p in aware] == [(p.a.start, p.score) for p in plain]


def test_propose_pairs_scores_a_pool_ten_times_the_batch() -> None:
    seen: list[int] = []
    asked: list[bool] = []

    def scorer(pool: list[PairProposal], answered: bool = False) -> PoolScores:
        seen.append(len(pool))
        asked.append(answered)
        k = np.arange(len(pool), dtype=float)
        plain = _scores([list(k), list(-k)])
        history = AnsweredPairs(np.zeros((0, 2)), np.zeros(0, dtype=bool)) if answered else None
        return PoolScores(plain.returns_a, plain.returns_b, None, None, plain.features, history)

    rng = np.random.default_rng(0)
    chosen = propose_pairs("disagreement", CANDIDATES, 3, 4, rng, scorer)
    assert seen == [3 * POOL_FACTOR] and len(chosen) == 3
    aware = propose_pairs("tie-aware-disagreement", CANDIDATES, 3, 4, rng, scorer)
    assert asked == [False, True] and len(aware) == 3
    assert all(p.score is not None for p in chosen)
    uniform = propose_pairs("disagreement", CANDIDATES, 3, 4, np.random.default_rng(0), None)
    assert len(uniform) == 3 and all(p.score is None for p in uniform)
    with pytest.raises(ValueError, match="unknown sampler 'nope'"):
        propose_pairs("nope", CANDIDATES, 3, 4, rng, None)
