"""What the suites' policy evaluations share: seeded episode seeds and the result record.

Episode ``i`` of an evaluation seeded ``s`` starts from a seed derived from (s,
:data:`EVAL_STREAM`, i), apart from the collections' seeds, so a result does not depend on
how many worker processes roll the episodes out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
