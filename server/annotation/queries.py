"""Turning proposed pairs into queries: the insert that ``POST /queries`` and the worker's refill
after a training run share. FastAPI-free (an import-linter contract): the worker imports it."""

from __future__ import annotations

import uuid
from collections.abc import Sequence

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from server.annotation import repository as repo
from server.annotation.samplers import Candidate, PairProposal, PoolScorer, propose_pairs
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


def insert_queries(
    session: Session,
    project: Project,
    proposals: Sequence[PairProposal],
    *,
    sampler: str,
    priority: int,
    required_annotations: int,
) -> list[Query]:
    """One query per proposal (segments reused where they exist), flushed."""
    queries = []
    for p in proposals:
        seg_a = repo.get_or_create_segment(session, p.a.trajectory_id, p.a.start, p.a.end)
        seg_b = repo.get_or_create_segment(session, p.b.trajectory_id, p.b.start, p.b.end)
        query = Query(
            project_id=project.id,
            segment_a_id=seg_a.id,
            segment_b_id=seg_b.id,
            sampler=sampler,
            acquisition_score=p.score,
            priority=priority,
            required_annotations=required_annotations,
        )
        session.add(query)
        queries.append(query)
    session.flush()
    return queries


def top_priority(session: Session, project_id: uuid.UUID) -> int:
    """The highest priority among the project's queries (0 when it has none)."""
    stmt = sa.select(sa.func.max(Query.priority)).where(Query.project_id == project_id)
    return int(session.scalar(stmt) or 0)
