"""Labelled projects written straight to the database, with a known ground truth.

The ground-truth reward of a step is its first observation coordinate, so the preferred
segment of a pair is the one whose coordinate sums higher: a small model learns it quickly.
"""

from __future__ import annotations

import io
import uuid
from dataclasses import dataclass
from datetime import timedelta

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from server.annotation.repository import count_labelled_pairs
from server.db.base import utcnow
from server.db.models import (
    Annotation,
    Annotator,
    Choice,
    ObservationKind,
    PresentedOrder,
    Project,
    Query,
    RenderStatus,
    Role,
    Segment,
    Trajectory,
)
from server.db.training_models import TrainingRun, TrainingTrigger, new_run

OBS_DIM, ACT_DIM, SEGMENT, STEPS = 4, 2, 6, 30
TINY_CONFIG = {
    "max_updates": 40,
    "batch_size": 16,
    "eval_every": 10,
    "hidden": [16, 16],
    "seed": 0,
    "lr": 3e-3,
}


@dataclass(frozen=True)
class Labelled:
    """A seeded project: its id and its annotator's id."""

    project_id: uuid.UUID
    annotator_id: uuid.UUID


def _blob(obs: np.ndarray, actions: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, obs=obs, actions=actions)
    return buf.getvalue()


def seed_project(session: Session, *, name: str | None = None) -> Labelled:
    """A state project (obs 4, action 2, segments of 6) with one annotator."""
    project = Project(
        name=name or f"p-{uuid.uuid4().hex[:8]}",
        task_text="push the puck to the goal",
        rationale_prompt="why?",
        observation_kind=ObservationKind.STATE,
        observation_shape=[OBS_DIM],
        action_dim=ACT_DIM,
        segment_length=SEGMENT,
    )
    session.add(project)
    session.flush()
    annotator = Annotator(
        name="ann", role=Role.ANNOTATOR, token_hash=uuid.uuid4().hex, project_id=project.id
    )
    session.add(annotator)
    session.flush()
    return Labelled(project.id, annotator.id)


def add_labels(
    session: Session,
    seeded: Labelled,
    n_pairs: int,
    *,
    seed: int = 0,
    rationale: str = "the puck gets closer to the goal",
) -> None:
    """``n_pairs`` answered queries over fresh random trajectories (ground truth: obs[:, 0])."""
    rng = np.random.default_rng(seed)
    segments = []
    for _ in range(4):
        obs = rng.normal(size=(STEPS, OBS_DIM)).astype(np.float32)
        act = rng.uniform(-1, 1, size=(STEPS, ACT_DIM)).astype(np.float32)
        traj = Trajectory(
            project_id=seeded.project_id,
            content_hash=uuid.uuid4().hex,
            source="test",
            length=STEPS,
            arrays=_blob(obs, act),
            has_states=False,
            render_status=RenderStatus.READY,
            meta={},
        )
        session.add(traj)
        session.flush()
        for start in range(0, STEPS - SEGMENT + 1, 3):
            seg = Segment(trajectory_id=traj.id, start=start, end=start + SEGMENT)
            session.add(seg)
            segments.append((seg, float(obs[start : start + SEGMENT, 0].sum())))
    session.flush()
    for _ in range(n_pairs):
        i, j = rng.choice(len(segments), size=2, replace=False)
        _answer(session, seeded, segments[i], segments[j], rationale, bool(rng.integers(2)))


def _answer(
    session: Session,
    seeded: Labelled,
    a: tuple[Segment, float],
    b: tuple[Segment, float],
    rationale: str,
    a_left: bool,
) -> None:
    query = Query(
        project_id=seeded.project_id,
        segment_a_id=a[0].id,
        segment_b_id=b[0].id,
        sampler="uniform",
        priority=0,
        required_annotations=1,
    )
    session.add(query)
    session.flush()
    count_labelled_pairs(session, seeded.project_id, 1)
    a_better = a[1] > b[1]
    choice = Choice.LEFT if a_better == a_left else Choice.RIGHT
    now = utcnow()
    session.add(
        Annotation(
            query_id=query.id,
            annotator_id=seeded.annotator_id,
            presented_order=PresentedOrder.AB if a_left else PresentedOrder.BA,
            shown_at=now,
            lease_until=now + timedelta(minutes=5),
            choice=choice,
            rationale=rationale,
            answered_at=now,
        )
    )


def labelled_project(
    factory: sessionmaker[Session],
    n_pairs: int = 60,
    *,
    rationale: str = "the puck gets closer to the goal",
) -> Labelled:
    """A committed project with ``n_pairs`` labels."""
    with factory.begin() as session:
        seeded = seed_project(session)
        add_labels(session, seeded, n_pairs, rationale=rationale)
    return seeded


def queue_run(
    factory: sessionmaker[Session], project_id: uuid.UUID, **request: object
) -> uuid.UUID:
    """A committed, queued manual run with the tiny test budget and the hashing encoder."""
    body = {"config": dict(TINY_CONFIG), "encoder": "hashing:16", **request}
    with factory.begin() as session:
        run: TrainingRun = new_run(project_id, TrainingTrigger.MANUAL, body)
        session.add(run)
        session.flush()
        return run.id
