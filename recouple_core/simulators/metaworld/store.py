"""Episodes on disk: one compressed ``.npz`` per (task, split), plus a JSON manifest.

Arrays (S = total steps, E = episodes): ``obs`` (S, 39) float32, ``actions`` (S, 4) float32,
``rewards`` (S,) float64, ``feature__<code>`` (S,) float64, ``offsets`` (E + 1,) int64 episode
boundaries, and per episode ``policy`` (str), ``noise`` (float64), ``seed`` (int64), ``success``
(bool). Loaded with ``allow_pickle=False``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from recouple_core.files import save_npz
from recouple_core.simulators.metaworld.episode import Episode
from recouple_core.simulators.metaworld.tasks import task_spec

MANIFEST = "manifest.json"


def save_episodes(path: Path, episodes: Sequence[Episode]) -> None:
    """Write ``episodes`` (all of one task) to ``path`` atomically."""
    if not episodes:
        raise ValueError("save_episodes: no episodes")
    offsets = np.cumsum([0, *(len(ep) for ep in episodes)]).astype(np.int64)
    codes = list(episodes[0].features)
    arrays: dict[str, Any] = {
        "obs": np.concatenate([ep.obs for ep in episodes]),
        "actions": np.concatenate([ep.actions for ep in episodes]),
        "rewards": np.concatenate([ep.rewards for ep in episodes]),
        "offsets": offsets,
        "policy": np.asarray([ep.policy for ep in episodes], dtype=str),
        "noise": np.asarray([ep.noise for ep in episodes], dtype=np.float64),
        "seed": np.asarray([ep.seed for ep in episodes], dtype=np.int64),
        "success": np.asarray([ep.success for ep in episodes], dtype=bool),
    }
    for code in codes:
        arrays[f"feature__{code}"] = np.concatenate([ep.features[code] for ep in episodes])
    save_npz(path, **arrays)


def load_episodes(path: Path, task: str) -> list[Episode]:
    """Read the episodes of ``task`` written by :func:`save_episodes`."""
    codes = task_spec(task).feature_codes
    with np.load(path, allow_pickle=False) as archive:
        a = {k: archive[k] for k in archive.files}
    off = a["offsets"]
    episodes = []
    for i in range(len(off) - 1):
        span = slice(int(off[i]), int(off[i + 1]))
        episodes.append(
            Episode(
                task=task,
                policy=str(a["policy"][i]),
                noise=float(a["noise"][i]),
                seed=int(a["seed"][i]),
                obs=a["obs"][span],
                actions=a["actions"][span],
                rewards=a["rewards"][span],
                features={c: a[f"feature__{c}"][span] for c in codes},
                success=bool(a["success"][i]),
            )
        )
    return episodes


def read_manifest(directory: Path) -> dict[str, Any] | None:
    """The manifest of a cache directory, or None if it has none (or an unreadable one)."""
    path = directory / MANIFEST
    if not path.is_file():
        return None
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return manifest if isinstance(manifest, dict) else None


def write_manifest(directory: Path, manifest: Mapping[str, Any]) -> None:
    """Write the manifest last, so that its presence means the collection is complete."""
    directory.mkdir(parents=True, exist_ok=True)
    tmp = directory / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True))
    tmp.replace(directory / MANIFEST)
