"""``.npz`` bodies read with a bound on what they expand to, checked before any array loads.

A few hundred KiB of zip can declare arrays of gigabytes; ``np.load`` would allocate them
before anything could refuse the request. The ``.npy`` headers carry each array's dtype and
shape, so the expanded size is known (and refused, with 413) before a byte is decompressed.
"""

from __future__ import annotations

import io
import math
import zipfile
from collections.abc import Collection
from typing import IO

import numpy as np

from server.errors import InvalidInput, PayloadTooLarge

_READ_ERRORS = (OSError, ValueError, EOFError, zipfile.BadZipFile, zipfile.LargeZipFile)


def load_npz(
    data: bytes, where: str, max_bytes: int, keys: Collection[str], *, strict: bool
) -> dict[str, np.ndarray]:
    """The arrays named ``keys`` of an ``.npz`` archive, at most ``max_bytes`` in all.

    Args:
        data: The archive.
        where: How errors name the archive (``files[0] (a.npz)``, ``body``).
        max_bytes: Bound on the summed ``nbytes`` of the loaded arrays.
        keys: The array names to load.
        strict: Refuse arrays not in ``keys`` (else they are skipped unread).

    Raises:
        InvalidInput: Not a zip of ``.npy`` arrays, an object array, or an unknown key.
        PayloadTooLarge: The arrays' headers declare more than ``max_bytes``.
    """
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            members = _members(archive, where, keys, strict)
            total = sum(_declared_bytes(archive, name, f"{where}: {key}") for key, name in members)
            if total > max_bytes:
                raise PayloadTooLarge(
                    f"{where}: the arrays expand to {total} bytes, more than {max_bytes}"
                )
            return {key: _read(archive, name) for key, name in members}
    except _READ_ERRORS as exc:
        raise InvalidInput(where, f"not a readable .npz archive without objects ({exc})") from exc


def _members(
    archive: zipfile.ZipFile, where: str, keys: Collection[str], strict: bool
) -> list[tuple[str, str]]:
    named = {name.removesuffix(".npy"): name for name in archive.namelist()}
    unknown = sorted(set(named) - set(keys))
    if strict and unknown:
        raise InvalidInput(where, f"unknown key(s) {', '.join(unknown)}")
    return [(key, name) for key, name in named.items() if key in keys]


def _declared_bytes(archive: zipfile.ZipFile, name: str, where: str) -> int:
    with archive.open(name) as fh:
        shape, dtype = _header(fh)
    if dtype.hasobject:
        raise InvalidInput(where, "object arrays are not accepted")
    return math.prod(shape) * dtype.itemsize


def _header(fh: IO[bytes]) -> tuple[tuple[int, ...], np.dtype[np.generic]]:
    version = np.lib.format.read_magic(fh)
    if version == (1, 0):
        shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
    elif version == (2, 0):
        shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
    else:
        raise ValueError(f".npy format version {version} is not supported")
    return shape, dtype


def _read(archive: zipfile.ZipFile, name: str) -> np.ndarray:
    with archive.open(name) as fh:
        arr: np.ndarray = np.lib.format.read_array(fh, allow_pickle=False)
    return arr
