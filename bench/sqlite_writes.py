"""SQLite write transactions a second: threads of one process, and several processes.

Each writer commits one-row units of work (``server.db.session.unit_of_work``, durable: the
path every answer takes) into a fresh database in a temporary folder. What it measures is the
writers' gate (``server.db.session.WriteGate``) and SQLite's commit, not the service. Run it
with ``PYTHONPATH=<checkout>`` for each checkout to compare, side by side:

    PYTHONPATH=. python bench/sqlite_writes.py [--commits 50] [--repeats 2]
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import sqlalchemy as sa

from server.db.session import make_engine, make_sessionmaker, unit_of_work
from server.jobs import ThreadDispatcher

SETTINGS = ((1, 1), (1, 20), (2, 1), (2, 10))  # (processes, threads per process)


def _writers(url: str, threads: int, commits: int) -> tuple[float, int]:
    """Seconds for ``threads`` threads to commit ``commits`` units each, and their errors."""
    factory, jobs = make_sessionmaker(make_engine(url)), ThreadDispatcher({})
    errors: list[BaseException] = []
    start = threading.Barrier(threads + 1)

    def work() -> None:
        start.wait()
        try:
            for _ in range(commits):
                with unit_of_work(factory, jobs) as session:
                    session.execute(sa.text("INSERT INTO t (v) VALUES ('answer')"))
        except Exception as exc:  # counted, as a client would see a 5xx
            errors.append(exc)

    pool = [threading.Thread(target=work) for _ in range(threads)]
    for t in pool:
        t.start()
    start.wait()
    began = time.perf_counter()
    for t in pool:
        t.join()
    return time.perf_counter() - began, len(errors)


def _child(url: str, threads: int, commits: int, ready: Any, go: Any, out: Any) -> None:
    make_engine(url).dispose()  # imports and the first connection before the clock starts
    ready.put(True)
    go.wait()
    out.put(_writers(url, threads, commits))


def measure(processes: int, threads: int, commits: int) -> tuple[float, int]:
    """Commits a second over all writers, and the writers' errors."""
    folder = tempfile.mkdtemp(prefix="sqlite-writes-")
    url = f"sqlite:///{Path(folder) / 'bench.sqlite'}"
    engine = make_engine(url)
    with engine.begin() as conn:
        conn.exec_driver_sql("CREATE TABLE t (id INTEGER PRIMARY KEY, v TEXT)")
    engine.dispose()
    total = processes * threads * commits
    if processes == 1:
        seconds, errors = _writers(url, threads, commits)
        return total / seconds, errors
    context = multiprocessing.get_context("spawn")
    ready, out, go = context.Queue(), context.Queue(), context.Event()
    args = (url, threads, commits, ready, go, out)
    procs = [context.Process(target=_child, args=args) for _ in range(processes)]
    for p in procs:
        p.start()
    for _ in procs:
        ready.get(timeout=120)
    began = time.perf_counter()
    go.set()
    results = [out.get(timeout=600) for _ in procs]
    seconds = time.perf_counter() - began
    for p in procs:
        p.join(30)
    return total / seconds, sum(errors for _, errors in results)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--commits", type=int, default=50, help="per writer thread")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    print("processes threads  commits/s (median)  runs                errors")
    for processes, threads in SETTINGS:
        runs = [measure(processes, threads, args.commits) for _ in range(args.repeats)]
        rates = [rate for rate, _ in runs]
        shown = " ".join(f"{r:.0f}" for r in rates)
        errors = sum(e for _, e in runs)
        median = statistics.median(rates)
        print(f"{processes:9d} {threads:7d}  {median:17.0f}  {shown:19s} {errors}")


if __name__ == "__main__":
    main()
