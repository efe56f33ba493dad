"""Acquisition scores against values worked out by hand on a two-member ensemble."""

from __future__ import annotations

import numpy as np
import pytest

from recouple_core.acquisition import (
    disagreement,
    information_gain,
    kcenter_greedy,
    pair_difference,
    preference_probs,
    reason_gap,
    return_margin,
    select_top,
    tie_probability,
    tie_probability_by_margin,
    untied,
)

# Two members, two pairs. Pair 0: member 1 prefers A by 1, member 2 prefers B by 1.
# Pair 1: both members are indifferent.
RETURNS_A = np.array([[1.0, 0.0], [-1.0, 0.0]])
RETURNS_B = np.zeros((2, 2))
SIGMOID_1 = 0.7310585786300049  # σ(1)


def test_preference_probs_are_the_bradley_terry_probabilities() -> None:
    probs = preference_probs(RETURNS_A, RETURNS_B)
    np.testing.assert_allclose(probs, [[SIGMOID_1, 0.5], [1 - SIGMOID_1, 0.5]], rtol=1e-12)
    # Stable far out in the tails (no overflow warning, exact limits).
    np.testing.assert_allclose(preference_probs(np.array([[800.0]]), np.array([[0.0]])), [[1.0]])


def test_disagreement_is_the_members_std() -> None:
    # std of {σ(1), σ(−1)} = (σ(1) − σ(−1)) / 2 = σ(1) − 1/2.
    np.testing.assert_allclose(
        disagreement(preference_probs(RETURNS_A, RETURNS_B)), [SIGMOID_1 - 0.5, 0.0], rtol=1e-12
    )


def test_information_gain_is_bald() -> None:
    # Pair 0: H(mean) = H(1/2) = ln 2; each member's entropy is H(σ(1)) = 0.58220...
    # so the gain is ln 2 − H(σ(1)) = 0.110944...; pair 1: every member is at 1/2, gain 0.
    gain = information_gain(preference_probs(RETURNS_A, RETURNS_B))
    np.testing.assert_allclose(gain, [0.11094407167172737, 0.0], atol=1e-12)
    # Members that agree confidently carry no information, however confident.
    assert information_gain(np.array([[0.99], [0.99]]))[0] == pytest.approx(0.0, abs=1e-12)


def test_reason_gap_is_bias_squared_plus_the_reason_only_variance() -> None:
    # One pair; both members prefer A by 2 in total (p̄ = σ(2)), but along the reason member 1
    # sees no difference and member 2 a difference of 1: Q = (1/2, σ(1)).
    total_a, total_b = np.array([[2.0], [2.0]]), np.zeros((2, 1))
    aligned_a, aligned_b = np.array([[0.0], [1.0]]), np.zeros((2, 1))
    gap = reason_gap(total_a, total_b, aligned_a, aligned_b)
    np.testing.assert_allclose(gap, [0.08371401639172384], rtol=1e-12)
    q = np.array([0.5, SIGMOID_1])
    p_bar = 1 / (1 + np.exp(-2.0))
    np.testing.assert_allclose(gap, [(q.mean() - p_bar) ** 2 + q.var()], rtol=1e-12)
    # A pair the reason decides as the total does, with agreeing members, scores 0.
    assert reason_gap(total_a, total_b, total_a, total_b)[0] == pytest.approx(0.0, abs=1e-15)


def test_kcenter_greedy_picks_the_farthest_point_each_time() -> None:
    points = np.array([[0.0, 0.0], [1.0, 0.0], [10.0, 0.0], [0.0, 5.0]])
    # From row 0: (10, 0) is farthest; then (0, 5) is 5 from row 0, while (1, 0) is only 1.
    assert kcenter_greedy(points, 3) == [0, 2, 3]
    # Labelled pairs already cover (10, 0): (0, 5) is farthest from it, then (1, 0)
    # (5.10 from (0, 5), against 5 for (0, 0)).
    assert kcenter_greedy(points, 2, centers=np.array([[10.0, 0.0]])) == [3, 1]
    assert kcenter_greedy(points, 10) == [0, 2, 3, 1]  # never more than there are
    assert kcenter_greedy(points, 0) == []


def test_select_top_orders_by_score_with_stable_ties() -> None:
    assert select_top(np.array([0.1, 0.5, 0.5, 0.0]), 3) == [1, 2, 0]


def test_pair_difference_does_not_depend_on_which_segment_is_a() -> None:
    ab = np.array([[1.0, 5.0, 4.0, 2.0]])  # φ(A) = (1, 5), φ(B) = (4, 2)
    ba = np.array([[4.0, 2.0, 1.0, 5.0]])
    assert pair_difference(ab).tolist() == pair_difference(ba).tolist() == [[3.0, 3.0]]


def test_tie_probability_is_the_share_of_ties_among_the_nearest_answers() -> None:
    # Answered pairs by their |φ(A) − φ(B)| (1-D, φ(B) = 0): 0 and 0.2 tied, 1, 3 and 3.5 not.
    answered = np.array([[0.0, 0.0], [0.2, 0.0], [1.0, 0.0], [3.0, 0.0], [3.5, 0.0]])
    ties = np.array([True, True, False, False, False])
    pool = np.array([[0.1, 0.0], [0.0, -3.2], [0.0, 0.7]])  # |diff| 0.1, 3.2, 0.7
    # k = 3. Pair 0: 0.1 is nearest 0, 0.2, then 1 -> 2 ties of 3. Pair 1: 3, 3.5, 1 -> 0.
    # Pair 2: 0.7 is nearest 1 (0.3), 0.2 (0.5), 0 (0.7) -> 2 of 3.
    assert tie_probability(pool, answered, ties, k=3) == pytest.approx([2 / 3, 0.0, 2 / 3])
    assert tie_probability(pool, answered, ties, k=1).tolist() == [1.0, 0.0, 0.0]
    # k larger than the answers: all of them (2 ties of 5) for every pair.
    assert tie_probability(pool, answered, ties, k=50) == pytest.approx([0.4] * 3)
    # Nothing answered: no tie expected, and the base score is kept.
    none = tie_probability(pool, np.zeros((0, 2)), np.zeros(0, dtype=bool))
    assert none.tolist() == [0.0, 0.0, 0.0]
    base = np.array([0.3, 0.2, 0.1])
    assert untied(base, none).tolist() == base.tolist()
    assert untied(base, np.array([0.5, 1.0, 0.0])) == pytest.approx([0.15, 0.0, 0.1])


def test_bad_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match=r"\(K, M\)"):
        preference_probs(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="NaN or Inf"):
        preference_probs(np.array([[np.nan]]), np.zeros((1, 1)))
    with pytest.raises(ValueError, match="centers"):
        kcenter_greedy(np.zeros((2, 2)), 1, centers=np.zeros((1, 3)))
    with pytest.raises(ValueError, match=r"\(M, 2D\)"):
        pair_difference(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="one tie flag"):
        tie_probability(np.zeros((2, 2)), np.zeros((3, 2)), np.zeros(2, dtype=bool))
    with pytest.raises(ValueError, match="wide"):
        tie_probability(np.zeros((2, 2)), np.zeros((1, 4)), np.zeros(1, dtype=bool))
    with pytest.raises(ValueError, match="differ"):
        untied(np.zeros(2), np.zeros(3))


def test_return_margin_is_the_size_of_the_ensembles_mean_difference() -> None:
    returns_a = np.array([[1.0, 2.0, -1.0], [3.0, 0.0, -3.0]])
    assert return_margin(returns_a, np.zeros((2, 3))).tolist() == [2.0, 1.0, 2.0]
    with pytest.raises(ValueError, match="returns must both be"):
        return_margin(np.zeros((2, 3)), np.zeros((2, 2)))


def test_tie_probability_by_margin_falls_with_the_margin() -> None:
    # Answered margins 0, 0 (one tie of two), 1 (a tie), 2 and 3 (ordered). Shares by margin:
    # 1/2, 1, 0, 0 with weights 2, 1, 1, 1. 1 > 1/2 breaks the fall, so the two pool to
    # (1/2·2 + 1·1) / 3 = 2/3: the fit is 2/3, 2/3, 0, 0 at margins 0, 1, 2, 3.
    answered = np.array([0.0, 0.0, 1.0, 2.0, 3.0])
    ties = np.array([True, False, True, False, False])
    pool = np.array([0.0, 0.5, 1.5, 2.5, 10.0])
    got = tie_probability_by_margin(pool, answered, ties)
    assert got == pytest.approx([2 / 3, 2 / 3, 1 / 3, 0.0, 0.0])
    # The order of the answered pairs does not matter.
    shuffled = tie_probability_by_margin(pool, answered[::-1], ties[::-1])
    assert shuffled == pytest.approx(got)
    # No tie answered: exactly 0, so the base score is kept; every answer a tie: 1.
    none = tie_probability_by_margin(pool, answered, np.zeros(5, dtype=bool))
    assert none.tolist() == [0.0] * 5
    assert (
        tie_probability_by_margin(pool, np.zeros(0), np.zeros(0, dtype=bool)).tolist() == [0.0] * 5
    )
    assert tie_probability_by_margin(pool, answered, np.ones(5, dtype=bool)).tolist() == [1.0] * 5
    with pytest.raises(ValueError, match="one tie flag"):
        tie_probability_by_margin(pool, answered, ties[:3])
    with pytest.raises(ValueError, match="NaN"):
        tie_probability_by_margin(np.array([np.nan]), answered, ties)
