"""Every statement one label sends to PostgreSQL, through the real app (with the fast path).

Run with the database's ``log_statement`` set to ``all``, then read the server's log:

    psql -c "ALTER DATABASE benchdb SET log_statement='all'"
    python results/annotation/roundtrips-2026-12-24/trace.py postgresql+psycopg://.../benchdb
"""

import sys
import tempfile
from pathlib import Path

from fastapi.testclient import TestClient

from bench.api_latency import seed
from server.config import Settings
from server.main import create_app

settings = Settings(data_dir=Path(tempfile.mkdtemp()), database_url=sys.argv[1])
project_id, tokens, _ = seed(settings, 200, 1)
app = create_app(settings)
with TestClient(app) as client:
    headers = {"authorization": f"Bearer {tokens[0]}"}
    for _ in range(3):  # the log's last label is the one counted
        resp = client.post(
            f"/api/v1/projects/{project_id}/queries/next", json={"exclude": []}, headers=headers
        )
        query_id = resp.json()["query"]["query_id"]
        answer = {"choice": "left", "rationale": "x"}
        resp = client.post(f"/api/v1/queries/{query_id}/annotation", json=answer, headers=headers)
        assert resp.status_code == 201, resp.text
    print("fast path served", app.state.label_fast_path.served)
