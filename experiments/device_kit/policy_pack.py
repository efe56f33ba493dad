"""``policy-pack``: the ManiSkill policy table's play data and relabelled rewards, as a kit.

The kit (``policy-kit.json`` beside ``play/`` and ``rewards/``) holds what the device needs to
train the table's policies without a simulator or a language model:

- ``play/TASK.npz``, once per policy task: the play episodes' states (N, T + 1, O), so that
  ``obs`` and ``next_obs`` are their first and last T (the play data are whole episodes),
  actions (N, T, A) and environment rewards (N, T), float32 as the table trains on them;
- ``rewards/TASK-iql-METHOD-seedS.npz``: the min-max normalised reward vector (M,) the
  table's relabelling gives the task's play data with ``METHOD``'s reward model of seed S
  (:func:`~experiments.paper.policy_table.relabelled_plays`), and ``rewards/TASK-iql-env.npz``
  the environment reward min-max normalised (the table's ``iql-env``);
- ``policy-kit.json``: the profile, the policies' budget, the play data's description, and
  one entry per (task, method, seed) job with its reward file, OOD reward accuracy and the
  reward's diagnostics (:func:`~experiments.paper.policy_table.reward_diagnostics`), which the
  table's report gives.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from experiments.device_kit.pack import _versions
from experiments.paper.policy import PolicyBudget
from experiments.paper.policy_table import (
    BASELINES,
    METHODS,
    _play_meta,
    policy_setting,
    relabelled_plays,
    reward_diagnostics,
)
from experiments.paper.tables import BUDGETS, MULTI_TASK_METHODS, TableContext
from recouple_core.encoders.language import LanguageEncoder
from recouple_core.files import save_npz
from recouple_core.offline.transitions import TransitionData

POLICY_KIT_FILE = "policy-kit.json"
POLICY_FORMAT = 1
TABLE = "policy-maniskill"


def episode_states(data: TransitionData) -> np.ndarray:
    """(N, T + 1, O) states of play data made of N whole episodes of T steps each.

    Args:
        data: Transitions whose ``next_obs`` is the next row's ``obs`` within an episode.

    Raises:
        ValueError: Episodes of different lengths, or a ``next_obs`` that is not the next
            ``obs`` (the compact form would not give the data back).
    """
    lengths = {stop - start for start, stop in data.episode_bounds()}
    if len(lengths) != 1:
        raise ValueError(f"play data: episodes of lengths {sorted(lengths)}, expected one")
    (steps,) = lengths
    obs = data.obs.reshape(-1, steps, data.obs_dim)
    next_obs = data.next_obs.reshape(-1, steps, data.obs_dim)
    if not np.array_equal(obs[:, 1:], next_obs[:, :-1]):
        raise ValueError("play data: a next_obs is not the next step's obs")
    return np.concatenate([obs, next_obs[:, -1:]], axis=1)


def save_play(path: Path, data: TransitionData) -> None:
    """Write ``data`` (environment rewards, whole episodes) in the kit's compact form.

    Args:
        path: The ``.npz`` file.
        data: A policy task's play data.
    """
    states = episode_states(data)
    n, steps = states.shape[0], states.shape[1] - 1
    save_npz(
        path,
        states=states,
        actions=data.actions.reshape(n, steps, data.act_dim),
        env_rewards=data.env_rewards.reshape(n, steps),
        task_text=np.asarray(data.task_text),
        meta=np.asarray(json.dumps(dict(data.meta), default=str)),
    )


def load_play(path: Path) -> TransitionData:
    """The play data :func:`save_play` wrote, rewards the environment's (not normalised).

    Args:
        path: The ``.npz`` file.
    """
    with np.load(path, allow_pickle=False) as archive:
        states = archive["states"]
        return TransitionData.from_segments(
            states[:, :-1],
            archive["actions"],
            states[:, 1:],
            archive["env_rewards"],
            task_text=str(archive["task_text"]),
            meta=json.loads(str(archive["meta"])),
        )


def load_rewards(path: Path) -> tuple[np.ndarray, dict[str, Any]]:
    """A reward file's (M,) float32 rewards and the metadata the policy's data records.

    Args:
        path: A ``rewards/*.npz`` file of a kit.
    """
    with np.load(path, allow_pickle=False) as archive:
        return archive["rewards"], json.loads(str(archive["meta"]))


def _reward_entry(
    out_dir: Path, task: str, method: str, data: TransitionData, meta: Mapping[str, Any]
) -> dict[str, Any]:
    """Write one reward vector; its kit-relative file and the reward's diagnostics."""
    name = f"rewards/{task}-{method}.npz"
    save_npz(out_dir / name, rewards=data.rewards, meta=np.asarray(json.dumps(dict(meta))))
    return {"rewards": name, "diagnostics": reward_diagnostics(data)}


def pack_policy_kit(
    out_dir: Path,
    encoder: LanguageEncoder,
    *,
    profile: str = "paper",
    seeds: Sequence[int] = (0, 1, 2),
    cache_dir: Path = Path(".recouple/benchmarks"),
    tasks: Sequence[str] | None = None,
    device: str = "cpu",
    workers: int = 2,
    progress: bool = True,
) -> dict[str, Any]:
    """Build the ``policy-maniskill`` table's data and rewards at ``profile``, and pack them.

    The play data and reward models are the table's (:func:`policy_setting`,
    :func:`relabelled_plays`: the same suite, profile, data seed and seeds), so a job's policy
    is the one ``recouple bench paper --table policy-maniskill`` trains for it.

    Args:
        out_dir: The kit directory (created).
        encoder: The reward models' language encoder (the table's: MiniLM).
        profile: The table's profile (a key of ``BUDGETS``).
        seeds: Reward-model and policy seeds.
        cache_dir: Where the simulators' trajectories and play data are cached.
        tasks: The policy tasks (default both, ``pick`` and ``pull``).
        device: Torch device of the reward models.
        workers: Processes collecting play data that is not cached.
        progress: Show the data builders' progress bars.

    Returns:
        ``policy-kit.json``'s content (``bytes``: the size of its arrays).
    """
    ctx = TableContext(cache_dir, profile, BUDGETS[profile], progress, device)
    setting = policy_setting(TABLE, ctx, observation="state", workers=workers, tasks=tasks)
    play = {}
    jobs: list[dict[str, Any]] = []
    for task, data in setting.plays.items():
        play[task] = {"file": f"play/{task}.npz", "transitions": data.n_transitions}
        save_play(out_dir / play[task]["file"], data)
        env = _reward_entry(out_dir, task, "iql-env", data, {"reward": data.meta["reward"]})
        for seed in seeds:
            jobs.append({"task": task, "method": "bc", "seed": seed, "rewards": None})
            jobs.append({"task": task, "method": "iql-env", "seed": seed, **env})
    for seed in seeds:
        for method in MULTI_TASK_METHODS:
            plays, accuracies = relabelled_plays(setting, method, seed, encoder, device)
            for task, data in plays.items():
                meta = {"relabelled": data.meta["relabelled"]}
                entry = _reward_entry(out_dir, task, f"iql-{method}-seed{seed}", data, meta)
                jobs.append(
                    {
                        "task": task,
                        "method": f"iql-{method}",
                        "seed": seed,
                        "ood_accuracy": accuracies[task],
                        **entry,
                    }
                )
    order = {m: i for i, m in enumerate(METHODS)}
    jobs.sort(key=lambda j: (j["seed"], setting.tasks.index(j["task"]), order[j["method"]]))
    kit = {
        "format": POLICY_FORMAT,
        "table": TABLE,
        "profile": profile,
        "budget": setting.budget.description,
        "policy_budget": {**asdict(setting.budget), "hidden": list(setting.budget.hidden)},
        "reward_budget": BUDGETS[profile].description,
        "encoder": encoder.spec,
        "seeds": list(seeds),
        "baselines": list(BASELINES),
        "data_seed": 0,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "versions": _versions(),
        "play": play,
        "play_meta": _play_meta(setting),
        "jobs": jobs,
    }
    kit["bytes"] = sum(p.stat().st_size for p in out_dir.rglob("*.npz"))
    (out_dir / POLICY_KIT_FILE).write_text(json.dumps(kit, indent=1))
    return kit


def policy_budget(kit: Mapping[str, Any]) -> PolicyBudget:
    """The kit's policy budget.

    Args:
        kit: ``policy-kit.json``'s content.
    """
    fields = dict(kit["policy_budget"])
    return PolicyBudget(**{**fields, "hidden": tuple(fields["hidden"])})


def load_policy_kit(kit_dir: Path) -> dict[str, Any]:
    """``policy-kit.json`` of a kit directory, checked for its format and files.

    Args:
        kit_dir: A directory written by :func:`pack_policy_kit`.

    Returns:
        ``policy-kit.json``'s content.

    Raises:
        ValueError: No ``policy-kit.json``, another format, or a file it names is missing.
    """
    path = kit_dir / POLICY_KIT_FILE
    if not path.is_file():
        raise ValueError(
            f"{kit_dir}: not a policy kit (no {POLICY_KIT_FILE}); make one with `policy-pack`"
        )
    kit: dict[str, Any] = json.loads(path.read_text())
    if kit.get("format") != POLICY_FORMAT:
        raise ValueError(f"{path}: policy kit format {kit.get('format')!r}, expected 1")
    files = {p["file"] for p in kit["play"].values()} | {
        j["rewards"] for j in kit["jobs"] if j["rewards"]
    }
    missing = sorted(f for f in files if not (kit_dir / f).is_file())
    if missing:
        raise ValueError(f"{kit_dir}: kit file {missing[0]} is missing")
    return kit
