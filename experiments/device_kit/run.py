"""``run``: probe each kind of job, plan what ends before the deadline, train it, report."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

from experiments.device_kit.checks import device_checks
from experiments.device_kit.jobs import Job, kit_jobs, run_job
from experiments.device_kit.pack import EMBEDDINGS, load_kit
from experiments.device_kit.plan import SAFETY, Probe, plan_jobs, probe
from experiments.device_kit.pool import WorkerPool
from experiments.device_kit.report import Reports, device_name, write_summary
from recouple_core.encoders.language import load_embeddings


@dataclass
class _Run:
    """One run: its settings, what it has measured and planned so far, and its reports."""

    kit: Mapping[str, Any]
    jobs: list[Job]
    reports: Reports
    device: str
    workers: int
    deadline_s: float
    command: str
    log: TextIO
    start: float
    checks: list[dict[str, str]] = field(default_factory=list)
    probes: dict[str, Probe] = field(default_factory=dict)
    planned: list[tuple[Job, float]] = field(default_factory=list)
    left_out: list[Job] = field(default_factory=list)
    job_fn: Callable[[Job, float, float | None], dict[str, Any]] = run_job
    """What a worker runs for a planned job."""
    probe_fn: Callable[[Job, float, float | None], dict[str, Any]] = run_job
    """What a worker runs for a probe of a job."""

    @property
    def deadline(self) -> float:
        """Epoch seconds by which every job must have ended."""
        return self.start + self.deadline_s

    def say(self, line: str) -> None:
        """One progress line to the log."""
        print(line, file=self.log, flush=True)

    def summarise(self) -> dict[str, Any]:
        """The summary so far, also written to ``summary.md``."""
        summary = {
            "device": device_name(self.device),
            "workers": self.workers,
            "deadline_s": self.deadline_s,
            "seconds": time.time() - self.start,
            "jobs": len(self.jobs),
            "planned": len(self.planned),
            "done": sum(j["status"] == "done" for j in self.reports.jobs),
            "probes": [
                asdict(p) | {"rate": p.rate, "overhead": p.overhead} for p in self.probes.values()
            ],
            "checks": self.checks,
        }
        path = self.reports.out_dir / "summary.md"
        write_summary(
            path, summary, self.reports.jobs, self.left_out, self.kit["budget"], self.command
        )
        return summary


def run_kit(
    kit_dir: Path,
    out_dir: Path,
    *,
    seeds: Sequence[int] = (0, 1, 2),
    device: str = "cuda",
    workers: int = 8,
    threads: int = 1,
    deadline_s: float = 420.0,
    probe_updates: int = 500,
    max_updates: int | None = None,
    checks_first: bool = True,
    check_timing: bool = True,
    command: str = "",
    log: Any = None,
) -> dict[str, Any]:
    """Train the kit's jobs that fit before the deadline; write the reports (package docstring).

    Args:
        kit_dir: A directory written by :func:`~experiments.device_kit.pack.pack_kit`.
        out_dir: Where reports go: ``summary.md``, ``plan.csv``, ``jobs.csv``, ``rows.csv``
            and ``TABLE/results.{csv,md,png}``.
        seeds: Training seeds.
        device: Torch device of every worker.
        workers: Training processes sharing the device.
        threads: Torch CPU threads per worker.
        deadline_s: Seconds from the start by which every job must have ended (probes count).
        probe_updates: Updates of the shorter probe run (the longer runs three times as many).
        max_updates: Override of the kit's budget (smoke tests; the reports say so).
        checks_first: Run :func:`~experiments.device_kit.checks.device_checks` before the jobs
            (their time counts).
        check_timing: Include the paper-shaped image timing in the checks.
        command: The command line, for the reports.
        log: File for progress lines (default stderr).

    Returns:
        The summary: probes, plan counts, jobs done, seconds.
    """
    start = time.time()
    kit, jobs = _load(kit_dir, seeds, max_updates)
    header = _header(command, device, workers, deadline_s)
    reports = Reports(kit, out_dir, header)
    run = _Run(kit, jobs, reports, device, workers, deadline_s, command, log or sys.stderr, start)
    _check_device(run, checks_first, check_timing)
    with WorkerPool(workers, str(kit_dir), device, threads) as pool:
        return execute(run, pool, probe_updates)


def execute(run: _Run, pool: WorkerPool, probe_updates: int) -> dict[str, Any]:
    """Probe each kind of job, plan, and train the plan on ``pool``; the run's summary, also
    when stopped (Ctrl-C, the device script's timeout): what ran is reported."""
    try:
        _probe_kinds(run, pool, probe_updates)
        _plan(run)
        _train(run, pool)
    finally:
        summary = run.summarise()
    return summary


def _load(
    kit_dir: Path, seeds: Sequence[int], max_updates: int | None
) -> tuple[dict[str, Any], list[Job]]:
    """The kit (its budget as the reports give it) and its jobs in priority order."""
    kit = load_kit(kit_dir)
    jobs = kit_jobs(kit, seeds, max_updates)
    encoder = load_embeddings(kit_dir / EMBEDDINGS)
    if encoder.spec != kit["encoder"]:
        raise ValueError(f"{kit_dir}: embeddings are {encoder.spec!r}, kit says {kit['encoder']!r}")
    budget = f"{kit['budget']}; overridden: {max_updates} updates" if max_updates else kit["budget"]
    return {**kit, "budget": budget}, jobs


def _header(command: str, device: str, workers: int, deadline_s: float) -> list[str]:
    """The lines every table report starts with."""
    header = [
        f"Command: `{command}`" if command else "",
        f"Device run on {device_name(device)}: {workers} workers sharing it, deadline "
        f"{deadline_s / 60:.1f} min; see summary.md for the plan and the jobs left out.",
    ]
    return [h for h in header if h]


def _check_device(run: _Run, enabled: bool, timing: bool) -> None:
    try:
        run.checks = device_checks(run.device, timing=timing) if enabled else []
    except Exception as exc:  # reported, and the jobs still run
        run.checks = [{"check": "device checks", "result": "FAIL", "detail": repr(exc)[:300]}]
    for row in run.checks:
        run.say(f"check {row['check']}: {row['result']} {row.get('detail', '')}")


def _probe_kinds(run: _Run, pool: WorkerPool, updates: int) -> None:
    for job in run.jobs:
        if job.kind not in run.probes:
            run.probes[job.kind] = p = probe(pool, job, run.workers, updates, run.probe_fn)
            run.say(
                f"probe {job.kind}: {p.rate:.0f} updates/s per worker, {p.overhead:.1f} s overhead"
            )


def _plan(run: _Run) -> None:
    seconds_left = run.deadline - time.time()
    run.planned, run.left_out = plan_jobs(run.jobs, run.probes, run.workers, seconds_left)
    run.reports.plan(run.planned, run.left_out)
    run.say(f"plan: {len(run.planned)} of {len(run.jobs)} jobs")
    run.summarise()


def _train(run: _Run, pool: WorkerPool) -> None:
    """Submit every planned job; report each as it ends."""
    futures = {
        pool.submit(run.job_fn, job, estimate / SAFETY, run.deadline): (job, estimate)
        for job, estimate in run.planned
    }
    pending = set(futures)
    while pending:
        done, pending = wait(pending, return_when=FIRST_COMPLETED)
        for future in done:
            _record(run, *futures[future], future)


def _record(run: _Run, job: Job, estimate: float, future: Future[dict[str, Any]]) -> None:
    try:
        result = future.result()
    except Exception as exc:  # a worker that died (the pool is then broken)
        result = {"job": job, "status": f"failed: {exc!r}"[:300], "rows": []}
    run.reports.add(result, estimate)
    run.summarise()
    run.say(f"{time.time() - run.start:6.0f} s  {job.name}: {result['status']}")
