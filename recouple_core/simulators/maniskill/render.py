"""Re-rendering stored ManiSkill simulator states as camera frames.

A state row is ManiSkill's flat ``env.get_state()``: for every non-static actor (table, both
cubes, the goal marker or bin) its pose and velocities (13 floats), then the Panda's root pose,
root velocities, qpos and qvel (31); 83 floats in the two-cube scenes.
:func:`recouple_core.simulators.maniskill.rollout` records them with ``record_states=True``.
Cube sizes and colours are not in the state: they follow from the environment id (the
``-OOD`` variants swap the colours), so rebuilding the environment by id restores them.

Importing this module needs numpy and torch only; ManiSkill is imported by :func:`render_states`.
"""

from __future__ import annotations

import functools
import threading
from typing import Any

import numpy as np

from recouple_core.simulators.maniskill.suite import TASKS

ENV_IDS: tuple[str, ...] = tuple(
    f"MS-{task.capitalize()}-{target}{ood}-v1"
    for task in TASKS
    for target in ("Larger", "Smaller")
    for ood in ("", "-OOD")
)
"""Every registered two-cube environment id (``MS-<Task>-<Target>[-OOD]-v1``)."""
_LOCK = threading.Lock()  # the cached environments are shared by the render threads


def render_states(env_id: str, states: np.ndarray, *, size: int = 128) -> np.ndarray:
    """Re-render stored simulator states with the environment's ``base_camera``.

    Each row is set with ``env.set_state`` and the camera captured as in an ``rgb``
    observation (hidden objects such as the pick goal sphere stay hidden). The environment is
    built on the first call for an id and size and reused after (one call at a time): the
    first call of a process also compiles the shaders (about 10 s), later frames cost about
    0.1 s each.

    Args:
        env_id: The environment the states come from, e.g. ``"MS-Pick-Larger-v1"``.
        states: (T, k) rows of :attr:`Episode.states` (k = 83 for the two-cube scenes).
        size: Frame height and width in pixels.

    Returns:
        (T, size, size, 3) uint8 frames.

    Raises:
        ValueError: If ``env_id`` is not a two-cube environment or ``states`` is not (T, k)
            with the environment's k.
    """
    import torch

    if env_id not in ENV_IDS:
        raise ValueError(f"unknown ManiSkill environment {env_id!r} (known: {', '.join(ENV_IDS)})")
    states = np.asarray(states, dtype=np.float32)
    with _LOCK:
        unwrapped = _camera_env(env_id, size).unwrapped
        width = int(unwrapped.get_state().shape[1])
        if states.ndim != 2 or states.shape[1] != width:
            raise ValueError(f"states must have shape (T, {width}), got {states.shape}")
        frames = np.empty((len(states), size, size, 3), dtype=np.uint8)
        for t, state in enumerate(states):
            unwrapped.set_state(torch.from_numpy(state[None]))
            rgb = unwrapped.get_obs()["sensor_data"]["base_camera"]["rgb"]
            frames[t] = rgb[0].cpu().numpy()
    return frames


@functools.lru_cache(maxsize=4)
def _camera_env(env_id: str, size: int) -> Any:
    """A reset CPU-simulated environment whose camera renders ``size``×``size`` frames.

    Kept for later calls: building one takes about 0.3 s, and once no SAPIEN renderer is left
    alive the next one compiles its shaders again (about 10 s).
    """
    import gymnasium as gym

    import recouple_core.simulators.maniskill.envs  # noqa: F401  (registers the environments)

    env = gym.make(
        env_id,
        obs_mode="rgb",
        sim_backend="physx_cpu",
        num_envs=1,
        sensor_configs={"width": size, "height": size},
    )
    env.reset(seed=0)
    return env
