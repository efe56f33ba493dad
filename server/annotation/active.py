"""Active selection's model side: a project's ensemble scoring a pool of proposed pairs.

A model version trained with ``ensemble_size`` K > 1 records its members' checkpoints in
``metrics["ensemble"]["checkpoints"]`` (``worker.jobs.training``); a version without members
is an ensemble of one (its own checkpoint). :func:`pool_scorer` turns the members into the
:class:`~server.annotation.samplers.PoolScorer` that the active samplers call. The reason the
``reason-gap`` sampler decomposes by is the project's most used rationale.

FastAPI-free (an import-linter contract): the worker's refill after a training run uses it.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from recouple_core.checkpoint import load_checkpoint
from recouple_core.encoders.language import LanguageEncoder
from recouple_core.inference import EnsembleScorer, RewardScorer
from recouple_core.reward.model import RewardModel
from server.annotation.samplers import PairProposal, PoolScorer, PoolScores, SegmentRef
from server.db.models import Project, RationaleTerm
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


def pool_scorer(
    session: Session, project: Project, members: Sequence[RewardModel], encoder: LanguageEncoder
) -> PoolScorer:
    """A scorer of pools of the project's pairs by ``members`` (reads the arrays it needs)."""
    ensemble = EnsembleScorer(members, encoder)
    embedder = RewardScorer(members[0], encoder)
    rationale = top_rationale(session, project.id)

    def score(pool: Sequence[PairProposal]) -> PoolScores:
        ids = {ref.trajectory_id for p in pool for ref in (p.a, p.b)}
        arrays = trajectory_arrays(session, ids)

        def stack(side: str, key: str) -> np.ndarray:
            refs: list[SegmentRef] = [getattr(p, side) for p in pool]
            return np.stack([arrays[r.trajectory_id][key][r.start : r.end] for r in refs])

        a = ensemble.score(stack("a", "obs"), stack("a", "actions"), project.task_text, rationale)
        b = ensemble.score(stack("b", "obs"), stack("b", "actions"), project.task_text, rationale)
        features = np.concatenate(
            [
                embedder.embed(stack("a", "obs"), stack("a", "actions")),
                embedder.embed(stack("b", "obs"), stack("b", "actions")),
            ],
            axis=1,
        )
        return PoolScores(a.returns, b.returns, a.aligned, b.aligned, features)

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
