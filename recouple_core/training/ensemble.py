"""Bootstrap ensembles: K members, each trained on a resample of the pairs with its own seed.

The members' spread is the uncertainty that active query selection scores pairs by
(:mod:`recouple_core.acquisition`) and that scoring reports beside each return. Member ``k``
trains on the pairs drawn with replacement by ``numpy.random.default_rng([seed, k])`` (as many
draws as there are pairs) and with ``TrainConfig.seed = seed + 1 + k``, so that no member
shares its initialisation with the model trained on all the pairs at ``seed``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

import numpy as np

from recouple_core.config import TrainConfig
from recouple_core.dataset import PreferenceData
from recouple_core.encoders.language import LanguageEncoder
from recouple_core.reward.model import RewardModel
from recouple_core.training.fit import fit

MAX_MEMBERS = 16


def bootstrap_indices(n_pairs: int, member: int, seed: int) -> np.ndarray:
    """(n_pairs,) int64 indices drawn with replacement: member ``member``'s resample.

    Raises:
        ValueError: If ``n_pairs`` < 1 or ``member`` < 0.
    """
    if n_pairs < 1 or member < 0:
        raise ValueError(f"need n_pairs >= 1 and member >= 0, got {n_pairs} and {member}")
    rng = np.random.default_rng([seed, member])
    return rng.integers(0, n_pairs, size=n_pairs, dtype=np.int64)


def fit_ensemble(
    train: PreferenceData,
    val: Mapping[str, PreferenceData],
    config: TrainConfig,
    encoder: LanguageEncoder,
    size: int,
    *,
    progress: bool = False,
) -> list[RewardModel]:
    """Train ``size`` bootstrap members of a multi-task method (module docstring).

    Args:
        train: The training pairs the resamples are drawn from.
        val: Validation splits, as for :func:`~recouple_core.training.fit.fit`.
        config: The run's configuration; each member overrides only its seed.
        encoder: Frozen language encoder.
        size: Number of members, 1 to :data:`MAX_MEMBERS`.
        progress: Show progress bars.

    Returns:
        The members' models, member 0 first.

    Raises:
        ValueError: On a size out of range or a per-task method (one model per task has no
            single ensemble).
    """
    if not 1 <= size <= MAX_MEMBERS:
        raise ValueError(f"ensemble_size: must be in 1..{MAX_MEMBERS}, got {size}")
    if config.spec.per_task:
        raise ValueError(f"ensemble_size: {config.method} trains one model per task; use bt-multi")
    members = []
    for k in range(size):
        sample = train.subset(bootstrap_indices(train.n_pairs, k, config.seed))
        member_config = replace(config, seed=config.seed + 1 + k)
        (result,) = fit(sample, val, member_config, encoder, progress=progress).models.values()
        members.append(result.model)
    return members
