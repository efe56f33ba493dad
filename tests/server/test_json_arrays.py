"""JSON number arrays decoded straight to ndarray: the same values as json + numpy, less memory."""

from __future__ import annotations

import json
import tracemalloc
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from server.errors import InvalidInput
from server.trajectories.json_arrays import parse_array

FLOATS = st.floats(allow_nan=False, allow_infinity=False, width=64)


@given(
    arr=hnp.arrays(
        np.float64, hnp.array_shapes(min_dims=1, max_dims=4, min_side=1), elements=FLOATS
    ),
    indent=st.sampled_from([None, 1]),
)
def test_rectangular_arrays_read_as_json_and_numpy_read_them(
    arr: np.ndarray, indent: int | None
) -> None:
    text = json.dumps(arr.tolist(), indent=indent)
    out = parse_array(text.encode(), "obs")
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
def test_anything_but_a_rectangular_array_of_numbers_names_the_field(text: str) -> None:
    with pytest.raises(InvalidInput, match=r"^obs: "):
        parse_array(text.encode(), "obs")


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
