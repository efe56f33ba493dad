"""Real Celery workers as subprocesses, and polling helpers for the tests that use them."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TypeVar

ROOT = Path(__file__).resolve().parents[2]
T = TypeVar("T")


def worker_env(database_url: str, data_dir: Path, broker_url: str, queue: str) -> dict[str, str]:
    """Environment of a test worker: quick heartbeats, relay and stale detection."""
    return {
        **os.environ,
        "RECOUPLE_DATABASE_URL": database_url,
        "RECOUPLE_DATA_DIR": str(data_dir),
        "RECOUPLE_BROKER_URL": broker_url,
        "RECOUPLE_RESULT_BACKEND": f"db+sqlite:///{data_dir / 'results.sqlite3'}",
        "RECOUPLE_QUEUE": queue,
        "RECOUPLE_HEARTBEAT_SECONDS": "0.5",
        "RECOUPLE_STALE_AFTER_SECONDS": "4",
        "RECOUPLE_REDISPATCH_SECONDS": "3",
        "RECOUPLE_RELAY_SECONDS": "0.5",
        "RECOUPLE_BROKER_POLLING_INTERVAL": "0.05",
        "HF_HUB_OFFLINE": "1",
        "TRANSFORMERS_OFFLINE": "1",
        "OMP_NUM_THREADS": "1",
    }


@contextmanager
def celery_worker(
    env: dict[str, str], log: Path, pool: str = "solo"
) -> Iterator[subprocess.Popen[bytes]]:
    """A ``celery worker`` in its own process group; SIGKILLed at the end."""
    name = f"test-{uuid.uuid4().hex[:6]}@%h"
    cmd = [sys.executable, "-m", "celery", "-A", "worker.celery_app", "worker", f"--pool={pool}"]
    cmd += ["--concurrency=1"]
    cmd += ["--loglevel=INFO", f"--hostname={name}", "--without-gossip", "--without-mingle"]
    with log.open("ab") as out:
        proc = subprocess.Popen(
            cmd, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )
    try:
        yield proc
    finally:
        kill(proc)


def kill(proc: subprocess.Popen[bytes]) -> None:
    """SIGKILL the worker's whole process group (no clean shutdown, no ack)."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)


def wait_for(
    check: Callable[[], T | None], timeout: float, what: str, log: Path | None = None
) -> T:
    """Poll ``check`` until it returns a value; fail with the worker log after ``timeout``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value is not None:
            return value
        time.sleep(0.25)
    tail = log.read_text()[-3000:] if log is not None and log.exists() else ""
    raise AssertionError(f"timed out after {timeout} s waiting for {what}\n{tail}")


def free_port() -> int:
    """A TCP port nobody listens on right now."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


@contextmanager
def redis_server(port: int) -> Iterator[subprocess.Popen[bytes]]:
    """A private, non-persistent redis-server on ``port`` (stopped at the end)."""
    cmd = [
        "redis-server",
        "--port",
        str(port),
        "--bind",
        "127.0.0.1",
        "--save",
        "",
        "--appendonly",
        "no",
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        yield proc
    finally:
        kill(proc)
