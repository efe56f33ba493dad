"""``recouple worker`` and ``recouple simulate`` are registered and parse their options; SIGTERM
to ``recouple serve --worker`` stops the embedded worker too."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import urllib.request
from pathlib import Path
from unittest import mock

import pytest

from recouple.cli import build_parser
from tests.worker.live import ROOT, free_port, wait_for, worker_env


def test_the_worker_command_starts_celery_with_its_options() -> None:
    args = build_parser().parse_args(["worker", "--pool", "solo", "--concurrency", "2"])
    with mock.patch("worker.celery_app.app.worker_main") as worker_main:
        assert args.handler(args) == 0
    argv = worker_main.call_args.args[0]
    assert argv[0] == "worker" and "--pool=solo" in argv and "--concurrency=2" in argv


def test_simulate_refuses_to_start_without_an_admin_token(
    capsys: pytest.CaptureFixture[str],
) -> None:
    args = build_parser().parse_args(["simulate", "--pairs", "10", "--annotators", "2"])
    assert (args.pairs, args.annotators) == (10, 2)
    args.admin_token = None
    assert args.handler(args) == 2
    assert "RECOUPLE_ADMIN_TOKEN" in capsys.readouterr().err


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(p) for p in path.read_text().split()] if path.exists() else []


def test_sigterm_to_serve_stops_its_embedded_worker(tmp_path: Path) -> None:
    port = free_port()
    env = {
        **worker_env(f"sqlite:///{tmp_path / 'studio.db'}", tmp_path, "", "default"),
        "RECOUPLE_BROKER_URL": "",  # the embedded SQLite broker under the data dir
    }
    log = tmp_path / "serve.log"
    with log.open("ab") as out:
        serve = subprocess.Popen(
            [sys.executable, "-m", "recouple.cli", "serve", "--worker", "--port", str(port)],
            cwd=ROOT,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    workers: list[int] = []
    try:

        def healthy() -> bool | None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/v1/health", timeout=2):
                    return True
            except OSError:
                return None

        wait_for(healthy, 120, "the API to answer", log)
        workers += wait_for(lambda: _children(serve.pid) or None, 30, "the embedded worker", log)
        serve.send_signal(signal.SIGTERM)
        serve.wait(timeout=60)

        def all_gone() -> bool | None:
            return True if not any(Path(f"/proc/{pid}").exists() for pid in workers) else None

        wait_for(all_gone, 60, f"the embedded worker(s) {workers} to exit", log)
    finally:
        for pid in [*workers, *_children(serve.pid), serve.pid]:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        serve.wait(timeout=30)
