"""``recouple worker``: run a Celery worker (and its relay) configured by ``RECOUPLE_*``."""

from __future__ import annotations

import argparse
import socket
from typing import Any


def register(subparsers: Any) -> None:
    """Add ``worker`` to the ``recouple`` parser."""
    p = subparsers.add_parser(
        "worker",
        help="run a training worker (Celery)",
        description="Consume training jobs from RECOUPLE_BROKER_URL (default: a SQLite file in "
        "RECOUPLE_DATA_DIR) against RECOUPLE_DATABASE_URL, writing checkpoints to "
        "RECOUPLE_DATA_DIR/models. Run as many as you like, on as many machines.",
    )
    p.add_argument("--concurrency", type=int, default=1, help="training processes")
    p.add_argument("--pool", choices=["prefork", "solo", "threads"], default="prefork")
    p.add_argument("--name", default=f"recouple@{socket.gethostname()}", help="worker name")
    p.add_argument("--loglevel", default="INFO")
    p.set_defaults(handler=run_worker)


def run_worker(args: argparse.Namespace) -> int:
    """Start the worker in this process (blocks until it is stopped)."""
    from worker.celery_app import app

    argv = ["worker", f"--loglevel={args.loglevel}", f"--pool={args.pool}"]
    argv += [f"--concurrency={args.concurrency}", f"--hostname={args.name}"]
    app.worker_main(argv)
    return 0
