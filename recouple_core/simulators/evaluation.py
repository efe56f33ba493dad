"""What the suites' policy evaluations share: seeded episode seeds, the result record and the
pool of processes that roll a policy checkpoint out.

Episode ``i`` of an evaluation seeded ``s`` starts from a seed derived from (s,
:data:`EVAL_STREAM`, i), apart from the collections' seeds, so a result does not depend on
how many worker processes roll the episodes out.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from recouple_core.policy.checkpoint import Policy, load_policy

Job = TypeVar("Job")

EVAL_STREAM = 7  # keeps evaluation seeds apart from the collection's


@dataclass(frozen=True)
class EvalResult:
    """Outcome of E evaluation episodes.

    Attributes:
        successes: (E,) bool, success reached within the episode.
        returns: (E,) environment return of each episode.
        seeds: (E,) the episodes' initialisation seeds.
        wall_s: Wall-clock seconds of the evaluation.
    """

    successes: np.ndarray
    returns: np.ndarray
    seeds: np.ndarray
    wall_s: float

    @property
    def success_rate(self) -> float:
        """Share of successful episodes."""
        return float(self.successes.mean())


def episode_seeds(seed: int, episodes: int) -> np.ndarray:
    """(E,) initialisation seeds of an evaluation's episodes."""
    return np.array(
        [
            np.random.SeedSequence([seed, EVAL_STREAM, i]).generate_state(1)[0] >> 1
            for i in range(episodes)
        ],
        dtype=np.int64,
    )


_POLICY: Policy | None = None


def _load_worker_policy(path: str) -> None:
    import torch

    global _POLICY
    torch.set_num_threads(1)
    _POLICY = load_policy(path)


def worker_policy() -> Policy:
    """The policy this process's :func:`map_with_policy` loaded."""
    assert _POLICY is not None, "worker not initialised"
    return _POLICY


def map_with_policy(
    path: str | Path, run: Callable[[Job], Any], jobs: Sequence[Job], workers: int
) -> list[Any]:
    """``run`` over ``jobs`` in order, each process having loaded the policy at ``path`` once
    (:func:`worker_policy`). ``workers`` spawned processes (torch is loaded in the parent), or
    this process (and one torch thread) for ``workers`` <= 1. ``run`` must be importable by
    name (a module-level function)."""
    if workers <= 1:
        _load_worker_policy(str(path))
        return list(map(run, jobs))
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=_load_worker_policy, initargs=(str(path),)) as pool:
        return pool.map(run, jobs)
