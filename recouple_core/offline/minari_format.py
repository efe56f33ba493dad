"""Export to, and import from, Minari (the Farama Foundation's offline RL dataset format).

Minari keeps each episode's T + 1 observations, T actions, rewards, terminations and
truncations, so an episode exports only when its ``next_obs[t]`` is its ``obs[t + 1]`` (play
segments and whole episodes are). Every episode ends by truncation (there are no terminal
states in our data); ``env_rewards`` travel as ``infos["env_reward"]``, the task text and our
metadata as the dataset's ``recouple`` metadata entry (JSON).

Minari stores datasets under its own root, ``MINARI_DATASETS_PATH`` (default
``~/.minari/datasets``), which Minari itself reads; ``minari.load_dataset(dataset_id)`` then
loads the export. Needs the ``[offline]`` extra (``minari``, ``h5py``).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from recouple_core.offline.transitions import TransitionData

METADATA_KEY = "recouple"


def _spaces(data: TransitionData) -> tuple[Any, Any]:
    import gymnasium as gym

    obs_space = gym.spaces.Box(-np.inf, np.inf, (data.obs_dim,), np.float32)
    low = np.minimum(data.actions.min(0), -1.0).astype(np.float32)
    high = np.maximum(data.actions.max(0), 1.0).astype(np.float32)
    return obs_space, gym.spaces.Box(low, high, dtype=np.float32)


def _episode_buffers(data: TransitionData) -> list[Any]:
    from minari.data_collector import EpisodeBuffer

    buffers = []
    for k, (start, stop) in enumerate(data.episode_bounds()):
        obs, next_obs = data.obs[start:stop], data.next_obs[start:stop]
        if not np.array_equal(next_obs[:-1], obs[1:]):
            raise ValueError(
                f"episode {data.episode[start]}: next_obs[t] != obs[t + 1], not one trajectory"
            )
        steps = stop - start
        truncations = np.zeros(steps, bool)
        truncations[-1] = True
        infos = {"env_reward": data.env_rewards[start:stop]} if data.env_rewards.size else {}
        buffers.append(
            EpisodeBuffer(
                id=k,
                observations=np.concatenate([obs, next_obs[-1:]]),
                actions=data.actions[start:stop],
                rewards=data.rewards[start:stop],
                terminations=np.zeros(steps, bool),
                truncations=truncations,
                infos=infos,
            )
        )
    return buffers


def export_minari(data: TransitionData, dataset_id: str, *, description: str = "") -> Path:
    """Write ``data`` as the local Minari dataset ``dataset_id`` and return its directory.

    Args:
        data: Transitions; within an episode, ``next_obs[t]`` must equal ``obs[t + 1]``.
        dataset_id: Minari id, ``[namespace/]name-v<N>`` (e.g. ``recouple/pick-place-play-v0``).
        description: Free text for the dataset card.

    Raises:
        ValueError: If an episode is not one trajectory, or ``dataset_id`` exists already.
    """
    import minari

    obs_space, act_space = _spaces(data)
    with warnings.catch_warnings():
        # Minari asks for an environment spec, e-mail and permalink that play data lacks.
        warnings.filterwarnings("ignore", category=UserWarning, module="minari")
        dataset = minari.create_dataset_from_buffers(
            dataset_id,
            _episode_buffers(data),
            observation_space=obs_space,
            action_space=act_space,
            algorithm_name="recouple play data",
            author="ReCouPLe Studio",
            description=description or data.task_text,
        )
    extra = {"task_text": data.task_text, "meta": dict(data.meta)}
    dataset.storage.update_metadata({METADATA_KEY: json.dumps(extra, default=str)})
    return Path(dataset.storage.data_path).parent


def import_minari(dataset_id: str) -> TransitionData:
    """Load the local Minari dataset ``dataset_id`` as :class:`TransitionData`.

    Terminations are dropped (our learners bootstrap every step); ``infos["env_reward"]``,
    where present in every episode, becomes ``env_rewards``.

    Raises:
        ValueError: If the dataset's observations or actions are not flat boxes.
    """
    import minari

    dataset = minari.load_dataset(dataset_id)
    keys = ("obs", "act", "rew", "next", "env", "episode")
    parts: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    for k, episode in enumerate(dataset.iterate_episodes()):
        observations = np.asarray(episode.observations)
        if observations.ndim != 2 or np.asarray(episode.actions).ndim != 2:
            raise ValueError(f"{dataset_id}: only flat (vector) observations and actions load")
        parts["obs"].append(observations[:-1])
        parts["next"].append(observations[1:])
        parts["act"].append(np.asarray(episode.actions))
        parts["rew"].append(np.asarray(episode.rewards))
        parts["env"].append(np.asarray(episode.infos.get("env_reward", np.zeros(0))))
        parts["episode"].append(np.full(len(episode.rewards), k))
    extra = json.loads(dataset.storage.metadata.get(METADATA_KEY, "{}"))
    env = parts["env"] if all(len(e) for e in parts["env"]) else [np.zeros(0)]
    return TransitionData(
        obs=np.concatenate(parts["obs"]),
        actions=np.concatenate(parts["act"]),
        rewards=np.concatenate(parts["rew"]),
        next_obs=np.concatenate(parts["next"]),
        episode=np.concatenate(parts["episode"]),
        env_rewards=np.concatenate(env),
        task_text=str(extra.get("task_text", "")),
        meta={**extra.get("meta", {}), "minari_id": dataset_id},
    )
