"""Segment pairs labelled by a simulated annotator, and play segments for offline RL.

Segments are windows of T consecutive steps of one episode (never across an episode end), drawn
uniformly over all such windows of a task's episodes; the two segments of a pair are drawn
independently. Labels and rationales come from a :class:`SimulatedAnnotator` that sees each
segment's per-step reward and features; skipped pairs are redrawn.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from recouple_core.simulators.metaworld.episode import Episode
from recouple_core.synthetic.annotator import SegmentTruth, SimulatedAnnotator

SEGMENT_LENGTH = 32
MAX_DRAWS_PER_PAIR = 100


def segment_windows(episodes: Sequence[Episode], length: int, extra: int = 0) -> np.ndarray:
    """(M, 2) int64 rows (episode index, start) of every window of ``length + extra`` steps.

    Raises:
        ValueError: If no episode is long enough.
    """
    rows = [
        np.stack([np.full(n, i), np.arange(n)], axis=1)
        for i, ep in enumerate(episodes)
        if (n := len(ep) - length - extra + 1) > 0
    ]
    if not rows:
        raise ValueError(f"no episode has {length + extra} steps")
    return np.concatenate(rows).astype(np.int64)


def _truth(ep: Episode, start: int, length: int) -> SegmentTruth:
    span = slice(start, start + length)
    return SegmentTruth(ep.rewards[span], {c: v[span] for c, v in ep.features.items()})


@dataclass(frozen=True)
class LabelledPairs:
    """The arrays of N labelled pairs of one task (fields as in ``PreferenceData``)."""

    obs_a: np.ndarray
    act_a: np.ndarray
    obs_b: np.ndarray
    act_b: np.ndarray
    label: np.ndarray
    rationale: np.ndarray


def label_pairs(
    episodes: Sequence[Episode],
    n_pairs: int,
    annotator: SimulatedAnnotator,
    rng: np.random.Generator,
    length: int = SEGMENT_LENGTH,
) -> LabelledPairs:
    """Draw ``n_pairs`` segment pairs of one task and let ``annotator`` judge them.

    Raises:
        ValueError: If the annotator skips nearly every pair (more than 100 draws per pair).
    """
    windows = segment_windows(episodes, length)
    picks: list[tuple[int, int, int, int]] = []
    labels: list[float] = []
    reasons: list[str] = []
    for _ in range(MAX_DRAWS_PER_PAIR * n_pairs):
        if len(picks) == n_pairs:
            break
        (ea, sa), (eb, sb) = windows[rng.integers(len(windows), size=2)]
        judgement = annotator.judge(
            _truth(episodes[ea], sa, length), _truth(episodes[eb], sb, length), rng
        )
        if judgement.label is None:
            continue
        picks.append((int(ea), int(sa), int(eb), int(sb)))
        labels.append(judgement.label)
        reasons.append(judgement.rationale)
    if len(picks) < n_pairs:
        raise ValueError(f"the annotator skipped too many pairs ({len(picks)} of {n_pairs} kept)")
    idx = np.asarray(picks, dtype=np.int64).reshape(-1, 4)
    return LabelledPairs(
        obs_a=_gather(episodes, idx[:, 0], idx[:, 1], length, "obs"),
        act_a=_gather(episodes, idx[:, 0], idx[:, 1], length, "actions"),
        obs_b=_gather(episodes, idx[:, 2], idx[:, 3], length, "obs"),
        act_b=_gather(episodes, idx[:, 2], idx[:, 3], length, "actions"),
        label=np.asarray(labels, dtype=np.float32),
        rationale=np.asarray(reasons, dtype=str),
    )


def _gather(
    episodes: Sequence[Episode], ep_idx: np.ndarray, starts: np.ndarray, length: int, name: str
) -> np.ndarray:
    return np.stack(
        [getattr(episodes[e], name)[s : s + length] for e, s in zip(ep_idx, starts, strict=True)]
    )


@dataclass(frozen=True)
class PlaySegments:
    """Unlabelled segments of one task for offline RL (a later relabelling gives the reward).

    Args:
        obs: (N, T, 39) float32 observations before each action (goal slots zeroed).
        actions: (N, T, 4) float32 actions.
        next_obs: (N, T, 39) float32 observations after each action.
        rewards: (N, T) float64 environment (v2) rewards, for reference.
        policy: (N,) behaviour category of the source episode.
    """

    obs: np.ndarray
    actions: np.ndarray
    next_obs: np.ndarray
    rewards: np.ndarray
    policy: np.ndarray

    def __len__(self) -> int:
        return len(self.obs)


def play_segments(
    episodes: Sequence[Episode],
    n_segments: int,
    rng: np.random.Generator,
    length: int = SEGMENT_LENGTH,
) -> PlaySegments:
    """Draw ``n_segments`` windows uniformly, each with the observation that follows it."""
    windows = segment_windows(episodes, length, extra=1)
    picks = windows[rng.integers(len(windows), size=n_segments)]
    ep_idx, starts = picks[:, 0], picks[:, 1]
    return PlaySegments(
        obs=_gather(episodes, ep_idx, starts, length, "obs"),
        actions=_gather(episodes, ep_idx, starts, length, "actions"),
        next_obs=_gather(episodes, ep_idx, starts + 1, length, "obs"),
        rewards=_gather(episodes, ep_idx, starts, length, "rewards"),
        policy=np.asarray([episodes[e].policy for e in ep_idx], dtype=str),
    )
