"""A simulator-free confound suite (docs/benchmarks.md §4): size is causal, colour is a confounder.

Each task is a tabletop scene with two objects, a larger and a smaller one, coloured red and blue.
The robot's gripper approaches one of them and moves it towards the task's goal; annotators
prefer segments in which the larger object is manipulated and say "the cube is larger". In the
training and in-distribution splits the larger object always has the task's colour (red in
tasks 0 and 3, blue in tasks 1 and 2, as in the paper's ManiSkill suite); the OOD split swaps the
colours. Colour is a clean, salient signal, while the observed half-size carries perception
noise (a 1 cm difference is subtler than red against blue).

The scene and the goal distribution are the same for every task, and the goal is not observed
(as in the partially observable Meta-World setting): only the instruction tells the tasks apart.
A colour rule, whose sign flips across tasks, can then only be read out through the task
embedding θ, which BT-Multi can do; ReCouPLe's preference rests on the shared rationale
direction ψ, whose readout ψ·θ is positive for every task, so only size serves it. The goal is
hidden because with task-specific, observed goals every method, ReCouPLe included, can learn
colour × task from the state itself.

Per-step observation (26 dims): goal position (3, zeroed), gripper position (3), gripper
closure (1), then for each object in random order: position (3), half-size (1), RGB (3),
in-gripper flag (1), then 3 distractor dims. Actions (4): gripper displacement (3) and closure
command (1).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from recouple_core.dataset import PreferenceData

TASKS = (
    ("pick", "pick up larger cube to target sphere", "red"),
    ("place", "place larger cube in target bin", "blue"),
    ("push", "push larger cube toward target line", "blue"),
    ("pull", "pull larger cube toward green line", "red"),
)
RATIONALE = "the cube is larger"
LARGE, SMALL = 0.025, 0.015
COLOURS = {"red": (1.0, 0.0, 0.0), "blue": (0.0, 0.0, 1.0)}
OBS_DIM, ACT_DIM, EPISODE = 26, 4, 50


@dataclass(frozen=True)
class ConfoundSuite:
    """Training pairs and the two validation splits.

    Attributes:
        train: Training pairs of every task (rationale on every pair).
        val_id: Held-out pairs, colours as in training.
        val_ood: Held-out pairs, colours swapped.
    """

    train: PreferenceData
    val_id: PreferenceData
    val_ood: PreferenceData


def _goal(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) goal positions, drawn from one distribution for every task."""
    return np.concatenate([rng.uniform(-0.25, 0.25, (n, 2)), rng.uniform(0.0, 0.18, (n, 1))], -1)


def _segments(
    task: int,
    large_target: np.ndarray,
    swap_colours: bool,
    steps: int,
    size_noise: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """(n, T, 26) observations and (n, T, 4) actions of segments manipulating one object."""
    n = len(large_target)
    goal = _goal(n, rng)
    pos = np.concatenate([rng.uniform(-0.1, 0.1, (n, 2, 2)), np.zeros((n, 2, 1))], -1)
    sizes = np.where(large_target[:, None], [LARGE, SMALL], [SMALL, LARGE])  # target first
    pos[..., 2] = sizes
    large_colour = TASKS[task][2]
    if swap_colours:
        large_colour = "blue" if large_colour == "red" else "red"
    small_colour = "blue" if large_colour == "red" else "red"
    rgb = np.where(
        (sizes == LARGE)[..., None], COLOURS[large_colour], COLOURS[small_colour]
    )  # (n, 2, 3)
    start = rng.integers(0, EPISODE - steps + 1, n)
    u = (start[:, None] + np.arange(steps)[None]) / (EPISODE - 1)  # (n, T) episode progress
    home = np.tile([0.0, 0.0, 0.3], (n, 1)) + rng.normal(0, 0.02, (n, 3))
    reach = np.clip(u / 0.5, 0, 1)[..., None]
    carry = np.clip((u - 0.5) / 0.5, 0, 1)[..., None]
    target = pos[:, 0][:, None] + (goal[:, None] - pos[:, 0][:, None]) * carry
    grip = home[:, None] + (target - home[:, None]) * reach + rng.normal(0, 0.005, (n, steps, 3))
    held = (u > 0.5).astype(float)
    objs = np.repeat(pos[:, None], steps, 1)  # (n, T, 2, 3)
    objs[:, :, 0] = np.where(held[..., None] > 0, grip, objs[:, :, 0])
    order = rng.permuted(np.tile([0, 1], (n, 1)), axis=1)  # shuffle object slots per episode
    obj_feats = np.concatenate(
        [
            objs,
            np.repeat((sizes + rng.normal(0, size_noise, (n, 2)))[:, None, :, None], steps, 1),
            np.repeat(rgb[:, None], steps, 1),
            np.stack([held, np.zeros_like(held)], -1)[..., None],
        ],
        -1,
    )  # (n, T, 2, 8)
    obj_feats = np.take_along_axis(obj_feats, order[:, None, :, None], axis=2)
    obs = np.concatenate(
        [
            np.zeros((n, steps, 3)),  # goal slots zeroed: the goal is not observed
            grip,
            held[..., None],
            obj_feats.reshape(n, steps, 16),
            rng.normal(0, 1, (n, steps, 3)),
        ],
        -1,
    )
    act = np.concatenate([np.diff(grip, axis=1, prepend=grip[:, :1]) * 20, held[..., None]], -1)
    return obs.astype(np.float32), act.astype(np.float32)


def make_pairs(
    n_per_task: int,
    rng: np.random.Generator,
    *,
    tasks: Sequence[int] = (0, 1, 2, 3),
    swap_colours: bool = False,
    steps: int = 4,
    size_noise: float = 0.01,
) -> PreferenceData:
    """Pairs of a larger-object segment and a smaller-object segment, larger preferred.

    Args:
        n_per_task: Pairs per task.
        rng: Randomness.
        tasks: Indices into :data:`TASKS`.
        swap_colours: The OOD split: the larger object takes the other colour.
        steps: Segment length T.
        size_noise: Standard deviation of the observed half-size (true values 0.025 / 0.015).
    """
    parts: list[tuple[np.ndarray, ...]] = []
    for k, task in enumerate(tasks):
        a_larger = rng.random(n_per_task) < 0.5
        obs_a, act_a = _segments(task, a_larger, swap_colours, steps, size_noise, rng)
        obs_b, act_b = _segments(task, ~a_larger, swap_colours, steps, size_noise, rng)
        task_id = np.full(n_per_task, k)
        parts.append((obs_a, act_a, obs_b, act_b, a_larger.astype(np.float32), task_id))
    cols = [np.concatenate(c) for c in zip(*parts, strict=True)]
    return PreferenceData(
        obs_a=cols[0],
        act_a=cols[1],
        obs_b=cols[2],
        act_b=cols[3],
        label=cols[4],
        task_id=cols[5],
        task_texts=tuple(TASKS[t][1] for t in tasks),
        task_names=tuple(TASKS[t][0] for t in tasks),
        rationale=np.full(len(cols[4]), RATIONALE),
        meta={"suite": "confound", "swap_colours": swap_colours, "size_noise": size_noise},
    )


def make_confound_suite(
    seed: int,
    *,
    n_train: int = 1000,
    n_val: int = 100,
    tasks: Sequence[int] = (0, 1, 2, 3),
    size_noise: float = 0.01,
) -> ConfoundSuite:
    """The training pairs and both validation splits for one seed.

    Args:
        seed: Data seed.
        n_train: Training pairs per task.
        n_val: Validation pairs per task and split.
        tasks: Indices into :data:`TASKS`.
        size_noise: See :func:`make_pairs`.
    """
    rng = np.random.default_rng(seed)
    return ConfoundSuite(
        train=make_pairs(n_train, rng, tasks=tasks, size_noise=size_noise),
        val_id=make_pairs(n_val, rng, tasks=tasks, size_noise=size_noise),
        val_ood=make_pairs(n_val, rng, tasks=tasks, swap_colours=True, size_noise=size_noise),
    )
