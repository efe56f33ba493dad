"""The one place that maps a simulator name, ``suite:task``, to its tasks and its renderer.

A project's ``simulator`` (``metaworld:push``, ``maniskill:MS-Pick-Larger-v1``) names the scene
its uploaded states come from. The service checks the name with :func:`check_simulator` when a
project is created and re-renders stored states with :func:`render_states`; both read
:data:`SUITES`, so a suite added here is accepted and rendered alike.

Importing this module needs numpy only: the task tables are read, and the simulators
imported, when a function is called.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np


def _metaworld_tasks() -> Sequence[str]:
    from recouple_core.simulators.metaworld import TASKS

    return tuple(TASKS)


def _metaworld_render(task: str, states: np.ndarray, size: int) -> np.ndarray:
    from recouple_core.simulators.metaworld import render_states as render

    return render(task, states, size=size)


def _maniskill_tasks() -> Sequence[str]:
    from recouple_core.simulators.maniskill.render import ENV_IDS

    return ENV_IDS


def _maniskill_render(env_id: str, states: np.ndarray, size: int) -> np.ndarray:
    from recouple_core.simulators.maniskill import render_states as render

    return render(env_id, states, size=size)


@dataclass(frozen=True)
class Suite:
    """A simulator suite: what its tasks are called and how stored states become frames.

    Attributes:
        unknown: The message for a task name that is not one of ``tasks``, with ``{task}``.
        tasks: The valid task names, e.g. ``("push", "push-wall", ...)``.
        render: ``render(task, states, size)``: (T, k) states to (T, size, size, 3) uint8.
    """

    unknown: str
    tasks: Callable[[], Sequence[str]]
    render: Callable[[str, np.ndarray, int], np.ndarray]


SUITES: dict[str, Suite] = {
    "metaworld": Suite("unknown Meta-World task {task!r}", _metaworld_tasks, _metaworld_render),
    "maniskill": Suite(
        "no renderer for ManiSkill env {task!r}", _maniskill_tasks, _maniskill_render
    ),
}
"""Every suite a project's simulator may name, by its prefix."""


def check_simulator(simulator: str) -> tuple[Suite, str]:
    """The suite and task that ``simulator`` (``suite:task``) names.

    Args:
        simulator: E.g. ``"metaworld:push"`` or ``"maniskill:MS-Pick-Larger-v1"``.

    Returns:
        The :class:`Suite` and the task name.

    Raises:
        ValueError: If the suite has no renderer or the task is not one of the suite's, naming
            the known ones.
    """
    prefix, _, task = simulator.partition(":")
    suite = SUITES.get(prefix)
    if suite is None:
        raise ValueError(f"no renderer for {prefix!r} (known: {', '.join(SUITES)})")
    tasks = suite.tasks()
    if task not in tasks:
        raise ValueError(f"{suite.unknown.format(task=task)} (known: {', '.join(tasks)})")
    return suite, task


def render_states(simulator: str, states: np.ndarray, *, size: int = 128) -> np.ndarray:
    """Re-render stored states of ``simulator`` (``suite:task``) as frames.

    Args:
        simulator: A name :func:`check_simulator` accepts.
        states: (T, k) state rows as the suite's rollouts record them.
        size: Frame height and width in pixels.

    Returns:
        (T, size, size, 3) uint8 frames.

    Raises:
        ValueError: If the simulator is unknown or the states do not fit its scene.
    """
    suite, task = check_simulator(simulator)
    return np.asarray(suite.render(task, states, size), dtype=np.uint8)
