"""JSON arrays of numbers decoded straight to ``ndarray``, never as Python float lists.

A list of Python floats costs about 32 bytes a number, in small blocks the process keeps
after the request; here a lookup table finds the text's brackets and commas, vectorised passes
over them check the nesting is rectangular, and the numbers are parsed in C, a chunk at a
time. Beyond the result, the transient memory is a few bytes per number, freed at once.

Small arrays (at most ``SMALL_ARRAY_BYTES`` of text, about 13k numbers: one scoring request's
trajectory) take a faster road: msgspec decodes them to nested lists of exactly the array's
depth (booleans, strings and nulls refused by type), then numpy packs them. That costs at most
a few MB while it lasts and is 5-6 times faster on a 64-step trajectory (bench/scoring.py).
Whatever the fast road refuses is parsed again by the vectorised one, so that every refusal
reads the same whatever the size.
"""

from __future__ import annotations

import math
import re
from typing import Any, TypeVar

import msgspec
import numpy as np

from server.errors import InvalidInput

T = TypeVar("T")
_OPEN, _CLOSE, _COMMA = 1, 2, 3  # byte classes; 0 is everything else
_CLASSES = np.zeros(256, np.uint8)
_CLASSES[[ord("["), ord("]"), ord(",")]] = [_OPEN, _CLOSE, _COMMA]
_WHITESPACE = np.zeros(256, np.uint8)
_WHITESPACE[list(b" \t\n\r")] = 1
_CHUNK = 1 << 20  # bytes of number text parsed at once
_NUMBER_TEXT = np.arange(256, dtype=np.uint8)
_NUMBER_TEXT[[ord("["), ord("]")]] = ord(" ")  # what np.fromstring reads: numbers and commas
SMALL_ARRAY_BYTES = 1 << 18
_LEADING = re.compile(rb"[\s\[]*")  # the opening brackets: their count is the depth
_MAX_SMALL_DEPTH = 6


def _nested(depth: int) -> Any:
    return float if depth == 0 else list[_nested(depth - 1)]  # type: ignore[misc]


_LIST_DECODERS = {d: msgspec.json.Decoder(_nested(d)) for d in range(1, _MAX_SMALL_DEPTH + 1)}


def parse_array(raw: bytes | memoryview, field: str) -> np.ndarray:
    """A JSON array of numbers (nested to any depth, rectangular) as a float64 array.

    Args:
        raw: The text of one JSON value, already checked to be valid JSON (msgspec's
            ``Raw``), optionally surrounded by whitespace.
        field: How errors name the field.

    Raises:
        InvalidInput: Naming ``field``: not an array, ragged or empty rows, or a value that is
            not a number (strings, booleans and null included).
    """
    if len(raw) <= SMALL_ARRAY_BYTES:
        small = _small_array(raw)
        if small is not None:
            return small
    codes = np.frombuffer(raw, np.uint8)
    where = _structural(codes)
    kind = _CLASSES[codes[where]]
    steps = (kind == _OPEN).astype(np.int32) - (kind == _CLOSE)
    depth = np.cumsum(steps, dtype=np.int32)  # nesting after each bracket or comma
    if not _one_array(codes, where, kind, depth):
        raise InvalidInput(field, "must be an array (of arrays) of numbers")
    ndim = int(depth.max())
    shape = tuple(_dimension(kind, depth, level, ndim, field) for level in range(1, ndim + 1))
    if shape[-1] == 1:
        _check_filled(codes, where, kind, field)
    commas = where[kind == _COMMA]
    del where, kind, depth
    return _numbers(codes, commas, shape, field)


def _small_array(raw: bytes | memoryview) -> np.ndarray | None:
    """The array by msgspec and numpy, or None for anything but a non-empty rectangular one."""
    match = _LEADING.match(raw)
    depth = match.group().count(b"[") if match else 0
    if not 1 <= depth <= _MAX_SMALL_DEPTH:
        return None
    try:
        arr = np.array(_LIST_DECODERS[depth].decode(raw), dtype=np.float64)
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError, OverflowError):
        return None  # ragged rows, a non-number, or not one array: the slow road says which
    return arr if arr.ndim == depth and arr.size else None


def _structural(codes: np.ndarray) -> np.ndarray:
    """Positions of the brackets and commas, classified a chunk of text at a time."""
    parts = [
        (np.flatnonzero(_CLASSES[codes[start : start + _CHUNK]]) + start).astype(np.int32)
        for start in range(0, len(codes), _CHUNK)
    ]
    return np.concatenate(parts) if parts else np.empty(0, np.int32)


def _numbers(
    codes: np.ndarray, commas: np.ndarray, shape: tuple[int, ...], field: str
) -> np.ndarray:
    """The numbers in order, parsed a chunk of text at a time (cut at commas) into the result."""
    out = np.empty(math.prod(shape), np.float64)
    cuts = commas[np.unique(np.searchsorted(commas, np.arange(1, len(codes), _CHUNK)))[:-1]]
    filled = 0
    for start, end in zip([-1, *cuts.tolist()], [*cuts.tolist(), len(codes)], strict=True):
        text = _NUMBER_TEXT[codes[start + 1 : end]].tobytes()  # bytes: numpy reads to its NUL
        try:
            chunk = np.fromstring(text, np.float64, sep=",")
        except ValueError as exc:
            raise InvalidInput(field, "must hold numbers only") from exc
        if filled + chunk.size > out.size:
            raise InvalidInput(field, "must hold numbers only")
        out[filled : filled + chunk.size] = chunk
        filled += chunk.size
    if filled != out.size:
        raise InvalidInput(field, "must hold numbers only")
    return out.reshape(shape)


def _check_filled(codes: np.ndarray, where: np.ndarray, kind: np.ndarray, field: str) -> None:
    """Innermost arrays of one element each hold a value (``np.fromstring`` reads "" as -1)."""
    inner = np.flatnonzero((kind[:-1] == _OPEN) & (kind[1:] == _CLOSE))
    text = np.cumsum(_WHITESPACE[codes] == 0, dtype=np.int64)  # non-blank bytes so far
    if (text[where[inner + 1]] - text[where[inner]] <= 1).any():  # only the "]" itself
        raise InvalidInput(field, "must not hold empty arrays")


def _one_array(codes: np.ndarray, where: np.ndarray, kind: np.ndarray, depth: np.ndarray) -> bool:
    """The value is one array: it opens first and closes last."""
    if len(codes) >= 2**31:
        return False  # positions are int32 (bodies are far smaller)
    if len(where) < 2 or kind[0] != _OPEN or depth[-1] != 0 or (depth[:-1] <= 0).any():
        return False
    outside = np.concatenate([codes[: where[0]], codes[where[-1] + 1 :]])
    return bool(_WHITESPACE[outside].all())


def _dimension(kind: np.ndarray, depth: np.ndarray, level: int, ndim: int, field: str) -> int:
    """The common length of the arrays at nesting ``level`` (1: the outermost)."""
    at_level = depth == level
    opens, commas = (kind == _OPEN) & at_level, (kind == _COMMA) & at_level
    # An element of an outer array begins after "[" or ",", and must itself open an array.
    if level < ndim and ((opens | commas)[:-1] & (kind[1:] != _OPEN)).any():
        raise InvalidInput(field, "must be a rectangular array (rows nested to one depth)")
    owner = np.cumsum(opens, dtype=np.int32) - 1  # the array at this level of each character
    per_array = np.bincount(owner[commas], minlength=int(opens.sum()))
    if (per_array != per_array[0]).any():
        raise InvalidInput(field, "must be a rectangular array (ragged: rows of different lengths)")
    return int(per_array[0]) + 1


_NON_FINITE = re.compile(rb"-?Infinity|NaN")


def decode_json(decoder: msgspec.json.Decoder[T], content: bytes) -> T:
    """``decoder.decode(content)``, reading JSON's missing NaN and Infinity as overflows.

    Python's json module writes them; read as ``1e999`` (infinite), the refusal then names the
    field that holds them rather than the whole body.

    Raises:
        InvalidInput: Not UTF-8 JSON, or a field of the wrong type (named by its path).
    """
    try:
        try:
            return decoder.decode(content)
        except msgspec.DecodeError:
            if _NON_FINITE.search(content) is None:
                raise
        return decoder.decode(_NON_FINITE.sub(b"1e999", content))
    except msgspec.ValidationError as exc:
        message, _, path = str(exc).partition(" - at `$")
        raise InvalidInput(path.rstrip("`").lstrip(".") or "body", message) from exc
    except msgspec.DecodeError as exc:
        raise InvalidInput("body", f"not valid UTF-8 JSON ({exc})") from exc
