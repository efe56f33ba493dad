"""Turning proposed pairs into queries: the insert that ``POST /queries`` and the worker's refill
after a training run share. FastAPI-free (an import-linter contract): the worker imports it."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from server.annotation import repository as repo
from server.annotation.samplers import (
    SAMPLERS,
    Candidate,
    PairProposal,
    PoolScorer,
    SegmentRef,
    propose_pairs,
)
from server.db.models import Project, Query
from server.trajectories.repository import renderable_lengths


def candidates_of(session: Session, project_id: uuid.UUID) -> list[Candidate]:
    """The project's trajectories that have, or will have, a video."""
    return [Candidate(t, n) for t, n in renderable_lengths(session, project_id)]


def propose(
    session: Session,
    project: Project,
    sampler: str,
    n_pairs: int,
    rng: np.random.Generator,
    scorer: PoolScorer | None,
) -> list[PairProposal]:
    """Up to ``n_pairs`` pairs of the project's trajectories chosen by ``sampler``.

    Raises:
        ValueError: ``sampler: ...`` as :func:`~server.annotation.samplers.propose_pairs`.
    """
    candidates = candidates_of(session, project.id)
    return propose_pairs(sampler, candidates, n_pairs, project.segment_length, rng, scorer)


def segment_key(ref: SegmentRef) -> repo.SegmentKey:
    """The segment's (trajectory id, start, end)."""
    return (ref.trajectory_id, ref.start, ref.end)


def insert_queries(
    session: Session,
    project_id: uuid.UUID,
    proposals: Sequence[PairProposal],
    *,
    sampler: str,
    priority: int,
    required_annotations: int,
) -> tuple[list[dict[str, Any]], dict[repo.SegmentKey, uuid.UUID]]:
    """One query per proposal, the new segments and the queries a statement each.

    A proposal without a score from an active sampler was drawn uniformly (no model yet), and
    its query says ``uniform``.

    Returns:
        The inserted query rows and the segment ids by key.
    """
    ids = repo.ensure_segments(session, {segment_key(ref) for p in proposals for ref in (p.a, p.b)})
    rows: list[dict[str, Any]] = [
        {
            "id": uuid.uuid4(),
            "project_id": project_id,
            "segment_a_id": ids[segment_key(p.a)],
            "segment_b_id": ids[segment_key(p.b)],
            "sampler": sampler if p.score is not None or sampler in SAMPLERS else "uniform",
            "acquisition_score": p.score,
            "priority": priority,
            "required_annotations": required_annotations,
        }
        for p in proposals
    ]
    repo.insert_queries(session, rows)
    return rows, ids


def top_priority(session: Session, project_id: uuid.UUID) -> int:
    """The highest priority among the project's queries (0 when it has none)."""
    stmt = sa.select(sa.func.max(Query.priority)).where(Query.project_id == project_id)
    return int(session.scalar(stmt) or 0)
