"""The preference file format: round trip, and bad files named by pair and field."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from recouple_core.dataset import DatasetError, PreferenceData, concat_preferences, load_preferences
from recouple_core.testing import make_random_pairs


def _write(path: Path, data: PreferenceData, **override: Any) -> Path:
    fields = {
        "obs_a": data.obs_a,
        "act_a": data.act_a,
        "obs_b": data.obs_b,
        "act_b": data.act_b,
        "label": data.label,
        "task_id": data.task_id,
        "task_texts": np.asarray(data.task_texts),
        "rationale": data.rationale,
    }
    fields.update(override)
    fields = {k: v for k, v in fields.items() if v is not None}
    np.savez(path, **fields)
    return path


def test_round_trip(rng: np.random.Generator, tmp_path: Path) -> None:
    data = make_random_pairs(rng, 10, rationale_fraction=0.5)
    loaded = load_preferences(data.save(tmp_path / "d.npz"))
    for key in ("obs_a", "act_a", "obs_b", "act_b", "label", "task_id", "rationale"):
        np.testing.assert_array_equal(getattr(loaded, key), getattr(data, key))
    assert loaded.task_texts == data.task_texts and loaded.task_names == data.task_names
    assert loaded.meta["format_version"] == 1


def test_image_pairs_are_accepted(rng: np.random.Generator) -> None:
    frames = rng.integers(0, 255, (2, 3, 8, 8, 3), dtype=np.uint8)
    data = PreferenceData(
        obs_a=frames,
        act_a=np.zeros((2, 3, 4)),
        obs_b=frames,
        act_b=np.zeros((2, 3, 4)),
        label=np.array([1, 0]),
        task_id=np.array([0, 0]),
        task_texts=("t",),
    )
    assert data.is_image and data.obs_shape == (8, 8, 3)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"label": np.array([1, 0, 0.3, 1, 1, 0, 0, 1, 1, 0], np.float32)}, "pair 2, field label"),
        ({"task_id": np.array([0, 1, 0, 7, 0, 0, 0, 0, 0, 0])}, "pair 3, field task_id"),
        ({"act_b": np.zeros((10, 4, 3), np.float32)}, "field act_b: shape"),
        ({"obs_a": np.zeros((10, 4), np.float32)}, "field obs_a"),
        ({"label": None}, "missing field(s) label"),
        ({"obs_b": np.full((10, 4, 6), "x")}, "field obs_b"),
        ({"rationale": np.array(["a"] * 9)}, "field rationale"),
        ({"task_id": np.zeros(10, np.float32)}, "field task_id: expected integers"),
    ],
)
def test_bad_files_name_the_field(
    rng: np.random.Generator, tmp_path: Path, override: dict[str, Any], message: str
) -> None:
    path = _write(tmp_path / "bad.npz", make_random_pairs(rng, 10), **override)
    with pytest.raises(DatasetError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_preferences(path)


def test_nan_is_reported_with_its_pair(rng: np.random.Generator, tmp_path: Path) -> None:
    data = make_random_pairs(rng, 10)
    obs = data.obs_b.copy()
    obs[6, 1, 2] = np.inf
    with pytest.raises(DatasetError, match="pair 6, field obs_b: contains NaN or Inf"):
        load_preferences(_write(tmp_path / "nan.npz", data, obs_b=obs))


def test_not_an_archive(tmp_path: Path) -> None:
    (tmp_path / "x.npz").write_text("hello")
    with pytest.raises(DatasetError, match="not a readable"):
        load_preferences(tmp_path / "x.npz")
    with pytest.raises(DatasetError, match="no such file"):
        load_preferences(tmp_path / "missing.npz")


def test_object_arrays_are_refused(rng: np.random.Generator, tmp_path: Path) -> None:
    data = make_random_pairs(rng, 10)
    path = _write(tmp_path / "obj.npz", data, rationale=np.array([None] * 10, dtype=object))
    with pytest.raises(DatasetError, match="object arrays"):
        load_preferences(path)


def test_concat_merges_task_tables(rng: np.random.Generator) -> None:
    a = make_random_pairs(rng, 4, tasks=("x", "y"))
    b = make_random_pairs(rng, 6, tasks=("y", "z"))
    both = concat_preferences([a, b])
    assert both.task_texts == ("x", "y", "z") and both.n_pairs == 10
    texts = [both.task_texts[i] for i in both.task_id]
    assert texts == [a.task_texts[i] for i in a.task_id] + [b.task_texts[i] for i in b.task_id]
