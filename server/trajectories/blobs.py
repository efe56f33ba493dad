"""The stored form of a trajectory's arrays: one compressed npz blob per row.

FastAPI-free (the worker's render task reads the blobs); validation lives in
:mod:`server.trajectories.arrays`.
"""

from __future__ import annotations

import io

import numpy as np


def pack(obs: np.ndarray, actions: np.ndarray, states: np.ndarray | None = None) -> bytes:
    """The stored blob: compressed npz of obs, actions and (when present) states."""
    buf = io.BytesIO()
    parts = {"obs": obs, "actions": actions}
    if states is not None:
        parts["states"] = states
    np.savez_compressed(buf, **parts)  # type: ignore[arg-type]
    return buf.getvalue()


def unpack(blob: bytes) -> dict[str, np.ndarray]:
    """Inverse of :func:`pack`."""
    with np.load(io.BytesIO(blob), allow_pickle=False) as archive:
        return {k: archive[k] for k in archive.files}
