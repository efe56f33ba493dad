"""Pair samplers: which segments to compare.

``uniform`` draws pairs at random. The active samplers score a pool of uniformly drawn pairs,
:data:`POOL_FACTOR` times the batch, with the project's reward-model ensemble
(:mod:`recouple_core.acquisition`) and keep the best: ``disagreement`` (the std of the
members' preference probabilities, PEBBLE / B-Pref), ``information-gain`` (BALD),
``reason-gap`` (ReCouPLe's: where the model would decide a pair by something other than the
project's most used reason, or its members disagree about the reason's reward), and the
``kcenter-`` variants of the first two, which keep the better-scored half of the pool and then
pick pairs far apart in segment-embedding space (B-Pref's ``kcenter_disagree``), and the
``tie-aware-`` variants of ``disagreement`` and ``reason-gap``, which weigh the score by the
chance that the answer orders the pair, estimated from the project's answered pairs
(:func:`recouple_core.acquisition.untied`) by their nearest neighbours in embedding space; the
``tie-margin-`` variants estimate the same chance from the ensemble's return margin
(:func:`recouple_core.acquisition.tie_probability_by_margin`). Scoring is injected
(:class:`PoolScorer`), so this module needs numpy only.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from recouple_core import acquisition


@dataclass(frozen=True)
class Candidate:
    """A trajectory pairs may be cut from."""

    trajectory_id: uuid.UUID
    length: int


@dataclass(frozen=True)
class SegmentRef:
    """Steps ``[start, end)`` of a trajectory."""

    trajectory_id: uuid.UUID
    start: int
    end: int


@dataclass(frozen=True)
class PairProposal:
    """Two segments to compare and the sampler's score for the pair (None when unscored)."""

    a: SegmentRef
    b: SegmentRef
    score: float | None = None


class PairSampler(Protocol):
    """Proposes pairs of equal-length segments from candidate trajectories."""

    name: str

    def propose(
        self,
        candidates: Sequence[Candidate],
        n_pairs: int,
        segment_length: int,
        rng: np.random.Generator,
    ) -> list[PairProposal]:
        """Up to ``n_pairs`` distinct pairs, each segment ``segment_length`` steps long."""
        ...


class UniformSampler:
    """Two different trajectories (one when only one exists), uniform random windows."""

    name = "uniform"

    def propose(
        self,
        candidates: Sequence[Candidate],
        n_pairs: int,
        segment_length: int,
        rng: np.random.Generator,
    ) -> list[PairProposal]:
        """Uniformly random pairs, without repeating a pair within the batch."""
        usable = [c for c in candidates if c.length >= segment_length]
        seen: set[tuple[SegmentRef, SegmentRef]] = set()
        out: list[PairProposal] = []
        for _ in range(20 * n_pairs):
            if len(out) == n_pairs or not usable:
                break
            pair = self._draw(usable, segment_length, rng)
            if pair is None or (pair.a, pair.b) in seen or (pair.b, pair.a) in seen:
                continue
            seen.add((pair.a, pair.b))
            out.append(pair)
        return out

    @staticmethod
    def _draw(
        usable: Sequence[Candidate], length: int, rng: np.random.Generator
    ) -> PairProposal | None:
        replace = len(usable) < 2
        i, j = rng.choice(len(usable), size=2, replace=replace)
        a, b = usable[int(i)], usable[int(j)]
        start_a = int(rng.integers(0, a.length - length + 1))
        start_b = int(rng.integers(0, b.length - length + 1))
        if a.trajectory_id == b.trajectory_id and start_a == start_b:
            return None
        return PairProposal(
            SegmentRef(a.trajectory_id, start_a, start_a + length),
            SegmentRef(b.trajectory_id, start_b, start_b + length),
        )


SAMPLERS: dict[str, PairSampler] = {UniformSampler.name: UniformSampler()}

POOL_FACTOR = 10


@dataclass(frozen=True)
class AnsweredPairs:
    """The project's answered pairs, as the tie-aware samplers read them.

    Attributes:
        features: (L, 2D) their segment embeddings (A's and B's, concatenated).
        ties: (L,) whether each was answered "equal".
        margins: (L,) the ensemble's return margins ``|mean_k Δ_k|``
            (:func:`recouple_core.acquisition.return_margin`), where they were scored.
    """

    features: np.ndarray
    ties: np.ndarray
    margins: np.ndarray | None = None


@dataclass(frozen=True)
class PoolScores:
    """What K ensemble members make of a pool of M pairs.

    Attributes:
        returns_a: (K, M) returns of the A segments.
        returns_b: (K, M) returns of the B segments.
        aligned_a: (K, M) the parts along the project's reason (None without a reason).
        aligned_b: (K, M) the same for B.
        features: (M, 2D) the pairs' segment embeddings (A's and B's, concatenated).
        answered: The project's answered pairs, when the sampler asked for them.
    """

    returns_a: np.ndarray
    returns_b: np.ndarray
    aligned_a: np.ndarray | None
    aligned_b: np.ndarray | None
    features: np.ndarray
    answered: AnsweredPairs | None = None


class PoolScorer(Protocol):
    """Scores a pool of proposed pairs with the project's ensemble."""

    def __call__(self, pool: Sequence[PairProposal], answered: bool = False) -> PoolScores:
        """Each member's returns (and reason-aligned parts) for every pair of ``pool``; with
        ``answered``, also the project's answered pairs embedded the same way."""
        ...


def _disagreement(scores: PoolScores) -> np.ndarray:
    return acquisition.disagreement(
        acquisition.preference_probs(scores.returns_a, scores.returns_b)
    )


def _information_gain(scores: PoolScores) -> np.ndarray:
    probs = acquisition.preference_probs(scores.returns_a, scores.returns_b)
    return acquisition.information_gain(probs)


def _reason_gap(scores: PoolScores) -> np.ndarray:
    if scores.aligned_a is None or scores.aligned_b is None:
        raise ValueError("sampler: reason-gap needs a rationale the project's annotators gave")
    return acquisition.reason_gap(
        scores.returns_a, scores.returns_b, scores.aligned_a, scores.aligned_b
    )


def _answered(scores: PoolScores) -> AnsweredPairs:
    if scores.answered is None:
        raise ValueError("sampler: a tie-aware score needs the project's answered pairs")
    return scores.answered


def _by_neighbours(scores: PoolScores) -> np.ndarray:
    """p̂_tie from the 10 nearest answered pairs by embedding difference."""
    answered = _answered(scores)
    return acquisition.tie_probability(scores.features, answered.features, answered.ties)


def _by_margin(scores: PoolScores) -> np.ndarray:
    """p̂_tie at the pair's return margin, fitted over the answered pairs' margins."""
    answered = _answered(scores)
    if answered.margins is None:
        raise ValueError("sampler: a tie-margin score needs the answered pairs' margins")
    margin = acquisition.return_margin(scores.returns_a, scores.returns_b)
    return acquisition.tie_probability_by_margin(margin, answered.margins, answered.ties)


def _tie_aware(
    base: Callable[[PoolScores], np.ndarray],
    tie_probability: Callable[[PoolScores], np.ndarray] = _by_neighbours,
) -> Callable[[PoolScores], np.ndarray]:
    def score(scores: PoolScores) -> np.ndarray:
        return acquisition.untied(base(scores), tie_probability(scores))

    return score


@dataclass(frozen=True)
class ActiveSampler:
    """Scores a uniform pool with an acquisition function and keeps the best pairs.

    Attributes:
        name: The sampler's name in the API.
        acquisition: (PoolScores) -> (M,) scores, higher first.
        diverse: Keep the better half of the pool, then pick by k-center greedy.
        min_members: Ensemble members the score needs to mean anything.
        needs_answered: The score reads the project's answered pairs (:class:`AnsweredPairs`).
    """

    name: str
    acquisition: Callable[[PoolScores], np.ndarray]
    diverse: bool = False
    min_members: int = 2
    needs_answered: bool = False

    def select(
        self, pool: Sequence[PairProposal], scores: PoolScores, n_pairs: int
    ) -> list[PairProposal]:
        """The ``n_pairs`` pairs of ``pool`` to ask first, each with its acquisition score."""
        members = scores.returns_a.shape[0]
        if members < self.min_members:
            raise ValueError(
                f"sampler: {self.name} needs an ensemble of at least {self.min_members} "
                f"models (the active version has {members}; train with ensemble_size >= 2)"
            )
        value = self.acquisition(scores)
        if not self.diverse:
            order = acquisition.select_top(value, n_pairs)
        else:
            best = acquisition.select_top(value, max(n_pairs, len(pool) // 2))
            picked = acquisition.kcenter_greedy(scores.features[best], n_pairs)
            order = [best[i] for i in picked]
        return [replace(pool[i], score=float(value[i])) for i in order]


ACTIVE_SAMPLERS: dict[str, ActiveSampler] = {
    s.name: s
    for s in (
        ActiveSampler("disagreement", _disagreement),
        ActiveSampler("information-gain", _information_gain),
        ActiveSampler("kcenter-disagreement", _disagreement, diverse=True),
        ActiveSampler("kcenter-information-gain", _information_gain, diverse=True),
        ActiveSampler("reason-gap", _reason_gap, min_members=1),
        ActiveSampler("tie-aware-disagreement", _tie_aware(_disagreement), needs_answered=True),
        ActiveSampler(
            "tie-aware-reason-gap", _tie_aware(_reason_gap), min_members=1, needs_answered=True
        ),
        ActiveSampler(
            "tie-margin-disagreement", _tie_aware(_disagreement, _by_margin), needs_answered=True
        ),
        ActiveSampler(
            "tie-margin-reason-gap",
            _tie_aware(_reason_gap, _by_margin),
            min_members=1,
            needs_answered=True,
        ),
    )
}
SAMPLER_NAMES = (*SAMPLERS, *ACTIVE_SAMPLERS)
"""Every sampler the API accepts by name."""


def propose_pairs(
    sampler: str,
    candidates: Sequence[Candidate],
    n_pairs: int,
    segment_length: int,
    rng: np.random.Generator,
    scorer: PoolScorer | None,
) -> list[PairProposal]:
    """Up to ``n_pairs`` pairs chosen by ``sampler``; uniform while there is no model.

    Raises:
        ValueError: ``sampler: ...`` for an unknown name or an ensemble too small for it.
    """
    if sampler in SAMPLERS:
        return SAMPLERS[sampler].propose(candidates, n_pairs, segment_length, rng)
    if sampler not in ACTIVE_SAMPLERS:
        raise ValueError(
            f"sampler: unknown sampler {sampler!r} (known: {', '.join(SAMPLER_NAMES)})"
        )
    uniform = UniformSampler()
    if scorer is None:
        return uniform.propose(candidates, n_pairs, segment_length, rng)
    pool = uniform.propose(candidates, POOL_FACTOR * n_pairs, segment_length, rng)
    if not pool:
        return []
    active = ACTIVE_SAMPLERS[sampler]
    return active.select(pool, scorer(pool, answered=active.needs_answered), n_pairs)
