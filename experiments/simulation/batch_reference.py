"""The batch benchmark that ``recouple simulate`` is compared with, and the comparison.

The data comes from the Meta-World suite builder
(:func:`recouple_core.simulators.metaworld.build_metaworld_suite`): its seeded, cached
trajectories of one task (the ones the simulation uploads) and its labelled validation pairs of
that task (the ones the simulation scores through the API). A batch run at seed ``s`` draws its
training pairs from those trajectories with the suite's :func:`label_pairs` and the paper's
simulated annotator (``default_annotator``), seeded with ``s``, and trains with
:func:`recouple_core.training.fit.fit` at training seed ``s``; its accuracy is the benchmark's
:func:`recouple_core.training.fit.evaluate` on the validation pairs.

The HTTP loop draws its pairs with the server's sampler instead, so the pairs of the two differ
for the same seed; the batch runs therefore redraw their pairs per seed too, and their spread
over seeds (pair draw, rationale draw, initialisation, batch order) is the noise the two must
agree within: :func:`compare`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from recouple_core.config import TrainConfig
from recouple_core.dataset import PreferenceData
from recouple_core.encoders.language import LanguageEncoder

CONFIDENCE = 0.99  # two-sided level of the prediction interval in :func:`compare`


@dataclass(frozen=True)
class BenchmarkData:
    """One task's data from the suite builder.

    Args:
        task: The Meta-World task.
        episodes: Its training trajectories (``Episode`` objects), uploaded by the simulation.
        val: Its labelled validation pairs.
        cache_path: The suite's trajectory cache.
    """

    task: str
    episodes: list[Any]
    val: PreferenceData
    cache_path: Path

    @property
    def counted_val_pairs(self) -> int:
        """Validation pairs an accuracy counts (ties excluded)."""
        return int((self.val.label != 0.5).sum())


def benchmark_data(
    task: str,
    cache_dir: Path,
    *,
    seed: int,
    train_counts: Any,
    val_counts: Any,
    pairs: int,
    val_pairs: int,
    workers: int,
) -> BenchmarkData:
    """Build (or reuse) the suite at ``seed`` with these counts; returns ``task``'s part."""
    from recouple_core.simulators.metaworld import build_metaworld_suite
    from recouple_core.simulators.metaworld.store import load_episodes

    suite = build_metaworld_suite(
        cache_dir,
        profile="quick",
        seed=seed,
        progress=False,
        workers=workers,
        train_counts=train_counts,
        val_counts=val_counts,
        train_pairs=pairs,
        val_pairs=val_pairs,
        play_per_task=1,
    )
    name = f"{task}-train.npz"  # the suite's cache layout, listed in its manifest
    if name not in suite.manifest.get("files", []):
        raise ValueError(f"the suite cache {suite.cache_path} has no {name}")
    episodes = load_episodes(suite.cache_path / name, task)
    return BenchmarkData(task, episodes, suite.val[task], suite.cache_path)


def draw_pairs(data: BenchmarkData, n_pairs: int, seed: int) -> PreferenceData:
    """``n_pairs`` pairs of the training trajectories, labelled by the paper's annotator."""
    from recouple_core.simulators.metaworld import default_annotator, task_spec
    from recouple_core.simulators.metaworld.pairs import SEGMENT_LENGTH, label_pairs

    spec = task_spec(data.task)
    rng = np.random.default_rng(seed)
    p = label_pairs(data.episodes, n_pairs, default_annotator(spec), rng, SEGMENT_LENGTH)
    return PreferenceData(
        obs_a=p.obs_a,
        act_a=p.act_a,
        obs_b=p.obs_b,
        act_b=p.act_b,
        label=p.label,
        task_id=np.zeros(len(p.label), dtype=np.int64),
        task_texts=(spec.text,),
        task_names=(data.task,),
        rationale=p.rationale,
        meta={"benchmark": "metaworld", "split": "train", "seed": seed},
    )


def batch_accuracy(
    data: BenchmarkData,
    n_pairs: int,
    config: TrainConfig,
    encoder: LanguageEncoder,
    seed: int,
) -> float:
    """One batch benchmark run at ``seed``: its validation accuracy."""
    from recouple_core.training.fit import evaluate, fit

    train = draw_pairs(data, n_pairs, seed)
    result = fit(train, {"val": data.val}, replace(config, seed=seed), encoder, progress=False)
    return evaluate(result, {"val": data.val}, encoder)["val"][data.task]


@dataclass(frozen=True)
class Agreement:
    """The HTTP loops' accuracy against the batch runs' (module docstring)."""

    http: tuple[float, ...]
    batch: tuple[float, ...]
    tolerance: float

    @property
    def http_mean(self) -> float:
        """Mean accuracy of the HTTP loops."""
        return float(np.mean(self.http))

    @property
    def batch_mean(self) -> float:
        """Mean accuracy of the batch runs."""
        return float(np.mean(self.batch))

    @property
    def batch_std(self) -> float:
        """Sample standard deviation of the batch runs over seeds."""
        return float(np.std(self.batch, ddof=1))

    @property
    def difference(self) -> float:
        """HTTP mean minus batch mean."""
        return self.http_mean - self.batch_mean

    @property
    def agree(self) -> bool:
        """Whether the difference is within the tolerance."""
        return abs(self.difference) <= self.tolerance


def compare(http: Sequence[float], batch: Sequence[float], counted_val_pairs: int) -> Agreement:
    """Do the HTTP loops' accuracies come from the batch runs' distribution?

    The tolerance is the half-width of the 99% prediction interval for the mean of
    ``len(http)`` more runs from the batch runs' mean and sample standard deviation (Student's
    t with ``len(batch) - 1`` degrees of freedom), never narrower than two validation pairs'
    worth of accuracy (accuracies move in steps of one pair).

    Raises:
        ValueError: With fewer than one HTTP accuracy, two batch accuracies or one counted pair.
    """
    from scipy.stats import t as student_t

    if len(http) < 1 or len(batch) < 2 or counted_val_pairs < 1:
        raise ValueError(
            f"need >= 1 HTTP and >= 2 batch accuracies and >= 1 counted validation pair, got "
            f"{len(http)}, {len(batch)} and {counted_val_pairs}"
        )
    std = float(np.std(batch, ddof=1))
    quantile = float(student_t.ppf(0.5 + CONFIDENCE / 2, len(batch) - 1))
    spread = quantile * std * math.sqrt(1 / len(http) + 1 / len(batch))
    return Agreement(tuple(http), tuple(batch), max(spread, 2 / counted_val_pairs))
