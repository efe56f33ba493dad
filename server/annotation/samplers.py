"""Pair samplers: which segments to compare. Uniform now; active selection plugs in here."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np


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
