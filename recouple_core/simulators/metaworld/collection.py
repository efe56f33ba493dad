"""Collecting a task's trajectories in parallel, and caching them on disk.

A :class:`TrajectoryCounts` says how many episodes of each behaviour category to roll out; the
noisy-expert episodes cycle through the noise levels σ = 0.1, 0.3, 0.5. Every episode has its own
seed, derived from the suite seed, the task, the split and the episode's index, so a collection
is reproducible whatever the number of worker processes.

Worker processes are forked and keep their simulators for their lifetime.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from recouple_core.simulators.metaworld.episode import EnvPool, Episode
from recouple_core.simulators.metaworld.tasks import TASKS
from recouple_core.simulators.provenance import installed_versions

NOISE_LEVELS = (0.1, 0.3, 0.5)
SPLITS = ("train", "val")
PACKAGES = ("metaworld", "mujoco", "gymnasium", "numpy")


@dataclass(frozen=True)
class TrajectoryCounts:
    """Episodes per task of each behaviour category.

    Args:
        expert: Noisy-expert episodes, spread evenly over σ ∈ {0.1, 0.3, 0.5}.
        random: Uniform-random-action episodes.
        other_init: Episodes of the expert acting for another initialisation.
        sibling: Episodes of the sibling task's expert.
        max_steps: Step limit of every episode (500 in the paper; tests use less).
    """

    expert: int
    random: int
    other_init: int
    sibling: int
    max_steps: int = 500

    def __post_init__(self) -> None:
        if min(self.expert, self.random, self.other_init, self.sibling) < 0:
            raise ValueError(f"episode counts must be >= 0, got {self}")

    @property
    def total(self) -> int:
        """Episodes per task."""
        return self.expert + self.random + self.other_init + self.sibling

    def categories(self) -> list[tuple[str, float]]:
        """(policy, noise) of every episode, in collection order."""
        plan = [("expert", NOISE_LEVELS[i % len(NOISE_LEVELS)]) for i in range(self.expert)]
        plan += [("random", 0.0)] * self.random
        plan += [("other-init", 0.0)] * self.other_init
        plan += [("sibling", 0.0)] * self.sibling
        return plan


@dataclass(frozen=True)
class Job:
    """One episode to collect."""

    task: str
    split: str
    index: int
    policy: str
    noise: float
    seed: int
    max_steps: int


def plan_jobs(tasks: Sequence[str], counts: Mapping[str, TrajectoryCounts], seed: int) -> list[Job]:
    """Every episode of the given tasks and splits, each with its own derived seed.

    Args:
        tasks: Short task names.
        counts: Split name -> episode counts.
        seed: The suite seed.
    """
    task_ids = list(TASKS)
    jobs = []
    for task in tasks:
        for split, split_counts in counts.items():
            key = [seed, task_ids.index(task), SPLITS.index(split)]
            for i, (policy, noise) in enumerate(split_counts.categories()):
                ep_seed = int(np.random.SeedSequence([*key, i]).generate_state(1)[0] >> 1)
                jobs.append(Job(task, split, i, policy, noise, ep_seed, split_counts.max_steps))
    return jobs


_POOL: EnvPool | None = None


def _init_worker() -> None:
    global _POOL
    _POOL = EnvPool()


def _run_job(job: Job) -> tuple[Job, Episode, float]:
    # Worker processes keep one EnvPool for their lifetime (set by _init_worker).
    pool = _POOL if _POOL is not None else EnvPool()
    start = time.process_time()
    episode = pool.collect(
        job.task,
        policy=job.policy,
        noise=job.noise,
        seed=job.seed,
        record_states=False,
        max_steps=job.max_steps,
    )
    return job, episode, time.process_time() - start


def _results(jobs: Sequence[Job], workers: int) -> Iterator[tuple[Job, Episode, float]]:
    if workers <= 1:
        _init_worker()
        yield from map(_run_job, jobs)
        return
    # fork: works from scripts without a __main__ guard; workers use neither torch nor GL.
    ctx = mp.get_context("fork")
    with ctx.Pool(workers, initializer=_init_worker) as pool:
        yield from pool.imap_unordered(_run_job, jobs, chunksize=2)


def collect_jobs(
    jobs: Sequence[Job], *, workers: int = 2, progress: bool = True
) -> tuple[dict[tuple[str, str], list[Episode]], float]:
    """Roll out every job, ``workers`` processes at a time, with a tqdm progress bar.

    Returns:
        (task, split) -> its episodes in job order, and the CPU seconds the rollouts took (the
        wall time an otherwise idle machine would need is about that over ``workers``).
    """
    from tqdm.auto import tqdm

    found: dict[tuple[str, str, int], Episode] = {}
    cpu_seconds = 0.0
    bar = tqdm(total=len(jobs), desc="Meta-World episodes", unit="ep", disable=not progress)
    with bar:
        for job, episode, cpu in _results(jobs, workers):
            found[(job.task, job.split, job.index)] = episode
            cpu_seconds += cpu
            bar.update(1)
    out: dict[tuple[str, str], list[Episode]] = {}
    for job in jobs:
        out.setdefault((job.task, job.split), []).append(found[(job.task, job.split, job.index)])
    return out, cpu_seconds


def package_versions() -> dict[str, str]:
    """Versions of the packages a collection depends on."""
    return installed_versions(PACKAGES)
