"""Prebuilt Core statements run on the DB-API cursor: compiled once per dialect.

SQLAlchemy's execution of a prebuilt Core statement costs 50-90 µs on top of what the
driver and SQLite then do (8 µs for a primary-key lookup here): the statement's cache key,
the compiled cache, an execution context, the parameters' and the rows' processing, the
connection's events. A labelling request runs ten such statements, so this layer was a
large share of a label's CPU (results/annotation/README.md). :class:`Prepared` keeps what
does not change from one execution to the next, the SQL string and the type processors of
its parameters and columns, and runs the statement on the cursor of the SQLAlchemy
connection's own DB-API connection, so it takes part in that connection's transaction (and,
on SQLite, in the writers' gate its ``begin`` event took).

What is left out, on purpose:

- statements whose SQL depends on the values (``expanding`` or ``literal_execute``
  parameters: ``IN`` lists): refused when compiled;
- the engine's ``before/after_cursor_execute`` events (statement counters, tracing hooks)
  do not see these statements.

A driver error is raised as SQLAlchemy raises it (``sqlalchemy.exc.DBAPIError.instance``:
``IntegrityError`` and the rest, which the error handlers map), and a lost connection is
invalidated, as SQLAlchemy's own execution does.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, Generic, TypeVar, cast

import sqlalchemy as sa
from sqlalchemy.orm import Session, make_transient_to_detached
from sqlalchemy.orm.attributes import set_committed_value

Processor = Callable[[Any], Any] | None


class Rows:
    """A statement's processed rows, read as SQLAlchemy's ``Result`` is read."""

    __slots__ = ("rows",)

    def __init__(self, rows: list[tuple[Any, ...]]) -> None:
        self.rows = rows

    def first(self) -> tuple[Any, ...] | None:
        """The first row, or None."""
        return self.rows[0] if self.rows else None

    def one(self) -> tuple[Any, ...]:
        """The one row; ``NoResultFound`` or ``MultipleResultsFound`` otherwise."""
        if len(self.rows) != 1:
            raise (
                sa.exc.NoResultFound("no row")
                if not self.rows
                else sa.exc.MultipleResultsFound("more than one row")
            )
        return self.rows[0]

    def all(self) -> list[tuple[Any, ...]]:
        """Every row."""
        return self.rows


class _Plan:
    """One statement compiled for one dialect."""

    def __init__(self, statement: Any, dialect: sa.Dialect) -> None:
        compiled = statement.compile(dialect=dialect)
        binds = compiled.binds
        for bind in binds.values():
            if bind.expanding or bind.literal_execute:
                raise ValueError(f"{bind.key}: a parameter whose SQL depends on its value")
        self.sql: str = compiled.string
        names = list(compiled.positiontup or []) if compiled.positional else list(binds)
        self.positional = bool(compiled.positional)
        # (name in the SQL, parameter key, whether it must be given, the statement's own
        # value otherwise, its bind processor)
        self.params: list[tuple[str, str, bool, Any, Processor]] = []
        for name in names:
            bind = binds[name]
            processor = bind.type.dialect_impl(dialect).bind_processor(dialect)
            self.params.append((name, bind.key, bind.required, bind.value, processor))
        self.column_types = [column.type for column in statement.exported_columns]
        self.processors: list[Processor] | None = None

    def values(self, given: Mapping[str, Any]) -> Sequence[Any] | dict[str, Any]:
        out = []
        for _, key, required, default, processor in self.params:
            value = given[key] if required or key in given else default
            out.append(value if processor is None else processor(value))  # None too, as SQLAlchemy
        if self.positional:
            return out
        return {name: value for (name, *_), value in zip(self.params, out, strict=True)}

    def result(self, dialect: sa.Dialect, cursor: Any) -> Rows:
        # Known from the statement: psycopg builds the description's column objects anew at
        # every read (a fifth of this layer's own CPU), so it is read once, for the processors.
        if not self.column_types:
            return Rows([])
        if self.processors is None:
            self.processors = [
                kind.dialect_impl(dialect).result_processor(dialect, described[1])
                for kind, described in zip(self.column_types, cursor.description, strict=True)
            ]
        processors = self.processors
        if not any(processors):
            return Rows([tuple(row) for row in cursor.fetchall()])
        return Rows(
            [
                tuple(
                    value if p is None else p(value)
                    for p, value in zip(processors, row, strict=True)
                )
                for row in cursor.fetchall()
            ]
        )


class Prepared:
    """A Core statement, compiled at its first execution on each dialect.

    Args:
        statement: A ``select``, ``insert``, ``update`` or ``delete``, its values given as
            bound parameters (``sa.bindparam``) or fixed in the statement.
    """

    def __init__(self, statement: Any) -> None:
        self.statement = statement
        self._plans: dict[str, _Plan] = {}

    def run(self, connection: sa.Connection, params: Mapping[str, Any]) -> Rows:
        """Execute with ``params`` in ``connection``'s transaction; its rows, processed."""
        dialect = connection.dialect
        plan = self._plans.get(dialect.name)
        if plan is None:
            plan = self._plans[dialect.name] = _Plan(self.statement, dialect)
        values = plan.values(params)
        dbapi = connection.connection.dbapi_connection
        assert dbapi is not None  # checked out: the connection is in a transaction
        cursor = dbapi.cursor()
        try:
            cursor.execute(plan.sql, values)
            return plan.result(dialect, cursor)
        except dialect.loaded_dbapi.Error as error:
            if dialect.is_disconnect(error, dbapi, cursor):
                connection.invalidate(error)
            raise sa.exc.DBAPIError.instance(
                plan.sql, values, error, dialect.loaded_dbapi.Error, dialect=dialect
            ) from error
        finally:
            cursor.close()


M = TypeVar("M")


def columns_of(model: type[Any]) -> list[sa.ColumnElement[Any]]:
    """The mapped class's column attributes, in the order :class:`Loader` reads them."""
    return [attribute.columns[0] for attribute in sa.inspect(model).column_attrs]


class _Attach(Generic[M]):
    """Attaches one mapped class's objects, from its :func:`columns_of` values, to a session
    as if the ORM had loaded them."""

    def __init__(self, model: type[M]) -> None:
        mapper = sa.inspect(model)
        self.mapper, self.manager = mapper, mapper.class_manager
        self.keys = [attribute.key for attribute in mapper.column_attrs]
        columns = columns_of(model)
        self.pk = [columns.index(column) for column in mapper.primary_key]

    def __call__(self, session: Session, values: Sequence[Any]) -> M:
        key = self.mapper.identity_key_from_primary_key([values[i] for i in self.pk])
        known = session.identity_map.get(key)
        if known is not None:
            unloaded = sa.inspect(known).unloaded
            for name, value in zip(self.keys, values, strict=True):
                if name in unloaded:
                    set_committed_value(known, name, value)
            return cast(M, known)
        # The state's dict filled as the ORM's loading fills it, not through the constructor's
        # instrumented attribute events (half of an object's attach time).
        obj = self.manager.new_instance()
        sa.inspect(obj).dict.update(zip(self.keys, values, strict=True))
        make_transient_to_detached(obj)
        session.add(obj)
        return cast(M, obj)


class Loader(Generic[M]):
    """Objects of one mapped class read by a prebuilt statement, attached as if the ORM had
    loaded them.

    The statement selects :func:`columns_of` the class first, then any further columns, which
    come back beside each object. An object already in the session's identity map is
    returned as it is (its unloaded attributes filled from the row, as the ORM's loading does);
    a new one is built from the row and attached as persistent, with no history
    (``make_transient_to_detached``). Timed in one session: 0.10 against 0.25 ms for
    ``Session.get`` of a primary key (SQLite).

    Args:
        model: The mapped class.
        statement: Its columns first; values as bound parameters.
    """

    def __init__(self, model: type[M], statement: Any) -> None:
        self.model = model
        self._attach = _Attach(model)
        self.mapper, self.keys = self._attach.mapper, self._attach.keys
        self.prepared = Prepared(statement)

    def rows(self, session: Session, params: Mapping[str, Any]) -> list[tuple[Any, ...]]:
        """``(object, *further columns)`` for each row."""
        session.flush()  # pending changes first, as the ORM's autoflush does
        n = len(self.keys)
        out = []
        for row in self.prepared.run(session.connection(), params).rows:
            out.append((self._attach(session, row[:n]), *row[n:]))
        return out

    def all(self, session: Session, params: Mapping[str, Any]) -> list[M]:
        """The objects, in the statement's order."""
        return [row[0] for row in self.rows(session, params)]

    def first(self, session: Session, params: Mapping[str, Any]) -> M | None:
        """The first object, or None."""
        found = self.all(session, params)
        return found[0] if found else None


class Joined:
    """Objects of several mapped classes read by one prebuilt statement, each attached as
    :class:`Loader` attaches its one class: one round trip where each class took its own.

    The statement selects :func:`columns_of` each class in turn, then any further columns. A
    class whose primary key comes back NULL (an outer join that found nothing) is None in
    the row.

    Args:
        models: The mapped classes, in the statement's order.
        statement: Their columns first; values as bound parameters.
    """

    def __init__(self, models: Sequence[type[Any]], statement: Any) -> None:
        self._parts = [_Attach(model) for model in models]
        self.prepared = Prepared(statement)

    def rows(self, session: Session, params: Mapping[str, Any]) -> list[tuple[Any, ...]]:
        """``(object or None, …, *further columns)`` for each row."""
        session.flush()
        out = []
        for row in self.prepared.run(session.connection(), params).rows:
            objects, start = [], 0
            for part in self._parts:
                values = row[start : start + len(part.keys)]
                start += len(part.keys)
                missing = all(values[i] is None for i in part.pk)
                objects.append(None if missing else part(session, values))
            out.append((*objects, *row[start:]))
        return out


class ByKey(Loader[M]):
    """A :class:`Loader` of one object by its single-column primary key, as ``Session.get``:
    an object already loaded in the session is returned without a statement.

    Args:
        model: The mapped class.
    """

    def __init__(self, model: type[M]) -> None:
        (pk,) = sa.inspect(model).primary_key
        statement = sa.select(*columns_of(model)).where(pk == sa.bindparam("id", type_=pk.type))
        super().__init__(model, statement)

    def get(self, session: Session, ident: Any) -> M | None:
        """The object with primary key ``ident``, or None.

        Loaded means every column loaded: a relationship never loaded (a ``Query``'s
        segments) does not send the statement again, as it did for every lease's query."""
        known = session.identity_map.get(self.mapper.identity_key_from_primary_key([ident]))
        if known is not None and sa.inspect(known).unloaded.isdisjoint(self.keys):
            return cast(M, known)
        return self.first(session, {"id": ident})
