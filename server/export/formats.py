"""Exports for other tools, written from the same ``PreferenceData`` as the npz file.

- ``parquet``: a Hugging Face ``datasets`` table (``load_dataset("parquet", data_files=...)``),
  one row per answer, each segment array a nested fixed-size list.
- ``imitation``: the pickle that imitation's ``PreferenceDataset.save`` writes and
  ``PreferenceDataset.load`` reads, written without importing imitation (its classes are
  named by their import paths). Fragment 1 is segment A, the preference is our label. An
  imitation fragment has one more observation than actions, so each keeps the segment's T
  observations and its first T - 1 actions; the rewards, unknown, are zeros.
"""

from __future__ import annotations

import io
import json
import pickle
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from recouple_core.dataset import PreferenceData

SEGMENT_COLUMNS = ("obs_a", "act_a", "obs_b", "act_b")
PARQUET_META_KEY = b"recouple"


def tensor_column(values: np.ndarray) -> pa.Array:
    """(N, *shape) values as N nested fixed-size lists of that shape (row-major)."""
    column: pa.Array = pa.array(np.ascontiguousarray(values).reshape(-1))
    for size in reversed(values.shape[1:]):
        column = pa.FixedSizeListArray.from_arrays(column, int(size))
    return column


def parquet_table(data: PreferenceData) -> pa.Table:
    """The dataset as a table: ids, task, label (1: A preferred), rationale, segments.

    The dataset's metadata (project, dropped answers, excluded annotators) rides along as
    JSON under the schema metadata key ``recouple``.
    """
    meta = dict(data.meta)
    columns: dict[str, pa.Array] = {
        "annotation_id": pa.array(meta.get("annotation_ids", []), pa.string()),
        "annotator_id": pa.array(meta.get("annotator_ids", []), pa.string()),
        "task": pa.array([data.task_texts[i] for i in data.task_id], pa.string()),
        "label": pa.array(data.label, pa.float32()),
        "rationale": pa.array([str(r) for r in data.rationale], pa.string()),
    }
    for key in SEGMENT_COLUMNS:
        columns[key] = tensor_column(np.asarray(getattr(data, key)))
    table = pa.table(columns)
    return table.replace_schema_metadata({PARQUET_META_KEY: json.dumps(meta, default=str)})


def parquet_bytes(data: PreferenceData) -> bytes:
    """The Parquet file of :func:`parquet_table`."""
    sink = pa.BufferOutputStream()
    pq.write_table(parquet_table(data), sink)
    return bytes(sink.getvalue().to_pybytes())


IMITATION_DATASET = ("imitation.algorithms.preference_comparisons", "PreferenceDataset")
IMITATION_FRAGMENT = ("imitation.data.types", "TrajectoryWithRew")


@dataclass(frozen=True)
class _ClassPath:
    """A class pickled by its import path (never imported here)."""

    module: str
    name: str


@dataclass(frozen=True)
class _Instance:
    """An object pickled as ``cls.__new__(cls)`` followed by ``__dict__`` = ``state``."""

    cls: _ClassPath
    state: dict[str, Any]


# The pure-Python pickler: its ``dispatch`` table takes per-type writers (typeshed lacks it).
_PurePickler: Any = pickle._Pickler


class _ImitationPickler(_PurePickler):  # type: ignore[misc]
    """The pure-Python pickler with writers for the two stand-ins above."""

    dispatch = _PurePickler.dispatch.copy()

    def save_class_path(self, obj: _ClassPath) -> None:
        self.write(pickle.GLOBAL + f"{obj.module}\n{obj.name}\n".encode())

    def save_instance(self, obj: _Instance) -> None:
        self.save(obj.cls)
        self.write(pickle.EMPTY_TUPLE + pickle.NEWOBJ)
        self.save(obj.state)
        self.write(pickle.BUILD)

    dispatch[_ClassPath] = save_class_path
    dispatch[_Instance] = save_instance


def _fragment(obs: np.ndarray, acts: np.ndarray) -> _Instance:
    state = {
        "obs": np.ascontiguousarray(obs),
        "acts": np.ascontiguousarray(acts[:-1]),
        "infos": None,
        "terminal": False,
        "rews": np.zeros(len(acts) - 1, dtype=np.float32),
    }
    return _Instance(_ClassPath(*IMITATION_FRAGMENT), state)


def imitation_bytes(data: PreferenceData) -> bytes:
    """imitation's ``PreferenceDataset`` pickle of the labelled pairs.

    Raises:
        ValueError: If segments are shorter than 2 steps (a fragment needs an action).
    """
    if data.segment_length < 2:
        raise ValueError("imitation fragments need segments of at least 2 steps")
    obs_a, obs_b = np.asarray(data.obs_a), np.asarray(data.obs_b)
    state = {
        "max_size": None,
        "fragments1": [_fragment(o, a) for o, a in zip(obs_a, data.act_a, strict=True)],
        "fragments2": [_fragment(o, a) for o, a in zip(obs_b, data.act_b, strict=True)],
        "preferences": data.label.astype(np.float32),
    }
    buffer = io.BytesIO()
    _ImitationPickler(buffer, protocol=4).dump(_Instance(_ClassPath(*IMITATION_DATASET), state))
    return buffer.getvalue()
