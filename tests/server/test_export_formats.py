"""Exports for other tools, each read back and compared with the npz dataset."""

from __future__ import annotations

import io
import json
import pickle
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from fastapi import FastAPI
from fastapi.testclient import TestClient

from recouple_core.dataset import PreferenceData, load_preferences
from tests.server.factories import auth, labelling_setup, next_query

CHOICES = ["left", "right", "equal", "skip", "left", "right"]


def _labelled_project(client: TestClient, app: FastAPI) -> tuple[str, str]:
    admin, project_id, token = labelling_setup(client, app, n_pairs=len(CHOICES))
    for i, choice in enumerate(CHOICES):
        query_id = next_query(client, token, project_id)["query"]["query_id"]
        resp = client.post(
            f"/api/v1/queries/{query_id}/annotation",
            json={"choice": choice, "rationale": f"reason {i}" if i % 2 else ""},
            headers=auth(token),
        )
        assert resp.status_code == 201
    return admin, project_id


def _export(client: TestClient, admin: str, project_id: str, fmt: str) -> bytes:
    resp = client.get(
        f"/api/v1/projects/{project_id}/export", params={"format": fmt}, headers=auth(admin)
    )
    assert resp.status_code == 200, resp.text
    return resp.content


def _npz(client: TestClient, admin: str, project_id: str, tmp_path: Path) -> PreferenceData:
    path = tmp_path / "labels.npz"
    path.write_bytes(_export(client, admin, project_id, "npz"))
    return load_preferences(path)


def _array(column: pa.ChunkedArray) -> np.ndarray:
    """Nested fixed-size lists back to one (N, *shape) array."""
    values: pa.Array = column.combine_chunks()
    shape = [len(values)]
    while pa.types.is_fixed_size_list(values.type):
        shape.append(values.type.list_size)
        values = values.flatten()
    return values.to_numpy().reshape(shape)


def test_parquet_round_trip(client: TestClient, app: FastAPI, tmp_path: Path) -> None:
    admin, project_id = _labelled_project(client, app)
    data = _npz(client, admin, project_id, tmp_path)
    table = pq.read_table(io.BytesIO(_export(client, admin, project_id, "parquet")))
    assert table.num_rows == data.n_pairs == 5  # one row per answer, the skip dropped
    for key in ("obs_a", "act_a", "obs_b", "act_b"):
        np.testing.assert_array_equal(_array(table[key]), np.asarray(getattr(data, key)))
        assert _array(table[key]).dtype == np.float32
    np.testing.assert_array_equal(table["label"].to_numpy(), data.label)
    assert table["rationale"].to_pylist() == list(data.rationale)
    assert table["task"].to_pylist() == [data.task_texts[0]] * 5
    assert table["annotation_id"].to_pylist() == data.meta["annotation_ids"]
    assert table["annotator_id"].to_pylist() == data.meta["annotator_ids"]
    meta = json.loads(table.schema.metadata[b"recouple"])
    assert meta["project_id"] == project_id and meta["dropped"] == {"skip": 1, "both_bad": 0}


class _Loaded:
    """Stands in for an imitation class when reading its pickle: keeps the state."""


class _ImitationReader(pickle.Unpickler):
    """Reads imitation's pickle without imitation: its two classes become ``_Loaded``."""

    seen: ClassVar[set[str]] = set()

    def find_class(self, module: str, name: str) -> Any:
        path = f"{module}.{name}"
        if module.startswith("imitation"):
            assert path in IMITATION_CLASSES, path
            self.seen.add(path)
            return type(name, (_Loaded,), {})
        assert module.split(".")[0] in ("numpy", "copyreg", "builtins"), path
        return super().find_class(module, name)


IMITATION_CLASSES = {
    "imitation.algorithms.preference_comparisons.PreferenceDataset",
    "imitation.data.types.TrajectoryWithRew",
}


def test_imitation_round_trip(client: TestClient, app: FastAPI, tmp_path: Path) -> None:
    admin, project_id = _labelled_project(client, app)
    data = _npz(client, admin, project_id, tmp_path)
    raw = _export(client, admin, project_id, "imitation")
    loaded = _ImitationReader(io.BytesIO(raw)).load()
    assert _ImitationReader.seen == IMITATION_CLASSES
    assert type(loaded).__name__ == "PreferenceDataset" and loaded.max_size is None
    np.testing.assert_array_equal(loaded.preferences, data.label)
    assert loaded.preferences.dtype == np.float32
    for fragments, obs, acts in (
        (loaded.fragments1, data.obs_a, data.act_a),
        (loaded.fragments2, data.obs_b, data.act_b),
    ):
        assert len(fragments) == data.n_pairs
        for fragment, o, a in zip(fragments, np.asarray(obs), acts, strict=True):
            assert type(fragment).__name__ == "TrajectoryWithRew"
            np.testing.assert_array_equal(fragment.obs, o)
            np.testing.assert_array_equal(fragment.acts, a[:-1])
            assert len(fragment.obs) == len(fragment.acts) + 1  # imitation's invariant
            assert fragment.rews.shape == (len(a) - 1,) and fragment.infos is None
