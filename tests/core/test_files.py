"""Files written whole or not at all (recouple_core.files), with several writers at once."""

from __future__ import annotations

import multiprocessing as mp
from pathlib import Path

import numpy as np
import pytest

from recouple_core.files import replacing, save_npz, save_text


def _array(value: int) -> np.ndarray:
    # Incompressible and of a different size per writer: mixed writes would show.
    return np.random.default_rng(value).integers(0, 2**62, 100_000 + 5_000 * value)


def _write_many(path: str, value: int, times: int) -> None:
    for _ in range(times):
        save_npz(path, x=_array(value))


def test_concurrent_writers_leave_one_whole_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "cache" / "data.npz"  # the directory is made
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_write_many, args=(str(path), v, 30)) for v in (1, 2, 3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    with np.load(path) as data:
        x = data["x"]
    assert any(np.array_equal(x, _array(v)) for v in (1, 2, 3))  # one writer's, not a mix
    assert [p.name for p in path.parent.iterdir()] == ["data.npz"]


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    path = save_text(tmp_path / "a.json", '{"old": true}')
    with pytest.raises(RuntimeError, match="killed"), replacing(path) as fh:
        fh.write(b'{"new"')
        raise RuntimeError("killed mid-write")
    assert path.read_text() == '{"old": true}'
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]
