"""Latency of next-query and submit at 1 and 20 concurrent annotators.

Starts the service in its own process (uvicorn on 127.0.0.1, SQLite in a temporary folder
unless --database-url is given), seeds a project with rendered trajectories and enough pairs,
then lets N clients (asyncio tasks on raw keep-alive connections) label (next query, then
submit) and prints p50/p99 per endpoint.

    .venv/bin/python bench/api_latency.py [--labels 40] [--clients 1 20] [--open-pairs N]
        [--during-pairs 10000]   # an admin creates pairs while the annotators label
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import httpx
import numpy as np
import psutil

import server
from bench.rawhttp import Connection
from server.annotation.schemas import PairsCreate
from server.annotation.service import make_pairs
from server.config import Settings
from server.db.models import Role
from server.db.session import make_engine, make_sessionmaker, unit_of_work
from server.jobs import RENDER_TRAJECTORY, ThreadDispatcher
from server.migrate import upgrade_database
from server.projects.schemas import ProjectCreate
from server.projects.service import create_annotator, create_project
from server.rendering import make_render_job
from server.trajectories.arrays import TrajectoryArrays
from server.trajectories.service import store_trajectories


def scene_frames(rng: np.random.Generator, steps: int, size: int = 64) -> np.ndarray:
    """A simple rendered scene: a grey floor and a coloured square sliding across it."""
    frames = np.full((steps, size, size, 3), 190, dtype=np.uint8)
    colour = rng.integers(0, 255, 3, dtype=np.uint8)
    y = int(rng.integers(4, size - 20))
    for t in range(steps):
        x = int(t * (size - 16) / steps)
        frames[t, y : y + 16, x : x + 16] = colour
    return frames


def seed(
    settings: Settings, n_pairs: int, n_annotators: int, frames: str = "noise"
) -> tuple[str, list[str], str]:
    """A project with rendered trajectories (8, or more for large queues), ``n_pairs`` queries,
    annotator tokens and an admin token. ``frames``: ``noise`` (64x64 random pixels, the
    encoder's worst case) or ``scene`` (:func:`scene_frames`)."""
    upgrade_database(settings.resolved_database_url)
    factory = make_sessionmaker(make_engine(settings.resolved_database_url))
    dispatcher = ThreadDispatcher({RENDER_TRAJECTORY: make_render_job(factory, settings)})
    rng = np.random.default_rng(0)
    with unit_of_work(factory, dispatcher) as session:
        spec = ProjectCreate(
            name=f"bench-{uuid.uuid4().hex[:6]}",
            task_text="push the puck to the goal",
            observation_shape=[39],
            action_dim=4,
            segment_length=40,
        )
        project = create_project(session, spec)
        trajs = [
            TrajectoryArrays(
                obs=rng.normal(size=(100, 39)).astype(np.float32),
                actions=rng.uniform(-1, 1, (100, 4)).astype(np.float32),
                frames=(
                    scene_frames(rng, 100)
                    if frames == "scene"
                    else rng.integers(0, 255, (100, 64, 64, 3), dtype=np.uint8)
                ),
                source="bench",
            )
            for _ in range(max(8, n_pairs // 2000))  # 61 segments each: pairs stay sparse
        ]
        store_trajectories(session, settings, project, trajs)
        for first in range(0, n_pairs, 10_000):  # the request's bound on one creation
            batch = PairsCreate(n_pairs=min(10_000, n_pairs - first), seed=first)
            make_pairs(session, project, batch)
        project_id = str(project.id)
        tokens = [
            create_annotator(session, f"bench{i}", Role.ANNOTATOR, project.id)[1]
            for i in range(n_annotators)
        ]
        admin = create_annotator(session, "bench-admin", Role.ADMIN, None)[1]
    dispatcher.wait()
    dispatcher.shutdown()
    return project_id, tokens, admin


def free_port() -> int:
    """An unused loopback port."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process and all its children (uvicorn's workers)."""
    proc = psutil.Process(pid)
    total = 0.0
    for p in [proc, *proc.children(recursive=True)]:
        times = p.cpu_times()
        total += times.user + times.system
    return total


def start_server(
    settings: Settings,
    port: int,
    *,
    factory: str = "server.main:create_app",
    workers: int = 1,
    env: dict[str, str] | None = None,
) -> subprocess.Popen[bytes]:
    """uvicorn with an app factory, configured through RECOUPLE_* variables (and ``env``)."""
    full_env = {
        **os.environ,
        "RECOUPLE_DATA_DIR": str(settings.data_dir),
        "RECOUPLE_DATABASE_URL": settings.database_url,
        **(env or {}),
    }
    # uvicorn puts --app-dir (default: the working directory) first on sys.path: without it,
    # run from another checkout, the server would import that checkout's code, not this one's.
    app_dir = str(Path(server.__file__).resolve().parents[1])
    cmd = [sys.executable, "-m", "uvicorn", "--factory", factory, "--host", "127.0.0.1"]
    cmd += ["--port", str(port), "--workers", str(workers), "--log-level", "warning"]
    cmd += ["--app-dir", app_dir]
    proc = subprocess.Popen(cmd, env=full_env)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/v1/health", timeout=1).status_code == 200:
                return proc
        except httpx.TransportError:
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError("the server did not start")


async def label(
    base: str, project_id: str, token: str, n: int, times: Latencies, errors: list[int]
) -> None:
    """Label ``n`` queries on one keep-alive connection, recording each request's (label
    number, latency in s)."""
    headers = {"authorization": f"Bearer {token}", "content-type": "application/json"}
    async with Connection(base) as conn:
        for i in range(n):
            t0 = time.perf_counter()
            status, body = await conn.post(
                f"/api/v1/projects/{project_id}/queries/next", b'{"exclude": []}', headers
            )
            times["next"].append((i, time.perf_counter() - t0))
            query = json.loads(body).get("query") if status == 200 else None
            if query is None:
                errors.append(status)
                return
            answer = {"choice": ("left", "right", "equal")[i % 3], "rationale": f"reason {i % 7}"}
            t0 = time.perf_counter()
            path = f"/api/v1/queries/{query['query_id']}/annotation"
            status, _ = await conn.post(path, json.dumps(answer).encode(), headers)
            times["submit"].append((i, time.perf_counter() - t0))
            if status != 201:
                errors.append(status)


def create_pairs(base: str, project_id: str, admin: str, n: int, out: list[str]) -> None:
    """POST one creation of ``n`` pairs; appends its status and duration to ``out``."""
    t0 = time.perf_counter()
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {admin}"}) as http:
        body = {"n_pairs": n, "seed": 12345}
        resp = http.post(f"/api/v1/projects/{project_id}/queries", json=body, timeout=600)
    out.append(f"creation of {n} pairs: {resp.status_code} in {time.perf_counter() - t0:.1f} s")


Latencies = dict[str, list[tuple[int, float]]]  # endpoint -> (the client's label number, s)


def run_level(base: str, project_id: str, tokens: list[str], labels: int) -> Latencies:
    """All clients label concurrently (one asyncio task each); returns the latencies per
    endpoint. The raw client (bench/rawhttp.py) keeps the load generator's CPU small beside the
    server's: httpx clients in threads were what saturated first."""
    times: Latencies = {"next": [], "submit": []}
    errors: list[int] = []

    async def level() -> None:
        await asyncio.gather(*(label(base, project_id, t, labels, times, errors) for t in tokens))

    asyncio.run(level())
    if errors:
        raise RuntimeError(f"unexpected responses: {errors[:10]}")
    return times


def main() -> int:
    """Parse arguments, run every concurrency level, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--labels", type=int, default=40, help="labels per client")
    parser.add_argument("--clients", type=int, nargs="+", default=[1, 20])
    parser.add_argument("--database-url", default="", help="default: SQLite in a temp folder")
    parser.add_argument("--workers", type=int, default=1, help="uvicorn worker processes")
    parser.add_argument(
        "--open-pairs", type=int, default=0, help="queue size (default: what the levels label)"
    )
    parser.add_argument(
        "--during-pairs", type=int, default=0, help="an admin creates this many pairs per level"
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(database_url=args.database_url, data_dir=Path(tmp))
        needed = max(sum(args.clients) * args.labels, args.open_pairs)
        project_id, tokens, admin = seed(settings, needed, max(args.clients) * len(args.clients))
        port = free_port()
        server = start_server(settings, port, workers=args.workers)
        try:
            print(
                f"database: {settings.resolved_database_url.split('://')[0]}, "
                f"{args.workers} worker process(es), "
                f"{args.labels} labels per client, {needed} open pairs"
            )
            print(
                f"{'clients':>7} {'endpoint':>8} {'n':>5} {'p50 ms':>8} {'p99 ms':>8}"
                f" {'labels/s':>9} {'server CPU ms/label':>14} {'p99 ms, 1st left out':>14}"
            )
            offset = 0
            for n in args.clients:
                group, offset = tokens[offset : offset + n], offset + n
                base = f"http://127.0.0.1:{port}"
                created: list[str] = []
                creator = threading.Thread(
                    target=create_pairs, args=(base, project_id, admin, args.during_pairs, created)
                )
                if args.during_pairs:
                    creator.start()
                start, cpu = time.perf_counter(), cpu_seconds(server.pid)
                times = run_level(base, project_id, group, args.labels)
                rate = len(times["submit"]) / (time.perf_counter() - start)
                per_label = (cpu_seconds(server.pid) - cpu) / len(times["submit"]) * 1000
                for name, values in times.items():
                    ms = np.array([s for _, s in values]) * 1000
                    p50, p99 = np.percentile(ms, 50), np.percentile(ms, 99)
                    # Each client's first label left out: the clients start together, cold (the
                    # token not yet known to the fast path), and at 20 clients those 20 first
                    # next-queries alone are the slowest 1.7%.
                    warm = np.array([s for i, s in values if i > 0]) * 1000
                    p99_warm = np.percentile(warm, 99) if len(warm) else float("nan")
                    print(
                        f"{n:>7} {name:>8} {len(ms):>5} {p50:>8.1f} {p99:>8.1f} {rate:>9.1f}"
                        f" {per_label:>14.2f} {p99_warm:>14.1f}"
                    )
                if args.during_pairs:
                    creator.join()
                    print(f"{'':>7} meanwhile {created[0]}")
        finally:
            server.terminate()
            server.wait(timeout=20)
    return 0


if __name__ == "__main__":
    sys.exit(main())
