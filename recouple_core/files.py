"""Files written whole or not at all, safe with several writers of the same path.

The caches under a data directory (play data, preference pairs, oracle episodes, embeddings)
are built by whichever process needs them first, and the policy tables run their parts as
processes side by side, so two processes may write one file at once. Each writer writes a
temporary file of its own beside the target (``tempfile.mkstemp``: a name no other writer
has), then renames it into place (``os.replace``, atomic on one file system): a reader sees
either no file or a whole one, the last writer's, and a killed run leaves no truncated file.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np


@contextlib.contextmanager
def replacing(path: str | Path) -> Iterator[IO[bytes]]:
    """A binary file handle whose contents become ``path`` when the block ends without error
    (the temporary file is removed otherwise). Makes ``path``'s directory when missing."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            yield fh
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def save_npz(path: str | Path, **arrays: Any) -> Path:
    """``numpy.savez_compressed`` of ``arrays`` to ``path``, whole or not at all."""
    with replacing(path) as fh:
        np.savez_compressed(fh, **arrays)
    return Path(path)


def save_text(path: str | Path, text: str) -> Path:
    """``text`` (UTF-8) to ``path``, whole or not at all."""
    with replacing(path) as fh:
        fh.write(text.encode())
    return Path(path)
