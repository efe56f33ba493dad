"""Simulated answers that depend on the pair, never on the order the service serves it in.

Both loops over HTTP (``recouple simulate``: :mod:`experiments.simulation.http_loop`, and the
label-efficiency rounds: :mod:`experiments.active.loop`) answer the queries the service serves
with a :class:`PairJudge`. Each answer's random draws (B-Pref's mistake, the reason) come from a
generator seeded by the unordered pair's content and the run's seed, so:

- the same pair gets the same answer in every project of a run, whichever sides it was shown on
  and whatever was answered before it (the service serves queries in (priority, created_at,
  random id) order, and concurrent annotators interleave);
- several simulated annotators of one run are one teacher: a mistake on a pair is made by
  whoever is served it.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

from recouple_core.synthetic.annotator import Judgement, SegmentTruth, SimulatedAnnotator


class Uploaded(Protocol):
    """What the judge reads of an uploaded trajectory: its content and its ground truth."""

    @property
    def obs(self) -> np.ndarray: ...
    @property
    def actions(self) -> np.ndarray: ...
    @property
    def rewards(self) -> np.ndarray: ...
    @property
    def features(self) -> dict[str, np.ndarray]: ...


def trajectory_digest(traj: Uploaded) -> str:
    """A content key of the trajectory (its observations and actions), the same in every
    project it is uploaded to (the service's trajectory ids are random)."""
    digest = hashlib.sha256()
    for array in (traj.obs, traj.actions):
        digest.update(np.ascontiguousarray(array, dtype=np.float32).tobytes())
    return digest.hexdigest()[:32]


def segment_truth(traj: Uploaded, start: int, steps: int) -> SegmentTruth:
    """The ground truth of steps ``[start, start + steps)`` of ``traj``."""
    span = slice(start, start + steps)
    return SegmentTruth(traj.rewards[span], {c: v[span] for c, v in traj.features.items()})


def judge_pair(
    annotator: SimulatedAnnotator,
    left: tuple[str, SegmentTruth],
    right: tuple[str, SegmentTruth],
    seed: int,
) -> Judgement:
    """The annotator's answer to the served (left, right) pair, each side a (content key,
    ground truth).

    A function of the unordered pair's content and ``seed`` only: the pair is judged in the
    order of its keys with a generator seeded by both keys and ``seed``, and the choice turned
    back to the served sides. So the answer (choice, mistake, reason) to a pair does not depend
    on which queries were answered before it, nor on which side showed which segment; a pair
    asked twice under one seed gets the same answer (a mistake on it is the annotator's, every
    time).
    """
    swapped = right[0] < left[0]
    first, second = (right, left) if swapped else (left, right)
    key = hashlib.sha256(f"{first[0]}|{second[0]}".encode()).digest()
    rng = np.random.default_rng([seed, int.from_bytes(key[:8], "little")])
    judged = annotator.judge(first[1], second[1], rng)
    if swapped and judged.choice in ("a", "b"):
        return Judgement("b" if judged.choice == "a" else "a", judged.rationale)
    return judged


class PairJudge:
    """Answers served queries (the ``/queries/next`` reply's ``query``) with :func:`judge_pair`.

    Args:
        annotator: The simulated annotator.
        by_id: The service's trajectory id -> the uploaded trajectory.
        seed: The run's seed.
    """

    def __init__(
        self, annotator: SimulatedAnnotator, by_id: Mapping[str, Uploaded], seed: int
    ) -> None:
        self.annotator, self.by_id, self.seed = annotator, by_id, seed
        self._digests: dict[str, str] = {}

    def side(self, served: dict[str, Any], fps: float) -> tuple[str, SegmentTruth]:
        """One served side's content key (trajectory digest, first step, steps) and truth."""
        traj_id = served["video_url"].split("/trajectories/")[1].split("/")[0]
        traj = self.by_id[traj_id]
        if traj_id not in self._digests:
            self._digests[traj_id] = trajectory_digest(traj)
        start, steps = round(served["start_time"] * fps), int(served["steps"])
        return f"{self._digests[traj_id]}:{start}:{steps}", segment_truth(traj, start, steps)

    def __call__(self, query: dict[str, Any]) -> Judgement:
        """The answer to one served query."""
        fps = float(query["fps"])
        return judge_pair(
            self.annotator, self.side(query["left"], fps), self.side(query["right"], fps), self.seed
        )
