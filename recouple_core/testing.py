"""Helpers for tests of code built on recouple_core: small random datasets and configs."""

from __future__ import annotations

import numpy as np

from recouple_core.dataset import PreferenceData


def make_random_pairs(
    rng: np.random.Generator,
    n: int = 32,
    *,
    steps: int = 4,
    obs_dim: int = 6,
    act_dim: int = 2,
    tasks: tuple[str, ...] = ("push the block", "lift the block"),
    rationale_fraction: float = 1.0,
    tie_fraction: float = 0.0,
) -> PreferenceData:
    """Pairs whose label follows the sign of obs[..., 0] summed over the segment.

    Args:
        rng: Randomness.
        n: Number of pairs.
        steps: Segment length T.
        obs_dim: Observation width (at least 1).
        act_dim: Action width.
        tasks: Task texts; pairs are spread over them.
        rationale_fraction: Share of pairs that get the rationale "moves the block further".
        tie_fraction: Share of pairs labelled 0.5.
    """
    obs_a = rng.normal(size=(n, steps, obs_dim)).astype(np.float32)
    obs_b = rng.normal(size=(n, steps, obs_dim)).astype(np.float32)
    label = (obs_a[..., 0].sum(1) > obs_b[..., 0].sum(1)).astype(np.float32)
    label[rng.random(n) < tie_fraction] = 0.5
    rationale = np.where(rng.random(n) < rationale_fraction, "moves the block further", "")
    return PreferenceData(
        obs_a=obs_a,
        act_a=rng.normal(size=(n, steps, act_dim)).astype(np.float32),
        obs_b=obs_b,
        act_b=rng.normal(size=(n, steps, act_dim)).astype(np.float32),
        label=label,
        task_id=rng.integers(0, len(tasks), n),
        task_texts=tasks,
        task_names=tuple(f"t{i}" for i in range(len(tasks))),
        rationale=rationale,
    )
