"""The labelling hot path below FastAPI: the routes' answers, byte for byte, and only its cases."""

from __future__ import annotations

import queue
import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

import pytest
import sqlalchemy as sa
from fastapi import FastAPI
from fastapi.testclient import TestClient
from starlette.datastructures import State

from server.annotation import fast_path
from server.annotation.router import LeaseWork
from server.annotation.scheduling import LeasesFirst
from server.config import Settings
from server.db.models import Annotation, Annotator
from server.db.session import unit_of_work, write_gate
from server.security import hash_token as token_digest
from tests.server.conftest import build_app
from tests.server.factories import auth, labelling_setup, next_query


def served(app: FastAPI) -> int:
    """Requests the fast path has answered so far."""
    return int(app.state.label_fast_path.served)


def _post(client: TestClient, path: str, token: str, body: dict[str, Any]) -> Any:
    return client.post(f"/api/v1{path}", json=body, headers=auth(token))


def _by_the_route(app: FastAPI, monkeypatch: pytest.MonkeyPatch) -> None:
    """Send the next requests past the fast path: no token is known to it or found by it."""
    monkeypatch.setattr(app.state.known_tokens, "get", lambda digest: None)
    monkeypatch.setattr(app.state.label_fast_path, "_lookup", _found_nobody)


async def _found_nobody(digest: str) -> None:
    return None


def _odd(uuid_text: str) -> str:
    """The same 32 hex digits with one dash after the fourth."""
    digits = uuid_text.replace("-", "")
    return f"{digits[:4]}-{digits[4:]}"


def test_a_token_labels_through_the_fast_path(client: TestClient, app: FastAPI) -> None:
    """From the token's first request (looked up as the routes do, then remembered), each
    lease and answer is served below FastAPI, and what they write is what the routes write."""
    _, project_id, token = labelling_setup(client, app, n_pairs=3)
    assert token_digest(token) not in app.state.known_tokens._ids
    first = next_query(client, token, project_id)
    assert served(app) == 1 and token_digest(token) in app.state.known_tokens._ids
    answered = []
    for query in [first["query"], None, None]:
        if query is None:
            before = served(app)
            query = next_query(client, token, project_id)["query"]
            assert served(app) == before + 1
        before = served(app)
        resp = _post(client, f"/queries/{query['query_id']}/annotation", token, {"choice": "left"})
        assert (resp.status_code, served(app)) == (201, before + 1)
        assert resp.headers["content-type"] == "application/json"
        answered.append(query["query_id"])
        assert resp.json()["choice"] == "left" and resp.json()["query_id"] == query["query_id"]
    done = next_query(client, token, project_id)
    assert done["query"] is None and done["progress"] == {"answered": 3, "open": 0}
    with unit_of_work(app.state.sessionmaker, app.state.dispatcher) as session:
        rows = session.scalars(sa.select(Annotation).where(Annotation.choice.is_not(None)))
        assert sorted(str(a.query_id) for a in rows) == sorted(answered)


def test_the_fast_path_sends_the_routes_bytes(
    client: TestClient, app: FastAPI, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An outstanding lease served again, and an answer replayed with its key: the same
    request answered by the route and by the fast path gives the same status and bytes."""
    _, project_id, token = labelling_setup(client, app, n_pairs=2)
    next_path = f"/projects/{project_id}/queries/next"
    query = _post(client, next_path, token, {"exclude": []}).json()["query"]
    answer = {"choice": "right", "rationale": "it is  larger", "idempotency_key": "k-1"}
    answer_path = f"/queries/{query['query_id']}/annotation"
    fast = [_post(client, next_path, token, {"exclude": []})]  # the lease it holds
    fast.append(_post(client, answer_path, token, answer))
    fast.append(_post(client, answer_path, token, answer))  # a replay: 200
    assert served(app) == 4  # the first lease too
    with monkeypatch.context() as patched:
        _by_the_route(app, patched)
        routed = [_post(client, answer_path, token, answer)]
        routed.append(_post(client, next_path, token, {"exclude": []}))
    assert served(app) == 4
    routed.append(_post(client, next_path, token, {"exclude": []}))  # fast again: same lease
    assert [r.status_code for r in fast] == [200, 201, 200]
    assert fast[2].content == routed[0].content  # the replay, byte for byte
    assert routed[1].status_code == 200 and routed[1].content == routed[2].content
    assert served(app) == 5


@pytest.mark.parametrize(
    ("path", "body", "status", "field"),
    [
        ("answer", {"choice": "sideways"}, 422, "choice"),
        ("answer", {"choice": "left", "replays": "many"}, 422, "replays"),
        ("answer-unknown", {"choice": "left"}, 404, "query_id"),
        ("next", {"exclude": ["not-a-uuid"]}, 422, "exclude"),
        ("next-unknown", {"exclude": []}, 404, "project_id"),
        ("next-odd-id", {"exclude": []}, 422, "project_id"),
        ("answer-odd-id", {"choice": "left"}, 422, "query_id"),
    ],
)
def test_what_the_fast_path_cannot_answer_the_route_refuses(
    client: TestClient,
    app: FastAPI,
    monkeypatch: pytest.MonkeyPatch,
    path: str,
    body: dict[str, Any],
    status: int,
    field: str,
) -> None:
    """A body the route would refuse, or a unit of work that fails, is the route's to answer:
    the same status and bytes as with the fast path off for this request."""
    _, project_id, token = labelling_setup(client, app, n_pairs=2)
    query = next_query(client, token, project_id)["query"]
    target = {
        "answer": f"/queries/{query['query_id']}/annotation",
        "answer-unknown": f"/queries/{uuid.uuid4()}/annotation",
        "next": f"/projects/{project_id}/queries/next",
        "next-unknown": f"/projects/{uuid.uuid4()}/queries/next",
        # uuid.UUID takes dashes anywhere among 32 hex digits; FastAPI's path parameter does not
        "next-odd-id": f"/projects/{_odd(project_id)}/queries/next",
        "answer-odd-id": f"/queries/{_odd(query['query_id'])}/annotation",
    }[path]
    before = served(app)
    resp = _post(client, target, token, body)
    assert (resp.status_code, served(app)) == (status, before)
    assert field in resp.json()["detail"]
    with monkeypatch.context() as patched:
        _by_the_route(app, patched)
        alone = _post(client, target, token, body)
    assert (alone.status_code, alone.content) == (resp.status_code, resp.content)


def test_a_removed_annotator_is_refused_however_fresh_its_known_token(
    client: TestClient, app: FastAPI
) -> None:
    _, project_id, token = labelling_setup(client, app, n_pairs=2)
    next_query(client, token, project_id)  # the token is now known
    with unit_of_work(app.state.sessionmaker, app.state.dispatcher) as session:
        session.execute(sa.delete(Annotation))
        session.execute(sa.delete(Annotator).where(Annotator.name != "admin"))
    resp = _post(client, f"/projects/{project_id}/queries/next", token, {"exclude": []})
    assert resp.status_code == 401 and "unknown token" in resp.json()["detail"]
    assert served(app) == 1  # the first lease only


def test_other_content_types_and_the_setting_go_to_the_route(
    client: TestClient, app: FastAPI, settings: Settings
) -> None:
    _, project_id, token = labelling_setup(client, app, n_pairs=2)
    path = f"/api/v1/projects/{project_id}/queries/next"
    next_query(client, token, project_id)
    before = served(app)
    headers = {**auth(token), "content-type": "application/problem+json"}  # FastAPI reads it
    resp = client.post(path, content=b'{"exclude": []}', headers=headers)
    assert (resp.status_code, served(app)) == (200, before)
    off = build_app(settings.model_copy(update={"label_fast_path": False}))
    assert not hasattr(off.state, "label_fast_path")


def test_the_pages_session_cookie_labels_through_the_fast_path(
    client: TestClient, app: FastAPI
) -> None:
    """The annotator's page sends its token as the session cookie, not a header."""
    _, project_id, token = labelling_setup(client, app, n_pairs=2)
    assert client.post("/api/v1/auth/sign-in", json={"token": token}).status_code == 200
    path = f"/api/v1/projects/{project_id}/queries/next"
    first = client.post(path, json={"exclude": []})
    again = client.post(path, json={"exclude": []})
    assert (first.status_code, again.status_code, served(app)) == (200, 200, 2)
    assert again.content == first.content  # the lease it holds
    query_id = first.json()["query"]["query_id"]
    resp = client.post(f"/api/v1/queries/{query_id}/annotation", json={"choice": "equal"})
    assert (resp.status_code, served(app)) == (201, 3)
    client.cookies.clear()
    refused = client.post(path, json={"exclude": []})
    assert (refused.status_code, served(app)) == (401, 3)


def test_on_sqlite_labels_are_written_on_the_loop_and_wait_there_for_a_busy_gate(
    client: TestClient, app: FastAPI, settings: Settings
) -> None:
    """SQLite: the fast path runs each label's transaction on the event loop's thread, and
    when another thread (a route, a job) holds the writers' gate it waits for it without
    blocking the loop. PostgreSQL keeps worker threads (no gate: rows are locked instead)."""
    _, project_id, token = labelling_setup(client, app, n_pairs=3)
    fast, gate = app.state.label_fast_path, write_gate(app.state.engine)
    assert (gate is not None) == settings.resolved_database_url.startswith("sqlite")
    first = next_query(client, token, project_id)["query"]
    path = f"/queries/{first['query_id']}/annotation"
    assert _post(client, path, token, {"choice": "left"}).status_code == 201
    assert (fast.served, fast.inline) == (2, 0 if gate is None else 2)
    if gate is None:
        return
    assert gate.acquire(1.0)  # another thread of the process is writing
    done: dict[str, Any] = {}
    waiting = threading.Thread(
        target=lambda: done.update(resp=next_query(client, token, project_id))
    )
    waiting.start()
    try:
        time.sleep(0.3)
        assert done == {}  # waits for the gate
        assert client.get("/api/v1/health").status_code == 200  # the loop still answers
    finally:
        gate.release()
    waiting.join(10)
    assert done["resp"]["query"] is not None and (fast.served, fast.inline) == (3, 3)


def test_an_answer_on_the_loop_is_acknowledged_after_its_fsync_and_a_lease_without_one(
    client: TestClient, app: FastAPI, settings: Settings
) -> None:
    """SQLite: the loop does not wait for the disk, but the answer's response still does: the
    sync of the log that holds it has finished before the response is sent. A lease takes
    none. PostgreSQL: both on worker threads (its durability: test_annotation_api)."""
    _, project_id, token = labelling_setup(client, app, n_pairs=3)
    gate = write_gate(app.state.engine)
    assert (gate is None) != settings.resolved_database_url.startswith("sqlite")
    next_query(client, token, project_id)
    syncs = 0 if gate is None else gate.log.syncs
    query = next_query(client, token, project_id)["query"]  # the lease it holds, served again
    resp = _post(client, f"/queries/{query['query_id']}/annotation", token, {"choice": "right"})
    fast = app.state.label_fast_path
    assert resp.status_code == 201 and (fast.served, fast.inline) == (3, 0 if gate is None else 3)
    lease = next_query(client, token, project_id)
    assert lease["query"] is not None and lease["query"]["query_id"] != query["query_id"]
    if gate is not None:
        assert gate.log.syncs == syncs + 1 and gate.log._synced == gate.log._committed


def test_labelling_units_of_work_run_one_at_a_time_on_sqlite_and_on_a_few_threads_on_postgres(
    settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SQLite: on the loop, so one at a time. PostgreSQL: on ``label_db_threads`` worker
    threads, not the thread pool's 40 (the interpreter is shared: more threads queue for it)."""
    app = build_app(settings.model_copy(update={"label_db_threads": 2}))
    running, most, lock = [0], [0], threading.Lock()
    real = fast_path.run_as_caller

    def counted(*args: Any) -> Any:
        with lock:
            running[0] += 1
            most[0] = max(most[0], running[0])
        try:
            time.sleep(0.05)
            return real(*args)
        finally:
            with lock:
                running[0] -= 1

    with TestClient(app) as client:
        _, project_id, token = labelling_setup(client, app, n_pairs=3)
        next_query(client, token, project_id)  # before the count
        monkeypatch.setattr(fast_path, "run_as_caller", counted)
        pool = [
            threading.Thread(target=next_query, args=(client, token, project_id)) for _ in range(6)
        ]
        for t in pool:
            t.start()
        for t in pool:
            t.join(20)
    sqlite = settings.resolved_database_url.startswith("sqlite")
    assert (served(app), most[0]) == (7, 1 if sqlite else 2)


def test_an_unknown_token_is_looked_up_once_then_refused_by_the_route(
    client: TestClient, app: FastAPI
) -> None:
    """A token nobody holds: the fast path's read-only lookup finds no one, the route looks
    again and answers 401 in its own words, and nothing is remembered."""
    _, project_id, _token = labelling_setup(client, app, n_pairs=2)
    resp = _post(client, f"/projects/{project_id}/queries/next", "nobody-holds-this", {})
    assert resp.status_code == 401 and "unknown token" in resp.json()["detail"]
    assert served(app) == 0 and token_digest("nobody-holds-this") not in app.state.known_tokens._ids


def test_on_postgres_a_waiting_lease_gets_the_next_thread_before_older_answers(
    pg_settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two threads: answers may hold one (a second answer waits beside the free one), so a
    lease never waits for an answer's commit; and a thread freed while an answer and a lease
    both wait goes to the lease, though the answer came first
    (:class:`server.annotation.scheduling.LeasesFirst`)."""
    update = {"label_db_threads": 2, "label_answer_max_wait": 60}
    app = build_app(pg_settings.model_copy(update=update))
    real = fast_path.run_as_caller
    entered: queue.Queue[tuple[str, threading.Event]] = queue.Queue()
    opened = threading.Event()  # set once the test is over, however it ended

    def held(state: Any, caller_id: Any, work: Any, durable: bool) -> Any:
        go = threading.Event()
        entered.put(("lease" if isinstance(work, LeaseWork) else "answer", go))
        while not (go.wait(0.01) or opened.is_set()):
            pass
        return real(state, caller_id, work, durable)

    def next_in() -> tuple[str, threading.Event]:
        return entered.get(timeout=20)

    def waiting(kind: str) -> Callable[[], bool]:
        (here,) = app.state.label_fast_path._loops.values()
        order: LeasesFirst = here.order
        return lambda: order.waiting(kind) == 1

    def until(done: Callable[[], bool]) -> None:
        deadline = time.monotonic() + 20
        while not done():
            assert time.monotonic() < deadline
            time.sleep(0.005)

    with TestClient(app) as client:
        _, project_id, token = labelling_setup(client, app, n_pairs=6)
        leased: list[str] = []
        for _ in range(2):
            query = next_query(client, token, project_id, exclude=leased)["query"]
            leased.append(query["query_id"])
        monkeypatch.setattr(fast_path, "run_as_caller", held)
        codes: dict[str, int] = {}
        threads: list[threading.Thread] = []

        def send(name: str, path: str, body: dict[str, Any]) -> None:
            def post() -> None:
                codes[name] = _post(client, path, token, body).status_code

            threads.append(threading.Thread(target=post))
            threads[-1].start()

        def answer(name: str, query_id: str) -> None:
            send(name, f"/queries/{query_id}/annotation", {"choice": "left"})

        def lease(name: str) -> None:
            send(name, f"/projects/{project_id}/queries/next", {"exclude": leased})

        try:
            answer("A1", leased[0])
            kind, a1 = next_in()
            assert kind == "answer"
            answer("A2", leased[1])
            until(lambda: waiting("answer")() or not entered.empty())
            assert entered.empty()  # A2 waits beside the free thread, kept for leases
            lease("L1")
            kind, l1 = next_in()
            assert kind == "lease"
            lease("L2")
            until(waiting("lease"))
            a1.set()  # A1's thread is free: L2 gets it, though A2 came first
            kind, l2 = next_in()
            assert kind == "lease" and waiting("answer")()
            l1.set()
            l2.set()
            kind, _ = next_in()
            assert kind == "answer"
        finally:
            opened.set()
            for t in threads:
                t.join(20)
    assert codes == {"A1": 201, "L1": 200, "A2": 201, "L2": 200} and served(app) == 2 + 4


def test_the_worker_threads_follow_the_databases_round_trip(
    settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Unset, PostgreSQL's worker threads come from the round trip measured when the app is
    built (SQLite's are not measured); set, the setting, unmeasured."""
    sqlite = settings.resolved_database_url.startswith("sqlite")
    measured: list[float] = []
    real = fast_path.measure_round_trip

    def spy(engine: sa.Engine, n: int = fast_path.ROUND_TRIPS_MEASURED) -> float:
        measured.append(real(engine, n))
        return measured[-1]

    def started(app: FastAPI) -> Any:
        with TestClient(app):  # the middleware is built as the app starts
            return app.state.label_fast_path

    monkeypatch.setattr(fast_path, "measure_round_trip", spy)
    fast = started(build_app(settings))
    if sqlite:
        assert (fast.threads, fast.round_trip_s, measured) == (3, None, [])
    else:  # the same host: well under a millisecond, so the base 3
        assert measured == [fast.round_trip_s] and 0 < fast.round_trip_s < 0.001
        assert fast.threads == fast_path.threads_for(fast.round_trip_s) == 3
    # A database 2 ms away asks for 12 threads, and each loop's units of work get them.
    monkeypatch.setattr(fast_path, "measure_round_trip", lambda engine, n=21: 0.002)
    app = build_app(settings)
    with TestClient(app) as client:
        assert app.state.label_fast_path.threads == (3 if sqlite else 12)
        _, project_id, token = labelling_setup(client, app, n_pairs=2)
        assert next_query(client, token, project_id)["query"] is not None
    (here,) = app.state.label_fast_path._loops.values()
    assert here.threads.total_tokens == app.state.label_fast_path.threads
    fixed = started(build_app(settings.model_copy(update={"label_db_threads": 5})))
    assert (fixed.threads, fixed.round_trip_s) == (5, None)


def test_an_unreachable_database_leaves_the_base_threads() -> None:
    engine = sa.create_engine("postgresql+psycopg://postgres@127.0.0.1:9/none?connect_timeout=2")
    state = State({"settings": Settings(), "engine": engine})
    assert fast_path._thread_count(state) == (fast_path.BASE_THREADS, None)
