"""The served process's import-time heap is frozen out of the garbage collector's view."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

# In a fresh interpreter: the test process has long since frozen its own heap (or not).
SCRIPT = textwrap.dedent(
    """
    import gc, sys
    from fastapi.testclient import TestClient
    from server.config import Settings
    from server.main import create_app

    def app():
        return create_app(Settings(database_url="sqlite:///" + sys.argv[1], data_dir=sys.argv[2]))

    assert gc.get_freeze_count() == 0
    with TestClient(app()) as c:
        assert c.get("/api/v1/health").status_code == 200
        frozen, watched = gc.get_freeze_count(), len(gc.get_objects())
    with TestClient(app()):
        again = gc.get_freeze_count()
    print(frozen, watched, again)
    """
)


def test_the_first_app_freezes_the_startup_heap_once(tmp_path: Path) -> None:
    db, data = tmp_path / "a.db", tmp_path / "data"
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(db), str(data)],
        capture_output=True,
        text=True,
        check=True,
        cwd=Path(__file__).resolve().parents[2],
    ).stdout.split()
    frozen, watched, again = map(int, out)
    # Most of the heap (the imports) is out of every full collection's walk.
    assert frozen > 4 * watched
    # Once per process: a later app's objects are collected as usual (frozen objects still die
    # by reference count, so the count can only fall).
    assert again <= frozen
