"""Twenty annotators labelling at once against a real uvicorn on loopback."""

from __future__ import annotations

import random
import threading
import uuid
from collections import Counter

import httpx
import sqlalchemy as sa
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.db.models import Annotation, Annotator, AnnotatorCount, FullPairCount
from server.db.quality_models import RepeatCheck
from server.security import hash_token
from tests.server.factories import auth, create_annotator_token, labelling_setup
from tests.server.live import serve

N_ANNOTATORS = 20
N_QUERIES = 30
REQUIRED = 3


def _label_until_done(
    base: str,
    token: str,
    project_id: str,
    seed: int,
    out: list[tuple[str, str, str]],
    statuses: list[int],
) -> None:
    rng = random.Random(seed)
    with httpx.Client(base_url=base, headers=auth(token), timeout=60) as http:
        while True:
            resp = http.post(f"/api/v1/projects/{project_id}/queries/next", json={"exclude": []})
            statuses.append(resp.status_code)
            query = resp.json().get("query") if resp.status_code == 200 else None
            if query is None:
                return
            choice = rng.choice(["left", "right", "equal", "skip"])
            body = {"choice": choice, "idempotency_key": uuid.uuid4().hex}
            resp = http.post(f"/api/v1/queries/{query['query_id']}/annotation", json=body)
            statuses.append(resp.status_code)
            if resp.status_code == 201:
                out.append((token, query["query_id"], choice))


def test_twenty_concurrent_annotators(client: TestClient, app: FastAPI) -> None:
    admin, project_id, first = labelling_setup(
        client, app, n_traj=4, n_pairs=N_QUERIES, required_annotations=REQUIRED
    )
    tokens = [first] + [
        create_annotator_token(client, admin, project_id, name=f"a{i}")
        for i in range(1, N_ANNOTATORS)
    ]
    acked: list[tuple[str, str, str]] = []
    statuses: list[int] = []
    with serve(app) as base:
        threads = [
            threading.Thread(
                target=_label_until_done, args=(base, t, project_id, i, acked, statuses)
            )
            for i, t in enumerate(tokens)
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=240)
    assert not any(t.is_alive() for t in threads)
    assert all(s < 500 for s in statuses), Counter(statuses)
    with app.state.sessionmaker() as session:
        rows = session.execute(
            sa.select(Annotation.query_id, Annotation.choice).where(Annotation.choice.is_not(None))
        ).all()
        # The project's default quality settings serve repeats (5%): each is a fresh query,
        # answered once by the annotator of the answer it repeats, beside the quota.
        repeats = {str(q) for q in session.scalars(sa.select(RepeatCheck.query_id))}
        full_pairs = session.scalar(sa.select(sa.func.sum(FullPairCount.pairs)))
        holders = dict(
            session.execute(sa.select(Annotator.token_hash, Annotator.id)).tuples().all()
        )
        counts = {
            a: (answered, full)
            for a, answered, full in session.execute(
                sa.select(
                    AnnotatorCount.annotator_id,
                    AnnotatorCount.answered,
                    AnnotatorCount.served_full,
                )
            ).tuples()
        }
    regular = [a for a in acked if a[1] not in repeats]
    assert len(regular) == N_QUERIES * REQUIRED
    assert len(acked) - len(regular) == len(repeats)
    pairs = [(tok, q) for tok, q, _ in acked]
    assert len(set(pairs)) == len(pairs)  # no query answered twice by one annotator
    stored = Counter((str(q), c.value) for q, c in rows)
    assert stored == Counter((q, c) for _, q, c in acked)
    per_query = Counter(str(q) for q, _ in rows)
    assert {n for q, n in per_query.items() if q not in repeats} == {REQUIRED}
    assert all(per_query[q] == 1 for q in repeats)
    # The counts kept as the answers came in, concurrent answers filling the same pairs: every
    # regular pair filled once, and each annotator's answers and filled pairs.
    assert full_pairs == N_QUERIES
    for token in tokens:
        mine = [q for t, q, _ in acked if t == token]
        regular_mine = [q for q in mine if q not in repeats]
        assert counts.get(holders[hash_token(token)], (0, 0)) == (len(mine), len(regular_mine))
