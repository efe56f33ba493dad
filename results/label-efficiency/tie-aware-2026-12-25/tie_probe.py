"""How well ties can be told from the observations, on the uploaded ManiSkill trajectories.

A 10-nearest-neighbour classifier of "equal" (the segments' ground-truth returns tie) on
|mean obs(A) - mean obs(B)|, each dimension standardised, trained on 1000 random segment pairs
and tested on 1000 others. Usage: ``python tie_probe.py CACHE_DIR`` (the benchmark's cache).
"""

import sys
from pathlib import Path

import numpy as np

from experiments.active.cli import PROFILES
from experiments.active.suites import Trajectory, load_task_data


def pair(rng: np.random.Generator, trajs: list[Trajectory], steps: int) -> tuple[np.ndarray, bool]:
    """A random pair's feature and whether it ties."""
    parts = []
    for _ in range(2):
        t = trajs[int(rng.integers(len(trajs)))]
        s = int(rng.integers(0, len(t.rewards) - steps + 1))
        parts.append((t.obs[s : s + steps].mean(0), t.rewards[s : s + steps].sum()))
    (fa, ra), (fb, rb) = parts
    return np.abs(fa - fb), bool(ra == rb)


def main(cache: Path) -> None:
    for task in ("pick", "place"):
        data = load_task_data("maniskill", task, PROFILES["long"].data, cache)
        rng = np.random.default_rng(0)
        drawn = [pair(rng, data.trajectories, data.segment_length) for _ in range(2000)]
        x = np.array([f for f, _ in drawn])
        y = np.array([t for _, t in drawn])
        x = x / (x.std(0) + 1e-9)
        train, test = x[:1000], x[1000:]
        dist = (test**2).sum(1)[:, None] + (train**2).sum(1)[None] - 2 * test @ train.T
        p = y[:1000][np.argsort(dist, 1)[:, :10]].mean(1)
        least = y[1000:][np.argsort(p, kind="stable")[:300]].mean()
        right = ((p > 0.5) == y[1000:]).mean()
        print(
            f"{task}: tie rate {y.mean():.3f}, 10-NN accuracy {right:.3f}, "
            f"ties among the 30% least tie-like {least:.3f}"
        )


if __name__ == "__main__":
    main(Path(sys.argv[1]))
