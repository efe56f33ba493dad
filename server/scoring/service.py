"""Scoring: request → validated arrays → ``RewardScorer`` → response, plus API keys."""

from __future__ import annotations

import uuid
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from recouple_core.inference import RewardScorer
from server.annotation.active import member_checkpoints
from server.config import Settings
from server.db.models import Annotator, ObservationKind, Project, Role
from server.db.training_models import ModelVersion, ScoringKey, active_version
from server.errors import Conflict, Forbidden, InvalidInput, NotFound, Unauthorized
from server.projects.repository import annotator_by_token_hash
from server.scoring import decoding
from server.scoring.cache import ScorerCache
from server.scoring.decoding import Item
from server.scoring.grants import Grant, GrantCache
from server.scoring.schemas import ScoreResponse, TrajectoryScore
from server.security import hash_token, new_token


def create_key(session: Session, project: Project, name: str) -> tuple[ScoringKey, str]:
    """A new scoring key for the project and its plain text (stored hashed)."""
    key = new_token()
    row = ScoringKey(project_id=project.id, name=name, token_hash=hash_token(key))
    session.add(row)
    session.flush()
    return row, key


def authorise(session: Session, token: str | None, project_id: uuid.UUID) -> Project:
    """The project, if ``token`` is one of its scoring keys or an admin token."""
    if not token:
        raise Unauthorized("missing API key: send 'Authorization: Bearer <key>'")
    digest = hash_token(token)
    key = session.scalars(sa.select(ScoringKey).where(ScoringKey.token_hash == digest)).first()
    holder: Annotator | None = None if key is not None else annotator_by_token_hash(session, digest)
    if key is None and holder is None:
        raise Unauthorized("unknown API key")
    project = session.get(Project, project_id)
    if key is not None and key.project_id != project_id:
        raise NotFound(f"project_id: no project {project_id}")
    if holder is not None and holder.role is not Role.ADMIN:
        raise Forbidden("scoring needs a scoring key of the project or an admin token")
    if project is None:
        raise NotFound(f"project_id: no project {project_id}")
    return project


def grant(session: Session, token: str | None, project_id: uuid.UUID, grants: GrantCache) -> Grant:
    """Authorise ``token`` and read the project's active version; kept in ``grants``."""
    project = authorise(session, token, project_id)
    version = active_model(session, project)
    assert token is not None  # authorise refuses a missing token
    return grants.put(hash_token(token), project, version)


def active_model(session: Session, project: Project) -> ModelVersion:
    """The project's active version; 409 when it has none yet."""
    version = session.scalars(active_version(project.id)).first()
    if version is None:
        raise Conflict("project_id: the project has no active model yet (train one first)")
    return version


def ensemble_checkpoints(version: ModelVersion) -> list[str]:
    """The checkpoints of the version's bootstrap members; 422 on ``ensemble_std`` without."""
    checkpoints = member_checkpoints(version)
    if len(checkpoints) < 2:
        raise InvalidInput(
            "ensemble_std",
            f"model version {version.version} has no ensemble members "
            "(train it with ensemble_size >= 2 to get the ensemble's std)",
        )
    return checkpoints


def answer(
    content: bytes,
    headers: Mapping[str, str],
    grant: Grant,
    settings: Settings,
    cache: ScorerCache,
    rationale: str | None = None,
    members: Sequence[str] = (),
) -> bytes:
    """The JSON answer to a ``/score`` body from a caller holding ``grant``.

    Args:
        rationale: The query's rationale, used where the body gives none.
        members: :func:`ensemble_checkpoints` of the grant's version, for the ensemble's std.

    Raises:
        InvalidInput: Naming the field, for a malformed body or shapes that do not match.
    """
    job = _decoded(content, headers, grant, settings, rationale)
    return score_many(cache, [job], members)[0].model_dump_json().encode()


def answer_many(
    requests: Sequence[tuple[bytes, Mapping[str, str], Grant]],
    settings: Settings,
    cache: ScorerCache,
) -> list[bytes | None]:
    """:func:`answer` to each of several plain bodies (no query rationale, no ensemble), their
    trajectories scored together in shared forward passes (:func:`score_many`).

    A body that :func:`answer` would refuse gets None, for the route to answer in its own words.
    """
    jobs: list[ScoreJob | None] = []
    for content, headers, grant in requests:
        try:
            jobs.append(_decoded(content, headers, grant, settings, None))
        except Exception:
            jobs.append(None)
    given = [job for job in jobs if job is not None]
    try:
        scored = iter(score_many(cache, given))
    except Exception:  # let each request find out alone, on the route
        return [None] * len(requests)
    return [None if job is None else next(scored).model_dump_json().encode() for job in jobs]


@dataclass(frozen=True)
class ScoreJob:
    """One request's validated trajectories, with what scores them."""

    version: ModelVersion
    project: Project
    items: list[Item]
    rationale: str | None  # the body's, else the query's
    task_text: str | None


def _decoded(
    content: bytes,
    headers: Mapping[str, str],
    grant: Grant,
    settings: Settings,
    rationale: str | None,
) -> ScoreJob:
    project = grant.project
    given = decoding.decode(content, headers, project, settings.max_decoded_bytes)
    validate(given.items, project, settings.max_trajectory_steps)
    reason = given.rationale or rationale
    return ScoreJob(grant.version, project, given.items, reason, given.task_text)


def validate(items: list[Item], project: Project, max_steps: int) -> None:
    """Shapes match the project, values are finite, lengths within limits."""
    shape = tuple(project.observation_shape)
    for i, item in enumerate(items):
        where = f"trajectories[{i}]" if len(items) > 1 else ""
        prefix = f"{where}." if where else ""
        steps = item.obs.shape[0] if item.obs.ndim else 0
        if item.obs.shape[1:] != shape or not 1 <= steps <= max_steps:
            raise InvalidInput(
                f"{prefix}obs",
                f"expected shape (T, {', '.join(map(str, shape))}) with 1 <= T <= {max_steps}, "
                f"got {item.obs.shape}",
            )
        if item.actions.shape != (steps, project.action_dim):
            raise InvalidInput(
                f"{prefix}actions",
                f"expected shape ({steps}, {project.action_dim}), got {item.actions.shape}",
            )
        for key, arr in (("obs", item.obs), ("actions", item.actions)):
            if arr.dtype.kind not in "fiu" or not np.isfinite(arr).all():
                raise InvalidInput(f"{prefix}{key}", "contains NaN, Inf or non-numbers")


def score(
    cache: ScorerCache,
    version: ModelVersion,
    project: Project,
    items: list[Item],
    body_rationale: str | None,
    task_text: str | None,
    members: Sequence[str] = (),
) -> ScoreResponse:
    """Score the items with the version's scorer, batching trajectories of equal length.

    With ``members`` (the checkpoints of :func:`ensemble_checkpoints`), each item also gets
    the members' standard deviation (ddof 0) of every step reward and of the return; the
    rewards themselves stay the version's own model's.
    """
    job = ScoreJob(version, project, items, body_rationale, task_text)
    return score_many(cache, [job], members)[0]


def score_many(
    cache: ScorerCache, jobs: Sequence[ScoreJob], members: Sequence[str] = ()
) -> list[ScoreResponse]:
    """:func:`score` of each job, the trajectories of all of them that share a scorer, a
    length, a task and whether a rationale is given scored in one forward pass."""
    groups: dict[tuple[Any, ...], list[tuple[int, int]]] = defaultdict(list)
    for j, job in enumerate(jobs):
        task = job.task_text or job.project.task_text
        image = job.project.observation_kind is ObservationKind.IMAGE
        for i, item in enumerate(job.items):
            with_reason = (item.rationale or job.rationale) is not None
            key = (job.version.id, item.obs.shape[0], with_reason, task, image)
            groups[key].append((j, i))
    out: list[list[TrajectoryScore | None]] = [[None] * len(job.items) for job in jobs]
    for (_, _, with_reason, task, image), index in groups.items():
        version = jobs[index[0][0]].version
        scorer = cache.get(version.id, version.checkpoint, version.encoder)
        ensemble = cache.members(version.id, members, version.encoder) if members else []
        items = [(jobs[j], jobs[j].items[i]) for j, i in index]
        obs = np.stack([item.obs for _, item in items]).astype(np.uint8 if image else np.float32)
        act = np.stack([item.actions for _, item in items]).astype(np.float32)
        reasons = (
            [item.rationale or job.rationale or "" for job, item in items] if with_reason else None
        )
        tasks = [task] * len(index)
        result = cache.batcher.score(scorer, obs, act, tasks, reasons)
        spread = _spread(cache, ensemble, obs, act, tasks) if ensemble else None
        for k, (j, i) in enumerate(index):
            out[j][i] = _item(result, k, spread)
    ensemble_size = len(members) or None
    return [
        ScoreResponse(
            model_version=job.version.version,
            model_id=job.version.id,
            items=[o for o in scores if o is not None],
            ensemble_size=ensemble_size,
        )
        for job, scores in zip(jobs, out, strict=True)
    ]


def _spread(
    cache: ScorerCache,
    ensemble: Sequence[RewardScorer],
    obs: np.ndarray,
    act: np.ndarray,
    tasks: list[str],
) -> tuple[np.ndarray, np.ndarray]:
    """(N, T) std over the members of each step reward and (N,) of each return (ddof 0).

    The return's std is that of the members' sums, not a sum of the steps' std: the members'
    errors are correlated along a trajectory.
    """
    results = [cache.batcher.score(member, obs, act, tasks, None) for member in ensemble]
    steps = np.stack([r.step_rewards for r in results])  # (K, N, T)
    returns = np.stack([r.returns for r in results])  # (K, N)
    return steps.std(axis=0), returns.std(axis=0)


def _item(
    result: Any, k: int, spread: tuple[np.ndarray, np.ndarray] | None = None
) -> TrajectoryScore:
    score = TrajectoryScore(
        step_rewards=result.step_rewards[k].tolist(), total=float(result.returns[k])
    )
    if result.aligned is not None:
        score.aligned, score.orthogonal = float(result.aligned[k]), float(result.orthogonal[k])
        score.step_aligned = result.step_aligned[k].tolist()
    if spread is not None:
        score.step_std, score.total_std = spread[0][k].tolist(), float(spread[1][k])
    return score
