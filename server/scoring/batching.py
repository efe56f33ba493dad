"""Micro-batching: concurrent requests of one model scored in one forward pass.

A forward pass over N trajectories costs far less than N passes over one (the 512-512 MLP is
a few GEMMs whose rows are the steps). Requests for the same scorer and input shape queue
here; while one pass runs, the next requests gather, and when it ends the first of them runs
all that gathered. An idle server adds no wait: a lone request is scored at once.
"""

from __future__ import annotations

import threading
from collections.abc import Hashable
from dataclasses import dataclass, field

import numpy as np

from recouple_core.inference import RewardScorer, ScoreResult


@dataclass
class _Job:
    obs: np.ndarray  # (N, T, ...)
    act: np.ndarray  # (N, T, A)
    tasks: list[str]  # N task texts
    reasons: list[str] | None  # N rationales, or none for the whole job
    woken: threading.Event = field(default_factory=threading.Event)
    result: ScoreResult | None = None
    error: BaseException | None = None
    leads: bool = False


@dataclass
class _Line:
    """The jobs waiting for one scorer and shape, and whether a pass is running for them."""

    waiting: list[_Job] = field(default_factory=list)
    running: bool = False


class MicroBatcher:
    """Scores jobs in batches of at most ``max_rows`` trajectories."""

    def __init__(self, max_rows: int = 1024) -> None:
        self.max_rows = max_rows
        self._lines: dict[Hashable, _Line] = {}
        self._lock = threading.Lock()
        self.passes = 0

    def score(
        self,
        scorer: RewardScorer,
        obs: np.ndarray,
        act: np.ndarray,
        tasks: list[str],
        reasons: list[str] | None,
    ) -> ScoreResult:
        """``scorer.score(obs, act, tasks, reasons)``, possibly in one pass with other jobs."""
        job = _Job(obs, act, tasks, reasons)
        key = (id(scorer), obs.shape[1:], obs.dtype.str, act.shape[1:], reasons is not None)
        with self._lock:
            line = self._lines.setdefault(key, _Line())
            line.waiting.append(job)
            job.leads = not line.running
            line.running = True
        if not job.leads:
            job.woken.wait()
        if job.leads:
            self._run(scorer, line)
        if job.error is not None:
            raise job.error
        assert job.result is not None
        return job.result

    def _run(self, scorer: RewardScorer, line: _Line) -> None:
        """Score what waits, then hand the line to the first job that arrived meanwhile."""
        with self._lock:
            batch: list[_Job] = []
            rows = 0
            while line.waiting and (not batch or rows + len(line.waiting[0].obs) <= self.max_rows):
                rows += len(line.waiting[0].obs)
                batch.append(line.waiting.pop(0))
        try:
            _score_together(scorer, batch)
        finally:
            self.passes += 1
            with self._lock:
                if line.waiting:
                    line.waiting[0].leads = True
                    line.waiting[0].woken.set()
                else:
                    line.running = False
            for job in batch:
                job.woken.set()


def _score_together(scorer: RewardScorer, batch: list[_Job]) -> None:
    """One pass over the concatenated jobs; each job gets its rows of the result."""
    try:
        obs = np.concatenate([job.obs for job in batch])
        act = np.concatenate([job.act for job in batch])
        tasks = [text for job in batch for text in job.tasks]
        with_reasons = batch[0].reasons is not None
        reasons = [r for job in batch for r in job.reasons or ()] if with_reasons else None
        result = scorer.score(obs, act, tasks, reasons)
    except BaseException as exc:
        for job in batch:
            job.error = exc
        raise
    start = 0
    for job in batch:
        rows = slice(start, start + len(job.obs))
        job.result = ScoreResult(
            step_rewards=result.step_rewards[rows],
            returns=result.returns[rows],
            aligned=_rows(result.aligned, rows),
            orthogonal=_rows(result.orthogonal, rows),
            step_aligned=_rows(result.step_aligned, rows),
        )
        start = rows.stop


def _rows(part: np.ndarray | None, rows: slice) -> np.ndarray | None:
    return None if part is None else part[rows]
