"""SQLite's writers' gate, across the threads of a process and across processes."""

from __future__ import annotations

import asyncio
import multiprocessing
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import sqlalchemy as sa

from server.annotation.fast_path import LoopSyncs
from server.db import session as db_session
from server.db.session import WriteGate, make_engine, make_sessionmaker, unit_of_work
from server.jobs import ThreadDispatcher

NO_JOBS = ThreadDispatcher({})


def _engine(tmp_path: Path, busy_timeout_ms: int | None = None) -> sa.Engine:
    engine = make_engine(f"sqlite:///{tmp_path / 'db.sqlite'}")
    if busy_timeout_ms is not None:

        @sa.event.listens_for(engine, "connect")
        def _busy(dbapi_connection: Any, _record: Any) -> None:
            dbapi_connection.execute(f"PRAGMA busy_timeout={busy_timeout_ms}")

    with engine.begin() as conn:
        conn.exec_driver_sql("CREATE TABLE IF NOT EXISTS t (id INTEGER PRIMARY KEY, v TEXT)")
    return engine


def _insert_rows(engine: sa.Engine, threads: int, rows: int) -> list[BaseException]:
    """``threads`` threads each committing ``rows`` one-row units of work; their errors."""
    factory, errors = make_sessionmaker(engine), []

    def work() -> None:
        try:
            for _ in range(rows):
                with unit_of_work(factory, NO_JOBS) as session:
                    session.execute(sa.text("INSERT INTO t (v) VALUES ('x')"))
        except BaseException as exc:  # reported to the test
            errors.append(exc)

    pool = [threading.Thread(target=work) for _ in range(threads)]
    for t in pool:
        t.start()
    for t in pool:
        t.join()
    return errors


def _count(engine: sa.Engine) -> int:
    with engine.connect() as conn:
        return int(conn.exec_driver_sql("SELECT count(*) FROM t").scalar_one())


def test_the_next_writer_never_meets_a_commit_in_progress(tmp_path: Path) -> None:
    """The gate is handed on only after the COMMIT: with SQLite's busy handler switched off
    (timeout 0), a writer starting its BEGIN IMMEDIATE during another's COMMIT would fail with
    "database is locked". SQLAlchemy fires its commit event before committing, and releasing
    the gate there did exactly that."""
    engine = _engine(tmp_path, busy_timeout_ms=0)
    errors = _insert_rows(engine, threads=6, rows=40)
    assert errors == []
    assert _count(engine) == 240


def test_a_failed_unit_of_work_keeps_nothing_and_frees_the_gate(tmp_path: Path) -> None:
    engine = _engine(tmp_path, busy_timeout_ms=0)
    with pytest.raises(RuntimeError), unit_of_work(make_sessionmaker(engine), NO_JOBS) as session:
        session.execute(sa.text("INSERT INTO t (v) VALUES ('x')"))
        raise RuntimeError("the route failed")
    assert _count(engine) == 0
    assert _insert_rows(engine, threads=2, rows=5) == []  # the gate and SQLite's lock are free
    assert _count(engine) == 10


def _take_in_child(path: str, took: Any) -> None:
    gate = WriteGate(path)
    got = gate.acquire(5.0)
    took.put(("child", got, time.monotonic()))
    gate.release()


def test_the_gate_excludes_another_process_until_it_is_released(tmp_path: Path) -> None:
    """The lock file serialises writers across processes (``serve --workers N``, a forked
    worker), not only the threads of one."""
    path = str(tmp_path / "db.sqlite-writer.lock")
    gate = WriteGate(path)
    assert gate.acquire(1.0)
    context = multiprocessing.get_context("fork")  # a forked child must not share the lock
    took = context.Queue()
    child = context.Process(target=_take_in_child, args=(path, took))
    child.start()
    time.sleep(0.5)
    assert took.empty()  # still waiting for the parent's lock
    released = time.monotonic()
    gate.release()
    name, got, at = took.get(timeout=10)
    child.join(10)
    assert (name, got, child.exitcode) == ("child", True, 0)
    assert at >= released


def _write_rows(folder: str, threads: int, rows: int, out: Any) -> None:
    engine = _engine(Path(folder), busy_timeout_ms=0)
    out.put([repr(e) for e in _insert_rows(engine, threads, rows)])


def test_two_processes_of_writers_lose_no_row_and_meet_no_lock_error(tmp_path: Path) -> None:
    engine = _engine(tmp_path, busy_timeout_ms=0)
    context = multiprocessing.get_context("spawn")
    out = context.Queue()
    args = (str(tmp_path), 4, 25, out)
    procs = [context.Process(target=_write_rows, args=args) for _ in range(2)]
    for p in procs:
        p.start()
    errors = [out.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(30)
    assert errors == [[], []]
    assert _count(engine) == 200


def test_engines_on_one_file_share_the_gate(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two engines of one process on the same database wait on one gate: a thread writing
    through both at once gets the gate's timeout, not a wait on its own lock file forever."""
    first, second = _engine(tmp_path), _engine(tmp_path)
    monkeypatch.setattr(db_session, "SQLITE_GATE_TIMEOUT", 0.2)
    with first.begin() as conn:
        conn.exec_driver_sql("INSERT INTO t (v) VALUES ('first')")
        with pytest.raises(TimeoutError, match="stayed busy"), second.begin() as other:
            other.exec_driver_sql("INSERT INTO t (v) VALUES ('second')")
    assert _count(second) == 1
    assert _insert_rows(second, threads=2, rows=5) == []


def _spy_syncs(monkeypatch: pytest.MonkeyPatch, engine: sa.Engine, delay: float = 0.0) -> list:
    """Record each fsync of the log: its file, whether the gate was free meanwhile, and the
    commits written when it started. The real fsync still runs."""
    gate, real, calls = db_session._gate_of(engine.url.database or ""), db_session._fsync, []

    def spy(path: str, *, fallback: str) -> None:
        free = gate._lock.acquire(blocking=False)
        if free:
            gate._lock.release()
        calls.append((path, free, gate.log._committed))
        time.sleep(delay)
        real(path, fallback=fallback)

    monkeypatch.setattr(db_session, "_fsync", spy)
    return calls


def test_a_durable_commit_returns_after_its_log_is_synced_with_the_gate_free(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every commit skips SQLite's own fsync (synchronous NORMAL); a durable unit of work
    returns only after an fsync of the write-ahead log that began after its COMMIT, taken with
    the writers' gate already handed on. A lease (durable=False) takes none."""
    engine = _engine(tmp_path, busy_timeout_ms=0)
    calls = _spy_syncs(monkeypatch, engine)
    factory = make_sessionmaker(engine)
    with unit_of_work(factory, NO_JOBS, durable=False) as session:
        session.execute(sa.text("INSERT INTO t (v) VALUES ('lease')"))
        level = session.execute(sa.text("PRAGMA synchronous")).scalar_one()
    assert (level, calls) == (1, [])  # NORMAL, no sync
    with unit_of_work(factory, NO_JOBS) as session:
        session.execute(sa.text("INSERT INTO t (v) VALUES ('answer')"))
        assert calls == []  # not before the commit
    wal = str(tmp_path / "db.sqlite") + "-wal"
    assert calls == [(db_session.os.path.realpath(wal), True, calls[0][2])]
    assert calls[0][2] >= 1  # the answer's commit was written when the sync began
    with unit_of_work(factory, NO_JOBS) as session:  # a failed one syncs nothing
        session.execute(sa.text("INSERT INTO t (v) VALUES ('x')"))
        session.rollback()
    assert len(calls) == 1


def test_concurrent_durable_commits_share_syncs_and_each_waits_for_one_covering_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Group commit: writers that commit while a sync runs are covered by the next one, so
    there are fewer syncs than commits; yet no unit of work returns before a sync that began
    after its own COMMIT has finished."""
    engine = _engine(tmp_path, busy_timeout_ms=0)
    calls = _spy_syncs(monkeypatch, engine, delay=0.01)
    log = db_session._gate_of(engine.url.database or "").log
    tickets, real_committed = threading.local(), log.committed
    late: list[tuple[int, int]] = []

    def committed() -> int:
        tickets.last = real_committed()
        return tickets.last

    def synced_before_return(ticket: int) -> None:
        if log._synced < ticket:
            late.append((ticket, log._synced))

    monkeypatch.setattr(log, "committed", committed)
    factory, errors, before = make_sessionmaker(engine), [], log._committed  # the table's

    def work() -> None:
        try:
            for _ in range(10):
                with unit_of_work(factory, NO_JOBS) as session:
                    session.execute(sa.text("INSERT INTO t (v) VALUES ('x')"))
                synced_before_return(tickets.last)
        except BaseException as exc:
            errors.append(exc)

    pool = [threading.Thread(target=work) for _ in range(8)]
    for t in pool:
        t.start()
    for t in pool:
        t.join()
    assert (errors, late, _count(engine)) == ([], [], 80)
    assert log._synced == before + 80
    assert len(calls) < 80  # shared: 8 writers, a sync of 10 ms each
    assert not all(free for _, free, _ in calls)  # others wrote during a sync


def test_a_removed_log_syncs_the_database_file(tmp_path: Path) -> None:
    """When SQLite has checkpointed and removed the log, the sync goes to the database file."""
    target = tmp_path / "db.sqlite"
    target.write_bytes(b"x")
    db_session._fsync(str(target) + "-wal", fallback=str(target))  # no error: the fallback
    with pytest.raises(FileNotFoundError):
        db_session._fsync(str(target) + "-wal", fallback=str(tmp_path / "missing"))


def test_try_acquire_never_waits_for_a_thread_or_a_process(tmp_path: Path) -> None:
    """The event loop's way in: the gate when it is free, False at once when a thread of this
    process or another process holds it."""
    path = str(tmp_path / "db.sqlite-writer.lock")
    gate = WriteGate(path)
    holder = threading.Thread(target=lambda: gate.acquire(1.0))
    holder.start()
    holder.join()
    started = time.monotonic()
    assert not gate.try_acquire()
    assert time.monotonic() - started < 0.1
    gate.release()  # a thread lock may be released by another thread
    context = multiprocessing.get_context("fork")
    held, done = context.Event(), context.Event()
    child = context.Process(target=_hold_in_child, args=(path, held, done))
    child.start()
    assert held.wait(10)
    assert not gate.try_acquire()  # the child's lock file
    done.set()
    child.join(10)
    assert gate.try_acquire()
    gate.release()
    assert gate.acquire(0.1)  # nothing was left held
    gate.release()


def _hold_in_child(path: str, held: Any, done: Any) -> None:
    gate = WriteGate(path)
    gate.acquire(5.0)
    held.set()
    done.wait(10)
    gate.release()


def test_an_inline_write_claims_the_gate_and_leaves_the_sync_to_its_caller(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Inside :meth:`InlineWrite.running` the transaction's BEGIN takes the gate the caller
    already holds (waiting would block an event loop), the COMMIT hands it on, and the fsync
    a durable commit needs is left for the caller: nothing is synced until it asks."""
    engine = _engine(tmp_path, busy_timeout_ms=0)
    calls, factory = _spy_syncs(monkeypatch, engine), make_sessionmaker(engine)
    gate = db_session.write_gate(engine)
    assert gate is db_session._gate_of(engine.url.database or "")
    assert gate.try_acquire()
    inline = db_session.InlineWrite(gate)
    with inline.running():
        with unit_of_work(factory, NO_JOBS) as session:
            session.execute(sa.text("INSERT INTO t (v) VALUES ('answer')"))
        assert gate.try_acquire()  # handed on at the COMMIT
        gate.release()
    assert calls == [] and inline.ticket == gate.log._committed
    gate.log.sync(inline.ticket)
    assert len(calls) == 1 and calls[0][2] >= inline.ticket
    assert _count(engine) == 1


def test_an_inline_write_runs_one_transaction_and_never_keeps_the_gate(tmp_path: Path) -> None:
    """A second write transaction inside is refused (it would wait for the gate on the loop);
    a gate taken but never claimed is released on the way out."""
    engine = _engine(tmp_path)
    factory, gate = make_sessionmaker(engine), db_session.write_gate(engine)
    assert gate is not None and gate.try_acquire()
    with pytest.raises(db_session.InlineWriteSpent), db_session.InlineWrite(gate).running():
        with unit_of_work(factory, NO_JOBS, durable=False) as session:
            session.execute(sa.text("INSERT INTO t (v) VALUES ('first')"))
        with unit_of_work(factory, NO_JOBS, durable=False) as session:
            session.execute(sa.text("INSERT INTO t (v) VALUES ('second')"))
    assert _count(engine) == 1
    assert gate.try_acquire()
    with db_session.InlineWrite(gate).running():
        pass  # nothing began: the gate is released here
    assert gate.acquire(0.1)
    gate.release()
    assert db_session.write_gate(make_engine("postgresql+psycopg://u@127.0.0.1/x")) is None


def test_an_sqlite_checkout_never_waits_for_a_connection(tmp_path: Path) -> None:
    """An inline write takes the gate before its connection, the others the other way round:
    a pool that made a checkout wait could leave both waiting, so SQLite's has no limit."""
    engine = _engine(tmp_path)
    started = time.monotonic()
    held = [engine.connect() for _ in range(60)]
    assert time.monotonic() - started < 10
    for conn in held:
        conn.close()


def test_a_loops_durable_commits_share_one_sync_thread_and_its_errors(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The answers committed on an event loop wait for their fsync on one thread: the tickets
    waiting when it starts share one sync, and settle together; a failed sync fails each of
    them; the thread ends once its loop has closed."""
    engine = _engine(tmp_path)
    calls = _spy_syncs(monkeypatch, engine)
    gate = db_session.write_gate(engine)
    assert gate is not None
    monkeypatch.setattr(LoopSyncs, "IDLE_CHECK_S", 0.05)

    async def three(syncs: LoopSyncs) -> list[Any]:
        with syncs._ready:  # all three wait before the thread looks
            futures = [syncs.wait(gate.log.committed()) for _ in range(3)]
        return await asyncio.gather(*futures, return_exceptions=True)

    loop = asyncio.new_event_loop()
    syncs = LoopSyncs(gate.log, loop)
    assert loop.run_until_complete(three(syncs)) == [None, None, None]
    assert len(calls) == 1 and gate.log._synced == gate.log._committed
    failing = OSError("the disk is gone")
    monkeypatch.setattr(gate.log, "sync", lambda ticket: (_ for _ in ()).throw(failing))
    assert loop.run_until_complete(three(syncs)) == [failing] * 3
    loop.close()
    syncs._thread.join(5)
    assert not syncs._thread.is_alive()
