"""Relabelling play data with a reward model (docs/method.md §7).

Each transition's reward becomes the model's total per-step reward r = e(s, a)·θ for the
dataset's task text θ = LM(text), then min-max normalised to [0, 1] over the dataset. The
per-step encoder reads one (s, a) at a time, so transitions are scored in flat chunks
regardless of how they were grouped into segments.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from recouple_core.checkpoint import load_checkpoint
from recouple_core.encoders.language import load_language_encoder
from recouple_core.inference import RewardScorer
from recouple_core.offline.transitions import TransitionData

TASKS_INDEX = "tasks.json"  # a single-task (BT) run's index: task text -> sub-directory
CHUNK = 8192  # transitions scored per forward pass


def minmax_normalise(rewards: np.ndarray) -> np.ndarray:
    """(r − min) / (max − min) over the whole array, float32; all zeros if r is constant.

    >>> minmax_normalise(np.array([2.0, 4.0, 3.0])).tolist()
    [0.0, 1.0, 0.5]
    """
    low, high = float(rewards.min()), float(rewards.max())
    if high == low:
        return np.zeros_like(rewards, dtype=np.float32)
    return ((rewards - low) / (high - low)).astype(np.float32)


def model_rewards(scorer: RewardScorer, data: TransitionData, task_text: str) -> np.ndarray:
    """The model's per-step total reward of every transition.

    Args:
        scorer: A scorer of a state-based model.
        data: M transitions.
        task_text: The task text the model is conditioned on.

    Returns:
        (M,) float32 rewards e(s_t, a_t)·θ, not normalised.
    """
    out = []
    for start in range(0, data.n_transitions, CHUNK):
        rows = slice(start, start + CHUNK)
        scores = scorer.score(data.obs[rows, None], data.actions[rows, None], task_text)
        out.append(scores.step_rewards[:, 0])
    return np.concatenate(out).astype(np.float32)


def relabel(
    scorer: RewardScorer, data: TransitionData, *, task_text: str = "", source: str = ""
) -> TransitionData:
    """``data`` with its rewards replaced by the model's, min-max normalised to [0, 1].

    Args:
        scorer: The reward model's scorer.
        data: Transitions (``env_rewards`` are kept).
        task_text: Task text for the model; defaults to ``data.task_text``.
        source: Where the model came from (recorded in the metadata).

    Raises:
        ValueError: If no task text is given or stored.
    """
    text = task_text or data.task_text
    if not text:
        raise ValueError("relabel: the data has no task text; pass task_text")
    raw = model_rewards(scorer, data, text)
    info = {
        "source": source,
        "task_text": text,
        "raw_min": float(raw.min()),
        "raw_max": float(raw.max()),
        "normalisation": "min-max to [0, 1] over the dataset",
    }
    return data.with_rewards(minmax_normalise(raw), relabelled=info)


def load_scorer(
    path: str | Path, task_text: str, *, cache_dir: str | Path | None = None
) -> RewardScorer:
    """The scorer of the checkpoint at ``path`` (for a per-task BT run, the task's model).

    Raises:
        ValueError: If ``path`` is not a checkpoint, or a per-task run has no model of the task.
    """
    path = Path(path)
    index_file = path / TASKS_INDEX
    if index_file.is_file():
        index: dict[str, str] = json.loads(index_file.read_text())
        if task_text not in index:
            raise ValueError(f"task {task_text!r} has no single-task model in {path}")
        path = path / index[task_text]
    checkpoint = load_checkpoint(path)
    encoder = load_language_encoder(checkpoint.encoder_spec, cache_dir=cache_dir)
    return RewardScorer.from_checkpoint(checkpoint, encoder)
