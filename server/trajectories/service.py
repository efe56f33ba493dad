"""Parsing uploads (JSON or .npz), storing trajectories and queueing their renders."""

from __future__ import annotations

import os
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import msgspec
import numpy as np
from pydantic import TypeAdapter, ValidationError
from sqlalchemy.orm import Session

from server.config import Settings
from server.db.models import Project, RenderStatus, Trajectory
from server.errors import InvalidInput, NotFound, describe_validation_errors
from server.fields import JsonObject
from server.jobs import RENDER_TRAJECTORY, enqueue
from server.rendering import frames_path, video_hash_for
from server.trajectories import arrays, blobs
from server.trajectories import repository as repo
from server.trajectories.arrays import TrajectoryArrays
from server.trajectories.json_arrays import decode_json, parse_array
from server.trajectories.npz import load_npz
from server.trajectories.schemas import Source

NPZ_KEYS = frozenset({"obs", "actions", "states", "frames"})


class _JsonTrajectory(msgspec.Struct, forbid_unknown_fields=True):
    """``TrajectoryIn`` as msgspec reads it: the arrays kept as JSON text."""

    obs: msgspec.Raw
    actions: msgspec.Raw
    states: msgspec.Raw = msgspec.Raw()
    frames: msgspec.Raw = msgspec.Raw()
    source: Any = "upload"
    meta: Any = msgspec.field(default_factory=dict)


class _JsonUpload(msgspec.Struct, forbid_unknown_fields=True):
    trajectories: Annotated[list[_JsonTrajectory], msgspec.Meta(min_length=1, max_length=1000)]


_UPLOAD = msgspec.json.Decoder(_JsonUpload)
_SOURCE, _META = TypeAdapter(Source), TypeAdapter(JsonObject)


def parse_json_upload(body: bytes, project: Project, max_steps: int) -> list[TrajectoryArrays]:
    """Validate a JSON upload: ``{"trajectories": [{obs, actions, states?, frames?}, ...]}``.

    The arrays are decoded straight to ``ndarray`` (no Python float lists).
    """
    upload = decode_json(_UPLOAD, body)
    out = []
    for i, item in enumerate(upload.trajectories):
        where = f"trajectories[{i}]"
        raw = {
            key: parse_array(value, f"{where}.{key}") if _given(value) else None
            for key, value in _raw_arrays(item).items()
        }
        checked = arrays.validate(raw, project, max_steps, where)
        source = _checked(_SOURCE, item.source, f"{where}.source")
        out.append(_with_provenance(checked, source, _checked(_META, item.meta, f"{where}.meta")))
    return out


def _raw_arrays(item: _JsonTrajectory) -> dict[str, msgspec.Raw]:
    return {"obs": item.obs, "actions": item.actions, "states": item.states, "frames": item.frames}


def _given(raw: msgspec.Raw) -> bool:
    return bool(raw) and bytes(raw) != b"null"


def _checked(adapter: TypeAdapter[Any], value: Any, field: str) -> Any:
    try:
        return adapter.validate_python(value)
    except ValidationError as exc:
        raise InvalidInput(field, describe_validation_errors(exc.errors())) from exc


def parse_npz_upload(
    files: Sequence[tuple[str, bytes]],
    source: str,
    project: Project,
    max_steps: int,
    max_decoded_bytes: int,
) -> list[TrajectoryArrays]:
    """Validate ``.npz`` files, one trajectory each (keys obs, actions, states?, frames?)."""
    if not files:
        raise InvalidInput("files", "no .npz file given")
    out = []
    budget = max_decoded_bytes
    for i, (name, data) in enumerate(files):
        where = f"files[{i}] ({name})"
        raw = load_npz(data, where, budget, NPZ_KEYS, strict=True)
        budget -= sum(arr.nbytes for arr in raw.values())
        out.append(_with_provenance(arrays.validate(raw, project, max_steps, where), source, {}))
    return out


def _with_provenance(
    checked: TrajectoryArrays, source: str, meta: dict[str, Any]
) -> TrajectoryArrays:
    return TrajectoryArrays(
        obs=checked.obs,
        actions=checked.actions,
        states=checked.states,
        frames=checked.frames,
        source=source,
        meta=meta,
    )


def store_trajectories(
    session: Session, settings: Settings, project: Project, items: Sequence[TrajectoryArrays]
) -> tuple[list[Trajectory], list[uuid.UUID]]:
    """Insert the new trajectories (skipping content already stored) and queue their renders."""
    created: list[Trajectory] = []
    duplicates: list[uuid.UUID] = []
    seen: dict[str, Trajectory] = {}
    for item in items:
        digest = item.content_hash()
        existing = seen.get(digest) or repo.trajectory_by_hash(session, project.id, digest)
        if existing is not None:
            duplicates.append(existing.id)
            continue
        traj = _new_row(settings, project, item, digest)
        session.add(traj)
        seen[digest] = traj
        created.append(traj)
    session.flush()
    for traj in created:
        if traj.render_status is RenderStatus.PENDING:
            enqueue(session, RENDER_TRAJECTORY, {"trajectory_id": str(traj.id)})
    return created, duplicates


def _new_row(
    settings: Settings, project: Project, item: TrajectoryArrays, digest: str
) -> Trajectory:
    frames = item.render_frames()
    frames_hash = None
    if frames is not None:
        frames_hash = arrays.digest(frames)
        _save_frames(frames_path(settings, frames_hash), frames)
    renderable = frames is not None or (item.states is not None and project.simulator is not None)
    return Trajectory(
        id=uuid.uuid4(),
        project_id=project.id,
        content_hash=digest,
        source=item.source,
        length=item.length,
        arrays=blobs.pack(item.obs, item.actions, item.states),
        has_states=item.states is not None,
        frames_hash=frames_hash,
        render_status=RenderStatus.PENDING if renderable else RenderStatus.NONE,
        meta=dict(item.meta),
    )


def _save_frames(path: Path, frames: np.ndarray) -> None:
    # Content-addressed and renamed into place: a rolled-back upload leaves at most an
    # orphaned file that the next identical upload reuses.
    if path.is_file():
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    with tmp.open("wb") as fh:
        np.save(fh, frames, allow_pickle=False)
    os.replace(tmp, path)


def requeue_stale_renders(session: Session, project: Project, fps: int) -> int:
    """Re-render the project's videos made with other settings (e.g. an older render size).

    Returns how many were queued; their pairs are not served until the new videos are ready.
    """
    stale = [
        t
        for t in repo.trajectories_of(session, project.id)
        if t.render_status is RenderStatus.READY and t.video_hash != video_hash_for(t, project, fps)
    ]
    for traj in stale:
        traj.render_status = RenderStatus.PENDING
        enqueue(session, RENDER_TRAJECTORY, {"trajectory_id": str(traj.id)})
    session.flush()
    return len(stale)


def list_trajectories(session: Session, project_id: uuid.UUID) -> list[Trajectory]:
    """A project's trajectories, oldest first."""
    return repo.trajectories_of(session, project_id)


def get_trajectory(session: Session, trajectory_id: uuid.UUID) -> Trajectory:
    """The trajectory or 404."""
    traj = session.get(Trajectory, trajectory_id)
    if traj is None:
        raise NotFound(f"trajectory_id: no trajectory {trajectory_id}")
    return traj
