"""Engines, sessions and the unit of work (commit, then send the queued jobs)."""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session, sessionmaker

from server.config import Settings
from server.jobs import JobDispatcher, take_pending

log = logging.getLogger(__name__)

SQLITE_GATE_TIMEOUT = 30.0
READ_ONLY = "recouple_read_only"  # execution option: a transaction that never writes
# Execution option: a write whose loss in a power cut harms nothing (a lease). On SQLite its
# commit skips the fsync; see :func:`unit_of_work`.
NOT_DURABLE = "recouple_not_durable"
_GATE_HELD = "recouple.sqlite_gate"


def make_engine(url: str) -> sa.Engine:
    """An engine for ``url``; SQLite gets WAL, foreign keys and serialised write transactions."""
    if not url.startswith("sqlite"):
        return sa.create_engine(url, pool_size=10, max_overflow=30, pool_pre_ping=True)
    engine = sa.create_engine(url, connect_args={"check_same_thread": False, "timeout": 30})
    _configure_sqlite(engine)
    return engine


def _configure_sqlite(engine: sa.Engine) -> None:
    # pysqlite's own transaction handling begins lazily at the first write, so two requests
    # could both read "query free" and both take it; BEGIN IMMEDIATE takes the write lock at
    # the start of every transaction instead (SQLAlchemy's documented pysqlite recipe).
    @sa.event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA busy_timeout=30000")
        cursor.close()

    # Within the process, writers queue on a lock rather than in SQLite's busy handler,
    # whose sleeping back-off starves some requests (p99 of seconds at 20 clients).
    gate = threading.Lock()

    @sa.event.listens_for(engine, "begin")
    def _on_begin(conn: sa.Connection) -> None:
        if conn.get_execution_options().get(READ_ONLY):
            conn.exec_driver_sql("BEGIN")  # WAL readers need neither the lock nor the gate
            return
        if not gate.acquire(timeout=SQLITE_GATE_TIMEOUT):
            raise TimeoutError("the SQLite database stayed busy; try again")
        conn.info[_GATE_HELD] = True
        try:
            durable = not conn.get_execution_options().get(NOT_DURABLE)
            conn.exec_driver_sql(f"PRAGMA synchronous={'FULL' if durable else 'NORMAL'}")
            conn.exec_driver_sql("BEGIN IMMEDIATE")
        except BaseException:
            _release(conn)
            raise

    def _release(conn: sa.Connection) -> None:
        if conn.info.pop(_GATE_HELD, False):
            gate.release()

    sa.event.listen(engine, "commit", _release)
    sa.event.listen(engine, "rollback", _release)


def make_sessionmaker(engine: sa.Engine) -> sessionmaker[Session]:
    """Sessions that keep loaded attributes after commit (responses are built from them)."""
    return sessionmaker(engine, expire_on_commit=False)


def engine_from_settings(settings: Settings) -> sa.Engine:
    """The engine for the configured database, creating SQLite's folder if needed."""
    if not settings.database_url:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
    return make_engine(settings.resolved_database_url)


@contextmanager
def unit_of_work(
    factory: sessionmaker[Session],
    dispatcher: JobDispatcher,
    *,
    read_only: bool = False,
    durable: bool = True,
) -> Iterator[Session]:
    """A session committed on success (then its queued jobs are sent), rolled back on error.

    ``read_only`` sessions (GET requests) skip SQLite's write lock, so video and statistics
    requests never queue behind labelling writes.

    ``durable=False`` is for a lease, whose loss harms nothing: on SQLite its commit skips the
    fsync (``synchronous=NORMAL`` in WAL mode), which was half of what a label held the write
    lock for (3.5-3.7 ms an fsync here). It still survives the server being killed, since the
    commit is in the operating system's hands; only a power cut or an OS crash can lose it,
    and then no acknowledged answer goes with it, since every other commit is ``FULL`` and
    its fsync writes the whole log up to it, in order, leases included. PostgreSQL commits
    every transaction durably.
    """
    options = {READ_ONLY: read_only, NOT_DURABLE: not durable}
    session = factory(execution_options={k: v for k, v in options.items() if v})
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        take_pending(session)
        raise
    finally:
        session.close()
    for name, kwargs in take_pending(session):
        try:
            dispatcher.send(name, kwargs)
        except Exception:
            # The data is committed; failing the request now would invite a duplicate retry.
            # The job's row stays pending and server.rendering.requeue_pending resends it.
            log.exception("could not send job %s %s after commit", name, kwargs)
