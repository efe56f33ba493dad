"""Rendering trajectories to video, off the request path.

:func:`render_trajectory` is a plain, idempotent job: it reads the trajectory, gets its frames
(uploaded frames, image observations, or a simulator re-render of stored states), encodes an
MP4 named by a content hash (so equal inputs are encoded once) and records the result. Frames
smaller than the project's ``render_size`` are enlarged by a whole factor, nearest neighbour
(:func:`server.video.upscale_factor`), so every video is shown at about the project's size. The
API enqueues it by name (:data:`server.jobs.RENDER_TRAJECTORY`) after commit; with the Celery
dispatcher the worker's task ``recouple.render_trajectory`` runs it (``worker.tasks``), otherwise
the in-process :class:`server.jobs.ThreadDispatcher` does. This module imports no FastAPI (an
import-linter contract), so the worker can import it.
"""

from __future__ import annotations

import enum
import hashlib
import logging
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session, sessionmaker

from server.config import Settings
from server.db.models import Project, RenderStatus, Trajectory
from server.jobs import RENDER_TRAJECTORY, JobDispatcher
from server.trajectories.blobs import unpack
from server.trajectories.repository import pending_ids
from server.video import encode_mp4, upscale_factor

log = logging.getLogger(__name__)

RENDER_VERSION = "h264-crf20-v1"


class RenderOutcome(enum.Enum):
    """What one call of :func:`render_trajectory` did."""

    RENDERED = "rendered"  # a video was encoded and recorded
    REUSED = "reused"  # the video file existed (same content hash); only the row was updated
    UP_TO_DATE = "up_to_date"  # already ready with this video: nothing done
    FAILED = "failed"  # the error is recorded on the trajectory
    SKIPPED = "skipped"  # no such trajectory, or nothing to render


class StateRenderer(Protocol):
    """Turns simulator states back into RGB frames."""

    def __call__(self, simulator: str, states: np.ndarray, size: int) -> np.ndarray:
        """Frames (T, size, size, 3) uint8 for states (T, k) of ``simulator`` (``suite:task``)."""
        ...


def simulator_frames(simulator: str, states: np.ndarray, size: int) -> np.ndarray:
    """Re-render states of ``simulator`` (``suite:task``) at ``size`` pixels with its suite."""
    from recouple_core.simulators.registry import render_states

    return render_states(simulator, states, size=size)


def frames_path(settings: Settings, frames_hash: str) -> Path:
    """Where uploaded frames with this hash are kept."""
    return settings.frames_dir / f"{frames_hash}.npy"


def video_path(settings: Settings, video_hash: str) -> Path:
    """Where the video with this hash is kept."""
    return settings.video_dir / f"{video_hash}.mp4"


def video_hash_for(trajectory: Trajectory, project: Project, fps: int) -> str:
    """Hash of everything the video depends on: frames (or states), render size, fps, encoder."""
    rendered = f"{trajectory.content_hash}:{project.simulator}:{project.render_size}"
    uploaded = f"{trajectory.frames_hash}:x{project.render_size}"
    source = uploaded if trajectory.frames_hash else rendered
    return hashlib.sha256(f"{source}:{fps}:{RENDER_VERSION}".encode()).hexdigest()


@dataclass(frozen=True)
class _RenderInput:
    target: str
    length: int
    frames_hash: str | None
    simulator: str | None
    size: int
    arrays: bytes


def render_trajectory(
    factory: sessionmaker[Session],
    settings: Settings,
    trajectory_id: str,
    renderer: StateRenderer = simulator_frames,
) -> RenderOutcome:
    """Render one trajectory's video (no-op when already rendered); failures are recorded.

    The encoding runs between two short transactions, so no database lock is held meanwhile.
    Database errors propagate (the Celery task retries them); any other error is recorded on
    the trajectory as ``failed``.
    """
    job = _load(factory, settings, uuid.UUID(trajectory_id))
    if isinstance(job, RenderOutcome):
        return job
    error, outcome = None, RenderOutcome.REUSED
    try:
        path = video_path(settings, job.target)
        if not path.is_file():
            frames = _frames_of(job, settings, renderer)
            scale = upscale_factor(frames.shape[1], frames.shape[2], job.size)
            encode_mp4(frames, path, settings.video_fps, scale)
            outcome = RenderOutcome.RENDERED
    except Exception as exc:
        log.exception("rendering trajectory %s failed", trajectory_id)
        error, outcome = f"{type(exc).__name__}: {exc}", RenderOutcome.FAILED
    with factory() as session, session.begin():
        traj = session.get(Trajectory, uuid.UUID(trajectory_id))
        if traj is None:
            return RenderOutcome.SKIPPED
        if error is None:
            traj.render_status, traj.video_hash, traj.render_error = (
                RenderStatus.READY,
                job.target,
                None,
            )
        else:
            traj.render_status, traj.render_error = RenderStatus.FAILED, error
        project_id = traj.project_id
        postgresql = session.get_bind().dialect.name == "postgresql"
    if postgresql:  # SQLite's plans need no statistics: no second transaction there
        refresh_statistics_when_rendered(factory, project_id)
    return outcome


def refresh_statistics_when_rendered(factory: sessionmaker[Session], project_id: uuid.UUID) -> None:
    """``ANALYZE trajectories`` on PostgreSQL once the project has no render left pending.

    Pairs are usually made right after an upload, while the videos are still rendering, and
    that creation's ``ANALYZE`` (:func:`server.annotation.repository.refresh_statistics`) then
    records every trajectory as pending. The planner, believing no segment servable, built the
    lease's candidate scan around that filter, read every open pair and sorted them: 0.88-0.97
    ms a lease at 6,000 open pairs and 20 annotators, the most expensive statement of a label
    (pg_stat_statements), against 0.09-0.11 ms with fresh statistics, which read
    ``ix_queries_serving`` in order and stop at the first servable pair
    (results/annotation/README.md). Autovacuum never corrects it: a project's trajectories are
    far fewer than its analyse threshold (50 changed rows). Run after this render's own
    commit, so the last render of a batch to commit always sees none pending. PostgreSQL only.
    """
    with factory() as session, session.begin():
        pending = sa.select(Trajectory.id).where(
            Trajectory.project_id == project_id, Trajectory.render_status == RenderStatus.PENDING
        )
        if session.scalar(sa.select(pending.exists())):
            return
        session.execute(sa.text("ANALYZE trajectories"))


def _load(
    factory: sessionmaker[Session], settings: Settings, traj_id: uuid.UUID
) -> _RenderInput | RenderOutcome:
    """What to render, or the outcome when there is nothing to do."""
    with factory() as session, session.begin():
        traj = session.get(Trajectory, traj_id)
        if traj is None or traj.render_status is RenderStatus.NONE:
            return RenderOutcome.SKIPPED
        project = session.get_one(Project, traj.project_id)
        target = video_hash_for(traj, project, settings.video_fps)
        done = traj.render_status is RenderStatus.READY and traj.video_hash == target
        if done and video_path(settings, target).is_file():
            return RenderOutcome.UP_TO_DATE
        return _RenderInput(
            target,
            traj.length,
            traj.frames_hash,
            project.simulator,
            project.render_size,
            traj.arrays,
        )


def _frames_of(job: _RenderInput, settings: Settings, renderer: StateRenderer) -> np.ndarray:
    if job.frames_hash is not None:
        return np.asarray(np.load(frames_path(settings, job.frames_hash), allow_pickle=False))
    states = unpack(job.arrays).get("states")
    if job.simulator is None or states is None:
        raise ValueError("trajectory has neither frames nor simulator states")
    frames = np.asarray(renderer(job.simulator, states, job.size), dtype=np.uint8)
    if frames.shape[0] != job.length:
        raise ValueError(f"renderer returned {frames.shape[0]} frames for {job.length} steps")
    return frames


def make_render_job(
    factory: sessionmaker[Session], settings: Settings, renderer: StateRenderer = simulator_frames
) -> Callable[..., None]:
    """The job function a :class:`server.jobs.ThreadDispatcher` registers under its name."""

    def job(trajectory_id: str) -> None:
        render_trajectory(factory, settings, trajectory_id, renderer)

    return job


def requeue_pending(factory: sessionmaker[Session], dispatcher: JobDispatcher) -> int:
    """Send a render job for every trajectory still pending (e.g. after a restart).

    Returns how many were sent; a failed send (the broker down) stops the loop with a warning,
    since the worker's relay re-sends pending renders once the broker is back.
    """
    with factory() as session, session.begin():
        ids = pending_ids(session)
    for sent, traj_id in enumerate(ids):
        try:
            dispatcher.send(RENDER_TRAJECTORY, {"trajectory_id": str(traj_id)})
        except Exception:
            log.warning("could not send %d pending renders; the relay will", len(ids) - sent)
            return sent
    return len(ids)


def wait_rendered(factory: sessionmaker[Session], timeout: float, poll: float = 0.5) -> int:
    """Wait until no trajectory is pending (renders done elsewhere); returns how many still are."""
    deadline = time.monotonic() + timeout
    while True:
        with factory() as session:
            left = len(pending_ids(session))
        if left == 0 or time.monotonic() >= deadline:
            return left
        time.sleep(poll)
