"""JSON number arrays decoded straight to ndarray: the same values as json + numpy, less memory."""

from __future__ import annotations

import json
import tracemalloc
from collections.abc import Callable
from unittest import mock

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from server.errors import InvalidInput
from server.trajectories import json_arrays
from server.trajectories.json_arrays import parse_array

FLOATS = st.floats(allow_nan=False, allow_infinity=False, width=64)
ROADS = ["small", "vectorised"]  # small arrays take msgspec's road unless it is closed


def parse_by(road: str, text: bytes) -> np.ndarray:
    """``parse_array(text, "obs")``, with the small-array road closed for "vectorised"."""
    limit = json_arrays.SMALL_ARRAY_BYTES if road == "small" else -1
    with mock.patch.object(json_arrays, "SMALL_ARRAY_BYTES", limit):
        return parse_array(text, "obs")


@given(
    arr=hnp.arrays(
        np.float64, hnp.array_shapes(min_dims=1, max_dims=4, min_side=1), elements=FLOATS
    ),
    indent=st.sampled_from([None, 1]),
)
@pytest.mark.parametrize("road", ROADS)
def test_rectangular_arrays_read_as_json_and_numpy_read_them(
    road: str, arr: np.ndarray, indent: int | None
) -> None:
    text = json.dumps(arr.tolist(), indent=indent)
    out = parse_by(road, text.encode())
    np.testing.assert_array_equal(out, np.array(json.loads(text), dtype=np.float64))


@pytest.mark.parametrize(
    "text",
    [
        "[[1, 2], [3, 4, 5], [6]]",
        "[[1, 2], [3]]",
        "[[1, 2], 3]",
        "[[[1], [2]], [[3, 4], [5]]]",
        "[]",
        "[[]]",
        "[true, 1]",
        '["1", 2]',
        "[null]",
        '[{"a": 1}]',
        "[[1], 2]",
        "[[[1, 2]], [3, 4]]",
        "3",
        '"[1, 2]"',
    ],
)
@pytest.mark.parametrize("road", ROADS)
def test_anything_but_a_rectangular_array_of_numbers_names_the_field(road: str, text: str) -> None:
    with pytest.raises(InvalidInput, match=r"^obs: "):
        parse_by(road, text.encode())


def test_a_trajectory_takes_the_small_road() -> None:
    text = json.dumps(np.arange(64 * 39, dtype=float).reshape(64, 39).tolist()).encode()
    with mock.patch.object(json_arrays, "_structural", side_effect=AssertionError):
        assert parse_array(text, "obs").shape == (64, 39)


def _peak_bytes(decode: Callable[[], np.ndarray]) -> int:
    tracemalloc.start()
    try:
        decode()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_decoding_holds_no_python_floats() -> None:
    rng = np.random.default_rng(0)
    text = json.dumps(rng.normal(size=(20_000, 39)).tolist()).encode()  # 780k numbers, 16 MB
    ours = _peak_bytes(lambda: parse_array(text, "obs"))
    lists = _peak_bytes(lambda: np.asarray(json.loads(text)))
    # Lists of Python floats cost 32 bytes a number (25 MB here) on top of the array; the
    # decoder needs about the text's size (its byte classes, then the numbers' text).
    assert ours < len(text) + 2 * 780_000 * 8 < lists, (ours, lists)
