"""The offline RL dataset: flat transitions (s, a, r, s') grouped into episodes, and its file.

Play data comes as segments or episodes; each is an "episode" here, its transitions contiguous
and in time order. The reward column is what the learner sees (environment reward, or a reward
model's after :func:`recouple_core.offline.relabel.relabel`); ``env_rewards`` keeps the
environment's reward for reference. There are no terminal flags: the learners bootstrap every
step (docs/method.md §7), and every episode ends by truncation.

File format (``numpy.savez_compressed``, loaded with ``allow_pickle=False``):

============  ===================  =============================================
key           dtype / shape        meaning
============  ===================  =============================================
obs           float32 (M, O)       state before the action
actions       float32 (M, A)       action
rewards       float32 (M,)         reward the learner uses
next_obs      float32 (M, O)       state after the action
episode       int64 (M,)           episode id; an episode's rows are contiguous
env_rewards   float32 (M,)         environment reward (optional)
task_text     str ()               the task's instruction ("" when unknown)
meta          str ()               JSON object: provenance, relabelling
============  ===================  =============================================
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from recouple_core.files import save_npz

FORMAT_VERSION = 1
KIND = "recouple-transitions"


@dataclass(frozen=True)
class TransitionData:
    """M transitions of one task, validated on construction.

    Args:
        obs: (M, O) float32 states before each action.
        actions: (M, A) float32 actions.
        rewards: (M,) float32 rewards the learner uses.
        next_obs: (M, O) float32 states after each action.
        episode: (M,) int64 episode ids; each episode's rows are contiguous.
        env_rewards: (M,) float32 environment rewards, or an empty array when unknown.
        task_text: The task's instruction (what a language-conditioned reward model reads).
        meta: JSON-serialisable provenance.

    Raises:
        ValueError: On mismatched lengths or widths, NaN/Inf, or an episode split in two.
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    episode: np.ndarray
    env_rewards: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    task_text: str = ""
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for key in ("obs", "actions", "rewards", "next_obs", "env_rewards"):
            object.__setattr__(self, key, np.asarray(getattr(self, key), dtype=np.float32))
        object.__setattr__(self, "episode", np.asarray(self.episode, dtype=np.int64))
        _validate(self)

    @property
    def n_transitions(self) -> int:
        """M."""
        return len(self.rewards)

    @property
    def obs_dim(self) -> int:
        """O."""
        return int(self.obs.shape[1])

    @property
    def act_dim(self) -> int:
        """A."""
        return int(self.actions.shape[1])

    def episode_bounds(self) -> list[tuple[int, int]]:
        """(start, stop) row ranges of the episodes, in file order."""
        cuts = np.flatnonzero(np.diff(self.episode)) + 1
        edges = [0, *cuts.tolist(), self.n_transitions]
        return list(itertools.pairwise(edges))

    def with_rewards(self, rewards: np.ndarray, **meta: Any) -> TransitionData:
        """A copy whose reward column is ``rewards`` (M,), with ``meta`` entries added."""
        return replace(self, rewards=rewards, meta={**self.meta, **meta})

    @classmethod
    def from_segments(
        cls,
        obs: np.ndarray,
        actions: np.ndarray,
        next_obs: np.ndarray,
        env_rewards: np.ndarray,
        task_text: str,
        meta: Mapping[str, Any] | None = None,
    ) -> TransitionData:
        """Flatten N segments of T steps (each becomes an episode); rewards = ``env_rewards``.

        Args:
            obs: (N, T, O) states before each action.
            actions: (N, T, A) actions.
            next_obs: (N, T, O) states after each action.
            env_rewards: (N, T) environment rewards.
            task_text: The task's instruction.
            meta: Provenance.
        """
        n, steps = env_rewards.shape
        flat_rewards = env_rewards.reshape(n * steps)
        return cls(
            obs=obs.reshape(n * steps, -1),
            actions=actions.reshape(n * steps, -1),
            rewards=flat_rewards,
            next_obs=next_obs.reshape(n * steps, -1),
            episode=np.repeat(np.arange(n), steps),
            env_rewards=flat_rewards,
            task_text=task_text,
            meta=dict(meta or {}),
        )

    def save(self, path: str | Path) -> Path:
        """Write the dataset as a compressed ``.npz`` file, whole (:mod:`recouple_core.files`),
        and return its path."""
        meta = {"kind": KIND, "format_version": FORMAT_VERSION, **dict(self.meta)}
        return save_npz(
            path,
            obs=self.obs,
            actions=self.actions,
            rewards=self.rewards,
            next_obs=self.next_obs,
            episode=self.episode,
            env_rewards=self.env_rewards,
            task_text=np.asarray(self.task_text),
            meta=np.asarray(json.dumps(meta, default=str)),
        )


def load_transitions(path: str | Path) -> TransitionData:
    """Read and validate a file written by :meth:`TransitionData.save`.

    Raises:
        ValueError: If the file is missing, unreadable, lacks a key or holds bad arrays.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {k: archive[k] for k in archive.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable .npz archive ({exc})") from exc
    missing = sorted({"obs", "actions", "rewards", "next_obs", "episode"} - set(arrays))
    if missing:
        raise ValueError(f"{path}: not a transition file (missing {', '.join(missing)})")
    meta = json.loads(str(arrays["meta"])) if "meta" in arrays else {}
    meta.pop("kind", None)
    meta.pop("format_version", None)
    try:
        return TransitionData(
            obs=arrays["obs"],
            actions=arrays["actions"],
            rewards=arrays["rewards"],
            next_obs=arrays["next_obs"],
            episode=arrays["episode"],
            env_rewards=arrays.get("env_rewards", np.zeros(0, np.float32)),
            task_text=str(arrays.get("task_text", "")),
            meta=meta,
        )
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def _validate(d: TransitionData) -> None:
    m = d.n_transitions
    if d.rewards.ndim != 1 or m == 0:
        raise ValueError(f"rewards: expected a non-empty (M,) array, got {d.rewards.shape}")
    if d.obs.ndim != 2 or d.actions.ndim != 2:
        raise ValueError(
            f"obs, actions: expected (M, O), (M, A), got {d.obs.shape}, {d.actions.shape}"
        )
    if d.next_obs.shape != d.obs.shape:
        raise ValueError(f"next_obs: shape {d.next_obs.shape} differs from obs {d.obs.shape}")
    for key in ("obs", "actions", "next_obs", "episode"):
        if len(getattr(d, key)) != m:
            raise ValueError(f"{key}: {len(getattr(d, key))} rows, but rewards has {m}")
    if d.env_rewards.shape not in ((0,), (m,)):
        raise ValueError(f"env_rewards: expected (0,) or ({m},), got {d.env_rewards.shape}")
    for key in ("obs", "actions", "rewards", "next_obs", "env_rewards"):
        if not np.isfinite(getattr(d, key)).all():
            raise ValueError(f"{key}: contains NaN or Inf")
    if d.episode.ndim != 1:
        raise ValueError(f"episode: expected (M,), got {d.episode.shape}")
    changes = int(np.count_nonzero(np.diff(d.episode)))
    if changes + 1 != len(np.unique(d.episode)):
        raise ValueError("episode: each episode's transitions must be contiguous rows")
