"""Exports for other tools, written from the same ``PreferenceData`` as the npz file.

- ``parquet``: a Hugging Face ``datasets`` table (``load_dataset("parquet", data_files=...)``),
  one row per answer, each segment array a nested fixed-size list.
"""

from __future__ import annotations

import json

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
