"""A service for the experiment: the one at ``--url``, or a fresh local one started here.

A local service is ``recouple serve --worker`` (the API and an embedded Celery worker on a
SQLite database and broker) in a temporary data folder, with an admin token made by
``recouple admin create-token``: the same commands a deployment runs. Placeholder videos are
rendered on the API's threads (``RECOUPLE_RENDER_IN_API``), and ``RECOUPLE_SEED`` seeds the
left/right coin flips, so a run is reproducible.
"""

from __future__ import annotations

import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Service:
    """Where the service answers and an admin token for it."""

    url: str
    admin_token: str


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_healthy(url: str, proc: subprocess.Popen[bytes], timeout: float) -> None:
    import httpx

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the service exited with {proc.returncode}")
        try:
            if httpx.get(f"{url}/api/v1/health", timeout=2).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.3)
    raise RuntimeError(f"the service did not answer at {url} within {timeout} s")


@contextmanager
def local_service(log_path: Path, seed: int = 0, keep_dir: Path | None = None) -> Iterator[Service]:
    """Start ``recouple serve --worker`` on a free port; stop it (and its worker) on exit.

    Args:
        log_path: Where the service's output goes.
        seed: ``RECOUPLE_SEED``.
        keep_dir: A data folder to use and keep; a temporary one (removed) by default.
    """
    data_dir = keep_dir or Path(tempfile.mkdtemp(prefix="recouple-label-efficiency-"))
    data_dir.mkdir(parents=True, exist_ok=True)
    port = _free_port()
    token = "rcp_" + secrets.token_hex(24)
    env = {
        **os.environ,
        "RECOUPLE_DATA_DIR": str(data_dir),
        "RECOUPLE_DATABASE_URL": f"sqlite:///{data_dir / 'recouple.db'}",
        "RECOUPLE_RENDER_IN_API": "true",
        "RECOUPLE_SEED": str(seed),
        "RECOUPLE_RELAY_SECONDS": "1",
    }
    cli = [sys.executable, "-m", "recouple.cli"]
    subprocess.run([*cli, "admin", "migrate"], env=env, check=True, capture_output=True)
    make_token = [*cli, "admin", "create-token", "--name", "bench", "--token", token]
    subprocess.run(make_token, env=env, check=True, capture_output=True)
    url = f"http://127.0.0.1:{port}"
    with open(log_path, "ab") as log:
        serve = [*cli, "serve", "--worker", "--no-migrate", "--port", str(port)]
        proc = subprocess.Popen(serve, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            _wait_healthy(url, proc, 900)  # a loaded machine starts it slowly
            yield Service(url, token)
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            if keep_dir is None:
                shutil.rmtree(data_dir, ignore_errors=True)
