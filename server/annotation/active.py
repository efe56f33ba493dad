"""Active selection's model side: a project's ensemble scoring a pool of proposed pairs.

A model version trained with ``ensemble_size`` K > 1 records its members' checkpoints in
``metrics["ensemble"]["checkpoints"]`` (``worker.jobs.training``); a version without members
is an ensemble of one (its own checkpoint). :func:`pool_scorer` turns the members into the
:class:`~server.annotation.samplers.PoolScorer` that the active samplers call. The reason the
``reason-gap`` sampler decomposes by is the project's most used rationale. The ``tie-aware-``
samplers also read the project's answered pairs (:func:`answered_segments`), embedded by the
same model as the pool, and scored by the ensemble (their return margins, which the
``tie-margin-`` samplers read).

FastAPI-free (an import-linter contract): the worker's refill after a training run uses it.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session, aliased

from recouple_core import acquisition
from recouple_core.checkpoint import load_checkpoint
from recouple_core.encoders.language import LanguageEncoder
from recouple_core.inference import EnsembleScorer, RewardScorer
from recouple_core.reward.model import RewardModel
from server.annotation.samplers import (
    AnsweredPairs,
    PairProposal,
    PoolScorer,
    PoolScores,
    SegmentRef,
)
from server.db.models import Annotation, Choice, Project, Query, RationaleTerm, Segment
from server.db.training_models import ModelVersion, active_version
from server.labels import trajectory_arrays

EncoderLoader = Callable[[str], LanguageEncoder]


def member_checkpoints(version: ModelVersion) -> list[str]:
    """The checkpoints (relative to the data directory) of the version's ensemble members."""
    ensemble = (version.metrics or {}).get("ensemble") or {}
    return list(ensemble.get("checkpoints") or [version.checkpoint])


def load_members(data_dir: Path, checkpoints: Sequence[str]) -> list[RewardModel]:
    """The members' models, loaded on the CPU."""
    return [load_checkpoint(data_dir / path).model for path in checkpoints]


def top_rationale(session: Session, project_id: uuid.UUID) -> str | None:
    """The project's most used rationale, or None before any was given."""
    stmt = (
        sa.select(RationaleTerm.text)
        .where(RationaleTerm.project_id == project_id)
        .order_by(RationaleTerm.uses.desc(), RationaleTerm.last_used_at.desc())
        .limit(1)
    )
    return session.scalar(stmt)


_SEG_A, _SEG_B = aliased(Segment), aliased(Segment)
ANSWERED_LIMIT = 2000
"""The most recent answers the tie-aware samplers read: their nearest-neighbour search costs
pool × answers, and recent answers say most about the pairs asked now."""


def answered_segments(
    session: Session, project_id: uuid.UUID, limit: int = ANSWERED_LIMIT
) -> tuple[list[PairProposal], list[bool]]:
    """The project's ``limit`` most recent left, right or equal answers (newest first), as
    their pairs, and whether each was "equal". Skips and "both bad" say nothing about a tie.
    Repeats and gold pairs count as any answer: the question is what annotators answer, not
    what trains."""
    stmt = (
        sa.select(
            _SEG_A.trajectory_id,
            _SEG_A.start,
            _SEG_A.end,
            _SEG_B.trajectory_id,
            _SEG_B.start,
            _SEG_B.end,
            Annotation.choice,
        )
        .join(Query, Query.id == Annotation.query_id)
        .join(_SEG_A, _SEG_A.id == Query.segment_a_id)
        .join(_SEG_B, _SEG_B.id == Query.segment_b_id)
        .where(
            Query.project_id == project_id,
            Annotation.choice.in_((Choice.LEFT, Choice.RIGHT, Choice.EQUAL)),
        )
        .order_by(Annotation.answered_at.desc(), Annotation.id)
        .limit(limit)
    )
    rows = session.execute(stmt).all()
    pairs = [PairProposal(SegmentRef(*r[0:3]), SegmentRef(*r[3:6])) for r in rows]
    return pairs, [r[6] is Choice.EQUAL for r in rows]


def pool_scorer(
    session: Session, project: Project, members: Sequence[RewardModel], encoder: LanguageEncoder
) -> PoolScorer:
    """A scorer of pools of the project's pairs by ``members`` (reads the arrays it needs)."""
    ensemble = EnsembleScorer(members, encoder)
    embedder = RewardScorer(members[0], encoder)
    rationale = top_rationale(session, project.id)

    def score(pool: Sequence[PairProposal], answered: bool = False) -> PoolScores:
        history, ties = answered_segments(session, project.id) if answered else ([], [])
        ids = {ref.trajectory_id for p in (*pool, *history) for ref in (p.a, p.b)}
        arrays = trajectory_arrays(session, ids)

        def sides(pairs: Sequence[PairProposal]) -> list[tuple[np.ndarray, np.ndarray]]:
            """(obs, actions) of the A segments, then of the B segments, each stacked once."""

            def stack(side: str, key: str) -> np.ndarray:
                refs: list[SegmentRef] = [getattr(p, side) for p in pairs]
                return np.stack([arrays[r.trajectory_id][key][r.start : r.end] for r in refs])

            return [(stack(side, "obs"), stack(side, "actions")) for side in "ab"]

        def embed(stacked: Sequence[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
            return np.concatenate([embedder.embed(obs, act) for obs, act in stacked], axis=1)

        (obs_a, act_a), (obs_b, act_b) = stacked = sides(pool)
        a = ensemble.score(obs_a, act_a, project.task_text, rationale)
        b = ensemble.score(obs_b, act_b, project.task_text, rationale)
        features = embed(stacked)
        past = None
        if answered:
            known = np.zeros((0, features.shape[1]))
            margins = np.zeros(0)
            if history:
                (h_obs_a, h_act_a), (h_obs_b, h_act_b) = past_sides = sides(history)
                known = embed(past_sides)
                returns_a = ensemble.score(h_obs_a, h_act_a, project.task_text, None).returns
                returns_b = ensemble.score(h_obs_b, h_act_b, project.task_text, None).returns
                margins = acquisition.return_margin(returns_a, returns_b)
            past = AnsweredPairs(known, np.array(ties, dtype=bool), margins)
        return PoolScores(a.returns, b.returns, a.aligned, b.aligned, features, past)

    return score


def active_scorer(
    session: Session, project: Project, data_dir: Path, load_encoder: EncoderLoader
) -> PoolScorer | None:
    """The pool scorer of the project's active version's ensemble; None while there is none."""
    version = session.scalars(active_version(project.id)).first()
    if version is None:
        return None
    members = load_members(data_dir, member_checkpoints(version))
    return pool_scorer(session, project, members, load_encoder(version.encoder))
