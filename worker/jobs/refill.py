"""The queue refill after a training run: the next pairs, chosen with the project's sampler.

Runs inside the transaction that registers the run's version (``worker.jobs.registry``), so the
pairs are added exactly once per successful run, whichever worker trained it. The pairs come
from the version that run just trained, promoted or not: it has seen every label so far,
including the answers to the last refill's pairs, while the active version may be older (with
nothing held out the worker promotes only a project's first version, and a version that loses
the held-out comparison stays inactive) and would keep asking what those answers settled.
Promotion decides which model ``/score`` serves, not what is asked next. The pairs get a
priority above every older pair, so annotators get them next. An active sampler whose ensemble
is too small for it (a version trained without ``ensemble_size``) falls back to uniform pairs,
and the queries say so (their ``sampler`` is ``uniform``).
"""

from __future__ import annotations

import logging
import uuid
from pathlib import Path

import numpy as np
from sqlalchemy.orm import Session

from server.annotation import queries
from server.annotation.active import EncoderLoader, load_members, member_checkpoints, pool_scorer
from server.annotation.samplers import ACTIVE_SAMPLERS, PairProposal
from server.db.models import Project
from server.db.training_models import ModelVersion, ProjectTraining
from worker.jobs.registry import AfterRegister

log = logging.getLogger(__name__)


def refill_after(run_id: uuid.UUID, data_dir: Path, load_encoder: EncoderLoader) -> AfterRegister:
    """The ``after`` hook of :func:`worker.jobs.registry.register` for run ``run_id``."""

    def refill(
        session: Session, settings: ProjectTraining, version: ModelVersion, promoted: bool
    ) -> None:
        del promoted  # the version just trained asks, active or not (the module docstring)
        if settings.refill_pairs <= 0:
            return
        project = session.get_one(Project, settings.project_id)
        rng = np.random.default_rng(run_id.int)  # the same run proposes the same pairs
        models = (data_dir, load_encoder)
        sampler, proposals = _propose(session, project, settings, version, rng, models)
        priority = queries.top_priority(session, project.id) + 1
        rows, _ = queries.insert_queries(
            session,
            project.id,
            proposals,
            sampler=sampler,
            priority=priority,
            required_annotations=1,
        )
        log.info(
            "run %s: %d new %s pairs from version %d at priority %d",
            run_id,
            len(rows),
            sampler,
            version.version,
            priority,
        )

    return refill


def _propose(
    session: Session,
    project: Project,
    settings: ProjectTraining,
    model: ModelVersion,
    rng: np.random.Generator,
    models: tuple[Path, EncoderLoader],
) -> tuple[str, list[PairProposal]]:
    n, sampler = settings.refill_pairs, settings.sampler
    data_dir, load_encoder = models
    if sampler not in ACTIVE_SAMPLERS:
        return "uniform", queries.propose(session, project, "uniform", n, rng, None)
    members = load_members(data_dir, member_checkpoints(model))
    scorer = pool_scorer(session, project, members, load_encoder(model.encoder))
    try:
        return sampler, queries.propose(session, project, sampler, n, rng, scorer)
    except ValueError as exc:
        log.warning("project %s: %s; refilling with uniform pairs", project.id, exc)
        return "uniform", queries.propose(session, project, "uniform", n, rng, None)
