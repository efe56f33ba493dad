"""The suites' data for the label-efficiency experiment: what is uploaded, who labels it, and
what the models are measured on.

Each suite is a few single-task projects (a project has one task text):

- ``metaworld``: push and push-wall. The trajectories of the Meta-World suite builder
  (:func:`recouple_core.simulators.metaworld.build_metaworld_suite`, seeded, cached) are
  uploaded; the annotator is the suite's (argmax of the segment return, reason from
  softmax(Δ) over the features) with B-Pref's "mistake" teacher on top: each label is flipped
  with probability :data:`MISTAKE_RATE`. Measured on the suite's validation pairs of the task,
  drawn from separately collected trajectories, labelled without mistakes.
- ``maniskill``: the 2-task set, pick and place, state observations. The scripted oracles'
  larger-cube and smaller-cube episodes of the task are uploaded; the annotator is the suite's
  (ground-truth return 1 per step on a larger-cube episode, 0 on a smaller-cube one; "the cube is
  larger"; equal on a tie, as two larger-cube segments are). Measured on the suite's
  colour-swapped (OOD) validation pairs of the task.

The validation trajectories are never uploaded, so no sampler can select them, and nothing is
tuned on them: every setting is fixed by the profile before a run.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments.simulation.judging import segment_truth
from recouple_core.dataset import PreferenceData
from recouple_core.synthetic.annotator import SegmentTruth, SimulatedAnnotator

MISTAKE_RATE = 0.1  # B-Pref's "mistake" teacher (Lee et al., 2021): ε = 0.1
SUITES = ("metaworld", "maniskill")
SUITE_TASKS = {"metaworld": ("push", "push-wall"), "maniskill": ("pick", "place")}
SPLIT = {"metaworld": "val", "maniskill": "ood"}


@dataclass(frozen=True)
class Trajectory:
    """One uploadable trajectory and its ground truth (read by the simulated annotator).

    Args:
        obs: (T, O) float32 observations.
        actions: (T, A) float32 actions.
        rewards: (T,) per-step ground-truth rewards.
        features: Feature code -> (T,) per-step parts of ``rewards`` (for reasons).
        source: A provenance string.
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    features: dict[str, np.ndarray]
    source: str

    def truth(self, start: int, steps: int) -> SegmentTruth:
        """The ground truth of steps ``[start, start + steps)``."""
        return segment_truth(self, start, steps)


@dataclass(frozen=True)
class TaskData:
    """One project's worth: the task, its uploads, its annotator and its validation pairs.

    Args:
        suite: ``metaworld`` or ``maniskill``.
        task: The task's short name.
        task_text: The project's task text.
        segment_length: The suite's segment length T.
        trajectories: What is uploaded.
        annotator: Makes the suite's simulated annotator.
        val: The pairs the models are measured on (never uploaded).
        split: Which validation split ``val`` is (``val``, ``ood``).
    """

    suite: str
    task: str
    task_text: str
    segment_length: int
    trajectories: list[Trajectory]
    annotator: Callable[[], SimulatedAnnotator]
    val: PreferenceData
    split: str

    @property
    def obs_dim(self) -> int:
        """Observation width."""
        return int(self.trajectories[0].obs.shape[1])

    @property
    def action_dim(self) -> int:
        """Action width."""
        return int(self.trajectories[0].actions.shape[1])


@dataclass(frozen=True)
class DataSize:
    """How much data a profile collects per task.

    Args:
        metaworld_train: Meta-World training trajectories (expert, random, other-init,
            sibling, max steps).
        metaworld_val: Meta-World validation trajectories (same fields).
        metaworld_val_pairs: Meta-World validation pairs per task.
        maniskill_train: ManiSkill training episodes per task and cube.
        maniskill_val: ManiSkill validation episodes per task, cube and split.
        maniskill_val_pairs: ManiSkill validation pairs per task and split.
    """

    metaworld_train: tuple[int, int, int, int, int]
    metaworld_val: tuple[int, int, int, int, int]
    metaworld_val_pairs: int
    maniskill_train: int
    maniskill_val: int
    maniskill_val_pairs: int


def load_task_data(
    suite: str, task: str, size: DataSize, cache_dir: Path, seed: int = 0, workers: int = 2
) -> TaskData:
    """Build (or reuse from ``cache_dir``) one task's data at data seed ``seed``.

    Raises:
        ValueError: On an unknown suite or a task that is not the suite's.
    """
    if suite not in SUITES or task not in SUITE_TASKS[suite]:
        raise ValueError(f"unknown suite/task {suite!r}/{task!r}: {SUITE_TASKS}")
    if suite == "metaworld":
        return _metaworld(task, size, cache_dir / "metaworld", seed, workers)
    return _maniskill(task, size, cache_dir / "maniskill", seed, workers)


def _metaworld(task: str, size: DataSize, cache_dir: Path, seed: int, workers: int) -> TaskData:
    from recouple_core.simulators.metaworld import (
        TrajectoryCounts,
        build_metaworld_suite,
        task_spec,
    )
    from recouple_core.simulators.metaworld.pairs import SEGMENT_LENGTH
    from recouple_core.simulators.metaworld.store import load_episodes
    from recouple_core.synthetic.annotator import FeatureRationale

    built = build_metaworld_suite(
        cache_dir,
        profile="quick",
        seed=seed,
        progress=False,
        workers=workers,
        train_counts=TrajectoryCounts(*size.metaworld_train),
        val_counts=TrajectoryCounts(*size.metaworld_val),
        train_pairs=1,
        val_pairs=size.metaworld_val_pairs,
        play_per_task=1,
    )
    episodes = load_episodes(built.cache_path / f"{task}-train.npz", task)
    spec = task_spec(task)
    trajectories = [
        Trajectory(
            ep.obs.astype(np.float32),
            ep.actions.astype(np.float32),
            np.asarray(ep.rewards),
            {c: np.asarray(v) for c, v in ep.features.items()},
            f"metaworld:{ep.task}:{ep.policy}:{ep.noise}:{ep.seed}",
        )
        for ep in episodes
    ]

    def annotator() -> SimulatedAnnotator:
        rationale = FeatureRationale(spec.rationale_texts, temperature=1.0)
        return SimulatedAnnotator(rationale=rationale, mistake_rate=MISTAKE_RATE)

    return TaskData(
        "metaworld",
        task,
        spec.text,
        SEGMENT_LENGTH,
        trajectories,
        annotator,
        built.val[task],
        SPLIT["metaworld"],
    )


def _maniskill(task: str, size: DataSize, cache_dir: Path, seed: int, workers: int) -> TaskData:
    from recouple_core.simulators.maniskill.collection import (
        Counts,
        collection_config,
        load_or_collect,
    )
    from recouple_core.simulators.maniskill.suite import (
        STATE_SEGMENT_LENGTH,
        build_maniskill_suite,
        default_annotator,
    )
    from recouple_core.simulators.maniskill.texts import TASK_TEXTS

    tasks = SUITE_TASKS["maniskill"]  # collected together: one cache for both projects
    counts = Counts(train=size.maniskill_train, val=size.maniskill_val)
    config = collection_config(tasks, counts, obs_mode="state", seed=seed, shuffle="episode")
    data, _, _ = load_or_collect(cache_dir, config, counts, progress=True, workers=workers)
    built = build_maniskill_suite(
        cache_dir,
        tasks=tasks,
        seed=seed,
        progress=False,
        workers=workers,
        train_episodes=size.maniskill_train,
        val_episodes=size.maniskill_val,
        train_pairs=1,
        val_pairs=size.maniskill_val_pairs,
    )
    trajectories = []
    for target, reward in (("larger", 1.0), ("smaller", 0.0)):
        arrays = data[f"{task}-train-{target}"]
        for e, actions in enumerate(arrays["actions"]):
            steps = len(actions)
            trajectories.append(
                Trajectory(
                    arrays["obs"][e, :steps].astype(np.float32),
                    actions.astype(np.float32),
                    np.full(steps, reward),
                    {},
                    f"maniskill:{task}:{target}:{e}",
                )
            )
    return TaskData(
        "maniskill",
        task,
        TASK_TEXTS[task],
        STATE_SEGMENT_LENGTH,
        trajectories,
        default_annotator,
        built.val_ood[task],
        SPLIT["maniskill"],
    )


def summary(data: TaskData) -> dict[str, Any]:
    """Counts for the report."""
    counted = int((data.val.label != 0.5).sum())
    return {
        "trajectories": len(data.trajectories),
        "steps": int(sum(len(t.rewards) for t in data.trajectories)),
        "val_pairs": data.val.n_pairs,
        "val_counted": counted,
    }
