"""Validated trajectory arrays and their content hashes (stored form: :mod:`.blobs`)."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from server.db.models import ObservationKind, Project
from server.errors import InvalidInput

MAX_FRAME_SIDE = 1024


@dataclass(frozen=True)
class TrajectoryArrays:
    """One uploaded rollout after validation: shapes match the project, all values finite."""

    obs: np.ndarray  # (T, *observation_shape) float32, or (T, H, W, 3) uint8
    actions: np.ndarray  # (T, A) float32
    states: np.ndarray | None = None  # (T, k) float64 simulator states
    frames: np.ndarray | None = None  # (T, H, W, 3) uint8
    source: str = "upload"
    meta: Mapping[str, Any] = field(default_factory=dict)

    @property
    def length(self) -> int:
        """Number of steps T."""
        return int(self.obs.shape[0])

    def content_hash(self) -> str:
        """SHA-256 of the observations, actions and states (dtype and shape included)."""
        return digest(self.obs, self.actions, self.states)

    def frames_hash(self) -> str | None:
        """SHA-256 of the frames to render, when the trajectory carries any."""
        frames = self.render_frames()
        return digest(frames) if frames is not None else None

    def render_frames(self) -> np.ndarray | None:
        """The frames a video is encoded from: explicit frames, else image observations."""
        if self.frames is not None:
            return self.frames
        return self.obs if self.obs.ndim == 4 else None


def digest(*arrays: np.ndarray | None) -> str:
    """A content hash over arrays, order, dtypes and shapes."""
    h = hashlib.sha256()
    for arr in arrays:
        if arr is None:
            h.update(b"none;")
            continue
        h.update(f"{arr.dtype.str}{arr.shape};".encode())
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()


def validate(
    raw: Mapping[str, Any], project: Project, max_steps: int, where: str
) -> TrajectoryArrays:
    """Check one raw trajectory (lists or arrays) against ``project``'s spec.

    Raises:
        InvalidInput: Naming ``where`` and the field: wrong shape or dtype, NaN/Inf, too short
            or too long, states without a simulator, malformed frames.
    """
    obs = _observations(raw.get("obs"), project, f"{where}.obs")
    steps = obs.shape[0]
    if steps < project.segment_length:
        raise InvalidInput(
            f"{where}.obs", f"{steps} steps, fewer than the segment length {project.segment_length}"
        )
    if steps > max_steps:
        raise InvalidInput(f"{where}.obs", f"{steps} steps, more than the limit {max_steps}")
    actions = _numeric(raw.get("actions"), f"{where}.actions", np.float32)
    _expect_shape(actions, (steps, project.action_dim), f"{where}.actions")
    states = None
    if raw.get("states") is not None:
        if project.simulator is None:
            raise InvalidInput(f"{where}.states", "this project has no simulator to render states")
        states = _numeric(raw["states"], f"{where}.states", np.float64)
        if states.ndim != 2 or states.shape[0] != steps:
            raise InvalidInput(
                f"{where}.states", f"expected shape ({steps}, k), got {states.shape}"
            )
    frames = None
    if raw.get("frames") is not None:
        frames = _frames(raw["frames"], steps, f"{where}.frames")
    return TrajectoryArrays(obs=obs, actions=actions, states=states, frames=frames)


def _observations(value: Any, project: Project, where: str) -> np.ndarray:
    shape = tuple(project.observation_shape)
    if project.observation_kind is ObservationKind.IMAGE:
        obs = _frames(value, None, where)
        if obs.shape[1:] != shape:
            raise InvalidInput(where, f"expected frames of shape {shape}, got {obs.shape[1:]}")
        return obs
    obs = _numeric(value, where, np.float32)
    if obs.ndim != 1 + len(shape) or obs.shape[1:] != shape:
        raise InvalidInput(
            where, f"expected shape (T, {', '.join(map(str, shape))}), got {obs.shape}"
        )
    return obs


def _numeric(value: Any, where: str, dtype: type[np.generic]) -> np.ndarray:
    if value is None:
        raise InvalidInput(where, "field required")
    try:
        arr = np.asarray(value)
    except ValueError as exc:
        raise InvalidInput(where, "ragged nested lists (rows of different lengths)") from exc
    if arr.dtype.kind not in "fiub" or arr.dtype.kind == "b":
        raise InvalidInput(where, f"expected numbers, got {arr.dtype.name} values")
    if arr.ndim < 2 or arr.shape[0] == 0:
        raise InvalidInput(where, f"expected a (T, ...) array with T >= 1, got shape {arr.shape}")
    out = arr.astype(dtype, copy=False)
    if not np.isfinite(out).all():
        step = int(np.flatnonzero(~np.isfinite(out.reshape(len(out), -1)).all(axis=1))[0])
        raise InvalidInput(where, f"contains NaN or Inf (first at step {step})")
    return out


def _frames(value: Any, steps: int | None, where: str) -> np.ndarray:
    is_bytes = isinstance(value, np.ndarray) and value.dtype == np.uint8
    arr = value if is_bytes else _numeric(value, where, np.float64)
    if arr.ndim != 4 or arr.shape[-1] != 3:
        raise InvalidInput(where, f"expected RGB frames (T, H, W, 3), got shape {arr.shape}")
    if steps is not None and arr.shape[0] != steps:
        raise InvalidInput(where, f"{arr.shape[0]} frames for {steps} steps")
    if not (1 <= arr.shape[1] <= MAX_FRAME_SIDE and 1 <= arr.shape[2] <= MAX_FRAME_SIDE):
        raise InvalidInput(where, f"frame size {arr.shape[1:3]} outside 1..{MAX_FRAME_SIDE}")
    if is_bytes:
        return arr
    if arr.min() < 0 or arr.max() > 255 or not np.array_equal(arr, np.round(arr)):
        raise InvalidInput(where, "pixel values must be integers in 0..255")
    return arr.astype(np.uint8)


def _expect_shape(arr: np.ndarray, shape: tuple[int, ...], where: str) -> None:
    if arr.shape != shape:
        raise InvalidInput(where, f"expected shape {shape}, got {arr.shape}")
