"""The probes that time each kind of job, and the plan of the jobs that end before the deadline."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from experiments.device_kit.jobs import Job, run_job
from experiments.device_kit.pool import WorkerPool

SAFETY = 1.15
"""The plan counts each job as this many times its probed estimate."""


@dataclass(frozen=True)
class Probe:
    """Measured speed of one kind of job with every worker busy."""

    kind: str
    updates: tuple[int, int]
    seconds: tuple[float, float]
    workers: int

    @property
    def rate(self) -> float:
        """Updates per second of one worker: the difference of the two probe runs (the longer
        run alone where timing noise makes it no slower than the shorter)."""
        du = self.updates[1] - self.updates[0]
        dt = self.seconds[1] - self.seconds[0]
        return du / dt if dt > 0.05 * self.seconds[1] else self.updates[1] / self.seconds[1]

    @property
    def overhead(self) -> float:
        """Seconds a job spends outside its updates (data to the device, evaluation)."""
        return max(self.seconds[0] - self.updates[0] / self.rate, 0.0)

    def estimate(self, job: Job) -> float:
        """Expected seconds of ``job`` (the per-task multiplier is in the kind already)."""
        return self.overhead + job.max_updates / self.rate


def probe(
    pool: WorkerPool,
    job: Job,
    workers: int,
    updates: int,
    fn: Callable[[Job, float, float | None], dict[str, Any]] = run_job,
) -> Probe:
    """Run ``workers`` copies of ``job`` at ``updates`` and 3×``updates``, all at once.

    A first round of one update per copy starts the workers and loads the job's data, so
    that neither probe pays for them (a job does once per worker, not per job).

    Args:
        pool: The workers.
        job: A job of the kind to probe.
        workers: The pool's processes (copies per round).
        updates: Updates of the shorter probe run.
        fn: What a worker runs for a job (default :func:`run_job`, the reward-model jobs).
    """
    seconds = []
    for n in (1, updates, 3 * updates):
        futures = [pool.submit(fn, replace(job, max_updates=n), 0.0, None) for _ in range(workers)]
        seconds.append(float(np.median([f.result()["seconds"] for f in futures])))
    return Probe(job.kind, (updates, 3 * updates), (seconds[1], seconds[2]), workers)


def plan_jobs(
    jobs: Sequence[Job], probes: Mapping[str, Probe], workers: int, seconds_left: float
) -> tuple[list[tuple[Job, float]], list[Job]]:
    """Jobs (with estimates) that end within ``seconds_left`` on ``workers``, in order.

    Each job goes to the worker that is free first; a job that would end after the deadline
    is left out, and later (shorter) jobs may still fit.

    Args:
        jobs: The jobs in priority order.
        probes: The probe of each job's kind.
        workers: Processes sharing the device.
        seconds_left: Seconds until the deadline.

    Returns:
        The planned jobs with their estimates (``SAFETY`` included), and the jobs left out.
    """
    free = [0.0] * workers
    planned: list[tuple[Job, float]] = []
    left_out: list[Job] = []
    for job in jobs:
        estimate = probes[job.kind].estimate(job) * SAFETY
        i = int(np.argmin(free))
        if free[i] + estimate <= seconds_left:
            free[i] += estimate
            planned.append((job, estimate))
        else:
            left_out.append(job)
    return planned, left_out
