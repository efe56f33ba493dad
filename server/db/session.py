"""Engines, sessions and the unit of work (commit, then send the queued jobs)."""

from __future__ import annotations

import fcntl
import logging
import os
import select
import threading
import uuid
import weakref
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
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
_WITH_COMMIT = "recouple.with_commit"  # Connection.info: literal SQL sent with the COMMIT


def make_engine(url: str) -> sa.Engine:
    """An engine for ``url``; SQLite gets WAL, foreign keys and serialised write transactions."""
    if not url.startswith("sqlite"):
        parsed = sa.engine.make_url(url)
        if parsed.get_backend_name() != "postgresql":
            return sa.create_engine(url, pool_size=10, max_overflow=30, pool_pre_ping=True)
        # Named in pg_stat_activity, unless the URL names it; no pre-ping (_configure_postgresql).
        named = {} if "application_name" in parsed.query else {"application_name": APP_NAME}
        engine = sa.create_engine(url, pool_size=10, max_overflow=30, connect_args=named)
        _configure_postgresql(engine)
        return engine
    # No limit on overflow connections: an inline write (InlineWrite) takes the gate before
    # its connection, the other writers take theirs first, so a checkout that waited for a
    # connection while holding the gate could wait on a writer waiting for the gate.
    engine = sa.create_engine(
        url,
        connect_args={"check_same_thread": False, "timeout": 30},
        pool_size=20,
        max_overflow=-1,
    )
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
        # Commits skip SQLite's own fsync; a durable one syncs the log after the write lock is
        # handed on (WalSync), so the next writer works while this one waits for the disk.
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.close()

    gate = _gate_of(engine.url.database or "")
    _ENGINE_GATES[engine] = gate

    @sa.event.listens_for(engine, "begin")
    def _on_begin(conn: sa.Connection) -> None:
        # BEGIN on the DB-API connection: SQLAlchemy's execution of it cost 70 µs a
        # transaction, the driver's 5 (SQLAlchemy leaves pysqlite's transactions to us).
        options = conn.get_execution_options()
        if options.get(READ_ONLY):
            _on_driver(conn, "BEGIN")  # WAL readers need neither the lock nor the gate
            return
        inline = getattr(_INLINE, "write", None)
        if inline is not None and inline.gate is gate:
            inline.claim()  # the caller took the gate already, without waiting
        elif not gate.acquire(SQLITE_GATE_TIMEOUT):
            raise TimeoutError("the SQLite database stayed busy; try again")
        conn.info[_GATE_HELD] = True
        try:
            _on_driver(conn, "BEGIN IMMEDIATE")
        except BaseException:
            _release(conn)
            raise

    def _release(conn: sa.Connection) -> None:
        if conn.info.pop(_GATE_HELD, False):
            gate.release()

    # SQLAlchemy fires these events *before* it commits or rolls back: ending the transaction
    # here, with the gate still held, keeps the next writer from starting its BEGIN IMMEDIATE
    # while the COMMIT runs (it then met SQLITE_BUSY and slept in SQLite's busy handler, 1 ms
    # and more). The DBAPI's own commit or rollback that follows finds no transaction open.
    # A durable commit is acknowledged only after the log that holds it is on disk: its
    # ticket is taken with the gate held, right after the COMMIT, and synced after the release.
    def _ending(how: str) -> Callable[[sa.Connection], None]:
        def end(conn: sa.Connection) -> None:
            ticket = 0
            try:
                if conn.info.get(_GATE_HELD):
                    getattr(_dbapi(conn), how)()
                    if how == "commit" and not conn.get_execution_options().get(NOT_DURABLE):
                        ticket = gate.log.committed()
            finally:
                _release(conn)
            if ticket:
                inline = getattr(_INLINE, "write", None)
                if inline is not None and inline.gate is gate:
                    inline.ticket = ticket  # the caller syncs, off its thread
                else:
                    gate.log.sync(ticket)

        return end

    sa.event.listen(engine, "commit", _ending("commit"))
    sa.event.listen(engine, "rollback", _ending("rollback"))


def database_warnings(engine: sa.Engine) -> list[str]:
    """What the database's configuration will cost the service, for the startup log.

    On PostgreSQL: ``autovacuum`` off. Every answer leaves a dead row version in the
    annotations and pairs tables, and their entries in the serving indexes are stepped over
    by every lease until a vacuum removes them: with it off, PostgreSQL's time a label grew
    from 3.9 to 10.3 ms over 8,000 labels of one annotator (results/annotation/README.md).
    A database that cannot be reached gives no warning here; the first request reports it.
    """
    if engine.dialect.name != "postgresql":
        return []
    try:
        with engine.connect() as connection:
            autovacuum = connection.exec_driver_sql("SHOW autovacuum").scalar_one()
    except sa.exc.SQLAlchemyError:
        return []
    if autovacuum == "on":
        return []
    return [
        "PostgreSQL's autovacuum is off: each lease gets slower as answers come in until the "
        "annotations and queries tables are vacuumed (VACUUM them, or turn autovacuum on)"
    ]


APP_NAME = "recouple"
"""PostgreSQL's ``application_name`` for the service's connections."""


def _closed_by_server(dbapi_connection: Any) -> bool:
    """Whether an idle connection was closed by the server, found without a round trip.

    An idle connection has nothing to read; when the server ends it (a restart, an
    administrator's ``pg_terminate_backend``, ``idle_session_timeout``) it sends its FATAL
    message and closes the socket, which then polls readable. Anything unread on an idle
    connection is taken for that: at worst a sound connection is replaced.
    """
    if dbapi_connection.closed or dbapi_connection.broken:
        return True
    poller = select.poll()
    poller.register(dbapi_connection.fileno(), select.POLLIN | select.POLLERR | select.POLLHUP)
    return bool(poller.poll(0))


def _configure_postgresql(engine: sa.Engine) -> None:
    # A pooled connection the server has closed is replaced at checkout by polling its
    # socket (_closed_by_server), instead of the pool's pre-ping, which cost every request a
    # round trip (two a label). A connection lost without a word from the server (a network
    # cut) fails its first statement instead, and SQLAlchemy then replaces the pool's
    # connections.
    @sa.event.listens_for(engine, "checkout")
    def _on_checkout(dbapi_connection: Any, _record: Any, _proxy: Any) -> None:
        if _closed_by_server(dbapi_connection):
            raise sa.exc.DisconnectionError("the server closed this pooled connection")

    # A lease (NOT_DURABLE) commits without waiting for its WAL flush, as on SQLite: it
    # survives the server being killed, and a power cut can lose it but never an acknowledged
    # answer, since PostgreSQL flushes the log in order and an answer waits for its flush.
    # The setting is read when the transaction commits, so it goes with the COMMIT, in one
    # simple-protocol query (a round trip a lease fewer than a SET LOCAL after BEGIN). As for
    # SQLite, SQLAlchemy fires this before it commits, and the driver's own commit that
    # follows finds no transaction open.
    # The statements queued by with_commit go in the same query, before the COMMIT.
    @sa.event.listens_for(engine, "commit")
    def _on_commit(conn: sa.Connection) -> None:
        queued: list[str] = conn.info.pop(_WITH_COMMIT, None) or []
        durable = not conn.get_execution_options().get(NOT_DURABLE)
        if durable and not queued:
            return
        dbapi = _dbapi(conn)
        if dbapi.info.transaction_status == _PG_IN_TRANSACTION:
            unsynced = [] if durable else ["SET LOCAL synchronous_commit TO OFF"]
            try:
                _on_driver(conn, "; ".join([*queued, *unsynced, "COMMIT"]))
            except BaseException:
                # SQLAlchemy forgets the transaction of a failed commit; the driver's aborted
                # one ends here rather than when the pool resets the connection.
                with suppress(Exception):
                    dbapi.rollback()
                raise

    @sa.event.listens_for(engine, "rollback")
    def _on_rollback(conn: sa.Connection) -> None:
        conn.info.pop(_WITH_COMMIT, None)

    @sa.event.listens_for(engine, "checkin")
    def _on_checkin(_dbapi_connection: Any, record: Any) -> None:
        record.info.pop(_WITH_COMMIT, None)  # whatever ended the transaction, nothing is left


def with_commit(conn: sa.Connection, statement: Any, params: dict[str, Any]) -> bool:
    """Send ``statement`` with ``params`` in the transaction's ``COMMIT``, one simple-protocol
    query for both: a round trip fewer. PostgreSQL only, and only inside a transaction: False
    (nothing queued) elsewhere, and the caller runs the statement itself.

    The values, UUIDs and integers only (:func:`_literal`), are written into the statement on
    the client; an error of the statement is the commit's, raised by ``Session.commit``, and
    nothing of the transaction is committed. The statement is compiled once per dialect and
    kept.

    Raises:
        TypeError: A value of another type.
    """
    if conn.dialect.name != "postgresql":
        return False
    dbapi = _dbapi(conn)
    if dbapi.info.transaction_status != _PG_IN_TRANSACTION:
        return False
    key = (id(statement), conn.dialect)
    sql = _COMPILED.get(key)
    if sql is None:
        sql = _COMPILED[key] = str(statement.compile(dialect=conn.dialect))
    literal = sql % {name: _literal(value) for name, value in params.items()}
    conn.info.setdefault(_WITH_COMMIT, []).append(literal)
    return True


def _literal(value: Any) -> str:
    """A UUID or an integer as SQL text: nothing else, so nothing needs quoting (psycopg's
    client-side binding cost more than the round trip it saved)."""
    if isinstance(value, uuid.UUID):
        return f"'{value}'"
    if isinstance(value, int) and not isinstance(value, bool):
        return str(int(value))
    raise TypeError(f"with_commit binds UUIDs and integers only, not {type(value).__name__}")


# with_commit's statements as the dialect writes them, by (statement identity, dialect); the
# statements are module-level ones, kept for the process's life.
_COMPILED: dict[tuple[int, Any], str] = {}


_PG_IN_TRANSACTION = 2  # libpq's PQTRANS_INTRANS: idle inside a transaction block


def _on_driver(conn: sa.Connection, sql: str) -> None:
    """``sql`` on the DB-API connection; a driver error raised as SQLAlchemy raises it."""
    dbapi_error = conn.dialect.loaded_dbapi.Error
    try:
        _dbapi(conn).execute(sql)
    except dbapi_error as error:
        raise sa.exc.DBAPIError.instance(sql, (), error, dbapi_error) from error


def _dbapi(conn: sa.Connection) -> Any:
    dbapi = conn.connection.dbapi_connection
    assert dbapi is not None  # a connection in a transaction is checked out
    return dbapi


_GATES: dict[str, WriteGate] = {}
_ENGINE_GATES: weakref.WeakKeyDictionary[sa.Engine, WriteGate] = weakref.WeakKeyDictionary()
_INLINE = threading.local()  # .write: the InlineWrite this thread is running, if any


def write_gate(engine: sa.Engine) -> WriteGate | None:
    """The gate ``engine``'s write transactions take (None: not SQLite)."""
    return _ENGINE_GATES.get(engine)


class InlineWrite:
    """One write transaction run on a thread that must never wait for the gate: an event
    loop's (:mod:`server.annotation.fast_path`).

    :meth:`WriteGate.try_acquire` took the gate; inside :meth:`running`, the transaction's
    ``BEGIN`` claims it instead of waiting, and a durable commit leaves its :attr:`ticket`
    for the caller to sync on another thread, so the loop waits
    neither for the gate nor for the disk. A second write transaction inside raises
    :class:`InlineWriteSpent` rather than wait. An unclaimed gate is released on exit.
    """

    def __init__(self, gate: WriteGate) -> None:
        self.gate = gate
        self.claimed = False
        self.ticket = 0

    def claim(self) -> None:
        if self.claimed:
            raise InlineWriteSpent("an inline write runs one write transaction")
        self.claimed = True

    @contextmanager
    def running(self) -> Iterator[InlineWrite]:
        _INLINE.write = self
        try:
            yield self
        finally:
            _INLINE.write = None
            if not self.claimed:
                self.gate.release()


class InlineWriteSpent(RuntimeError):
    """An inline write tried a second write transaction, which would wait for the gate."""


_GATES_LOCK = threading.Lock()


def _gate_of(database: str) -> WriteGate:
    """The process's one gate for a database file, whichever engine writes to it: two engines
    with gates of their own would meet on the lock file, and one thread writing through both at
    once would then wait for itself without a timeout."""
    if database in ("", ":memory:") or "mode=memory" in database:
        return WriteGate(None)  # an in-memory database belongs to its engine alone
    path = os.path.realpath(database)
    with _GATES_LOCK:
        gate = _GATES.get(path)
        if gate is None:
            gate = _GATES[path] = WriteGate(path + "-writer.lock", path)
        return gate


def _reset_gates_in_child() -> None:
    # A forked child starts with one thread: a thread lock copied while another thread held
    # it would never be released, and the lock file needs a descriptor of the child's own.
    for gate in _GATES.values():
        gate.reset()


os.register_at_fork(after_in_child=_reset_gates_in_child)


class WriteGate:
    """The queue SQLite's writers wait in: a thread lock, then a lock file shared by processes.

    Writers queue here rather than in SQLite's busy handler, which sleeps (1, 2, 5, 10 ms and
    more) between tries: within one process that starved some requests (p99 of seconds at 20
    clients), and across processes (``recouple serve --workers N``, a worker process) it left
    the lock idle while the next writer slept. An ``flock`` on ``path`` is handed to the next
    waiting process as soon as it is released, and the kernel releases it if its holder dies.
    Only the thread holding the thread lock waits on the file, so the timeout applies to the
    wait for the other threads of this process; another process holds the file for one write
    transaction at a time. The descriptor is opened per process (a forked child gets its own:
    a shared one would be one lock for both). ``path`` None: threads only (an in-memory
    database).
    """

    def __init__(self, path: str | None, database: str | None = None) -> None:
        self.path = path
        self.log = WalSync(database)
        self._lock = threading.Lock()
        self._fd: int | None = None
        self._pid = 0

    def reset(self) -> None:
        """Forget the thread lock's state and the descriptor (in a forked child). Closing the
        child's copy of the descriptor leaves the parent's lock held: an ``flock`` ends only
        when every descriptor of its open file is closed."""
        self._lock = threading.Lock()
        self.log = WalSync(self.log.database)
        if self._fd is not None:
            os.close(self._fd)
        self._fd, self._pid = None, 0

    def acquire(self, timeout: float) -> bool:
        return self._lock.acquire(timeout=timeout) and self._file(fcntl.LOCK_EX)

    def try_acquire(self) -> bool:
        """Take the gate if no thread or process holds it; never waits."""
        return self._lock.acquire(blocking=False) and self._file(fcntl.LOCK_EX | fcntl.LOCK_NB)

    def _file(self, how: int) -> bool:
        """The lock file, with the thread lock held (released again if the file is not had)."""
        if self.path is None:
            return True
        try:
            if self._pid != os.getpid():
                self._fd, self._pid = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644), os.getpid()
            assert self._fd is not None
            fcntl.flock(self._fd, how)
        except BlockingIOError:  # LOCK_NB: another process holds it
            self._lock.release()
            return False
        except BaseException:
            self._lock.release()
            raise
        return True

    def release(self) -> None:
        try:
            if self._fd is not None and self._pid == os.getpid():
                fcntl.flock(self._fd, fcntl.LOCK_UN)
        finally:
            self._lock.release()


class WalSync:
    """Group commit for SQLite: the fsync that makes a durable commit survive a power cut,
    taken after the write lock is handed on, and shared by the commits that wait for it.

    Every connection commits with ``synchronous=NORMAL``: the COMMIT writes its frames to the
    write-ahead log without an fsync. A durable unit of work then takes a ticket (the
    process's commits so far, counted with the gate held, after the COMMIT), releases the
    gate, and waits here until a sync that started after its ticket has finished. One
    thread at a time syncs, for every commit written before it started; those that waited
    meanwhile find their ticket covered and return without a sync of their own. This is what
    ``synchronous=FULL`` does (an fsync of the log at each commit), except that the next
    writer no longer waits for the disk (3.5-4 ms a sync here) with the lock held.

    Why it is as safe: the log is appended in commit order and an fsync writes all of it, so
    a synced commit's frames and every earlier commit's are on disk before the answer is
    sent. A later writer may read the commit before it is synced, but whatever it commits
    lies after it in the log: a power cut keeps either both or the earlier one alone (SQLite
    recovers the log up to its last valid commit). A checkpoint (``NORMAL`` still syncs the
    log before and the database after each) may move the frames into the database file and
    restart the log, and SQLite deletes the log when its last connection closes: the log is
    opened by name for each sync, and when it is gone, the database file is synced instead.
    Another process (``--workers N``) syncs its own commits. ``database`` None: nothing to sync
    (an in-memory database).
    """

    def __init__(self, database: str | None) -> None:
        self.database = database
        self._count = threading.Lock()
        self._syncing = threading.Lock()
        self._committed = 0
        self._synced = 0
        self.syncs = 0  # fsyncs taken (for tests and benchmarks)

    def committed(self) -> int:
        """A ticket for a commit that has just been written (call with the gate held)."""
        with self._count:
            self._committed += 1
            return self._committed

    def sync(self, ticket: int) -> None:
        """Return once commit ``ticket`` and every one before it are on disk."""
        if self.database is None:
            return
        with self._syncing:
            if self._synced >= ticket:
                return  # a sync that started after this commit was written covered it
            with self._count:
                upto = self._committed  # each of these has finished its COMMIT
            _fsync(self.database + "-wal", fallback=self.database)
            self.syncs += 1
            self._synced = upto


def _fsync(path: str, *, fallback: str) -> None:
    """fsync the file ``path``, or ``fallback`` when it does not exist."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:  # checkpointed and removed: the frames are in the database
        fd = os.open(fallback, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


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
    fsync of the log (3.5-4 ms here) that a durable commit waits for after it has handed on
    the write lock (:class:`WalSync`). It still survives the server being killed, since the
    commit is in the operating system's hands; only a power cut or an OS crash can lose it,
    and then no acknowledged answer goes with it, since every durable commit's sync writes
    the whole log up to it, in order, leases included. On PostgreSQL it commits with
    ``synchronous_commit`` off (the same guarantee: the WAL is flushed in order).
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
