"""Oracle trajectory collection for the ManiSkill suite, cached on disk with a manifest.

Trajectories come in groups: a task, a split (``train``, ``val_id``, ``val_ood``; the last in
the colour-swapped variant) and a target (``larger`` / ``smaller``). Each group is one ``.npz``
file of ``n`` episodes (seeds derived from the suite seed, disjoint across groups) under a cache
folder named by the observation mode, the seed and a hash of the counts and package versions;
``manifest.json`` records them with the collection time and the oracles' success rates. A second
collection with the same settings loads the files instead of simulating.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from recouple_core.benchmarks.maniskill.oracles import ScriptedOracle, make_env, rollout

CACHE_FORMAT = 1
ORACLE_VERSION = 2  # bump when oracles.py changes its behaviour: cached trajectories go stale
SPLITS = ("train", "val_id", "val_ood")
TARGETS = ("larger", "smaller")
PACKAGES = ("mani-skill", "sapien", "numpy")
STATE_EPISODE_STEPS = 50
IMAGE_EPISODE_STEPS = 64
CHUNK = 50  # episodes per fresh environment (and per job of a worker)


@dataclass(frozen=True)
class Counts:
    """Oracle episodes per task and target in each split.

    Args:
        train: Training episodes per target (so ``2 * train`` per task).
        val: Episodes per target in each validation split (ID and colour-swapped).
    """

    train: int
    val: int

    def __post_init__(self) -> None:
        if self.train < 1 or self.val < 1:
            raise ValueError(f"episode counts must be >= 1, got {self}")

    def of(self, split: str) -> int:
        """Episodes per target in ``split``."""
        return self.train if split == "train" else self.val


@dataclass(frozen=True)
class Group:
    """One cache file's worth of episodes."""

    task: str
    split: str
    target: str

    @property
    def key(self) -> str:
        """File stem and manifest key, e.g. ``pick-train-larger``."""
        return f"{self.task}-{self.split}-{self.target}"

    def seed(self, seed: int, index: int) -> int:
        """Episode seed: a hash of the suite seed, the group and the index (disjoint groups)."""
        digest = hashlib.sha256(f"{seed}/{self.key}/{index}".encode()).digest()
        return int.from_bytes(digest[:4], "little") >> 1


def package_versions() -> dict[str, str]:
    """Versions of the packages a collection depends on."""
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "absent"
    return versions


def cache_folder(cache_dir: Path, config: Mapping[str, Any]) -> Path:
    """The cache folder for a collection config (mode, seed and a hash of the rest)."""
    digest = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:10]
    return cache_dir / f"maniskill-{config['obs_mode']}-seed{config['seed']}-{digest}"


def collection_config(
    tasks: Sequence[str],
    counts: Counts,
    *,
    obs_mode: str,
    seed: int,
    shuffle: str,
    image_size: int = 128,
) -> dict[str, Any]:
    """What identifies a collection: a changed value means new trajectories.

    ``image_size`` (frame height and width) is part of an image collection's config only, so
    state caches keep their folder names.
    """
    config = {
        "format": CACHE_FORMAT,
        "oracle_version": ORACLE_VERSION,
        "chunk": CHUNK,
        "tasks": sorted(tasks),
        "counts": asdict(counts),
        "obs_mode": obs_mode,
        "seed": seed,
        "shuffle": shuffle,
        "episode_steps": IMAGE_EPISODE_STEPS if obs_mode == "image" else STATE_EPISODE_STEPS,
        "packages": package_versions(),
    }
    if obs_mode == "image":
        config["image_size"] = image_size
    return config


def groups_of(tasks: Iterable[str]) -> list[Group]:
    """Every (task, split, target) group of a collection."""
    return [Group(t, s, g) for t in tasks for s in SPLITS for g in TARGETS]


def collect_episodes(
    group: Group,
    indices: Sequence[int],
    config: Mapping[str, Any],
) -> dict[str, np.ndarray]:
    """Roll the group's oracle out for the given episode indices in one fresh environment.

    Returns:
        Arrays keyed as in the cache file: ``obs`` (n, L + 1, 52), ``actions`` (n, L, 7),
        ``success``, ``other_success``, ``seed`` (n,) and, for images, ``images``
        (n, L + 1, S, S, 3) uint8 (S = ``config["image_size"]``).
    """
    env = make_env(
        group.task,
        group.target,
        swap_colors=group.split == "val_ood",
        obs_mode=config["obs_mode"],
        shuffle=config["shuffle"],
        episode_steps=config["episode_steps"],
        image_size=config.get("image_size", 128),
    )
    oracle = ScriptedOracle(group.task)
    seeds = [group.seed(config["seed"], i) for i in indices]
    try:
        episodes = [rollout(env, oracle, s, config["episode_steps"]) for s in seeds]
    finally:
        env.close()
    arrays = {
        "obs": np.stack([e.obs for e in episodes]),
        "actions": np.stack([e.actions for e in episodes]),
        "success": np.array([e.success for e in episodes]),
        "other_success": np.array([e.other_success for e in episodes]),
        "seed": np.array(seeds, dtype=np.int64),
    }
    if config["obs_mode"] == "image":
        arrays["images"] = np.stack([e.images for e in episodes if e.images is not None])
    return arrays


def load_or_collect(
    cache_dir: Path,
    config: Mapping[str, Any],
    counts: Counts,
    *,
    progress: bool = True,
    workers: int = 2,
    description: str = "",
) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, Any], bool]:
    """Trajectories of every group, from the cache when it matches ``config``.

    Collection runs ``workers`` processes (spawned) over fixed chunks of :data:`CHUNK` episodes;
    the data do not depend on ``workers``.

    Returns:
        (group key -> arrays, the manifest, whether the cache was reused).
    """
    folder = cache_folder(cache_dir, config)
    manifest_path = folder / "manifest.json"
    groups = groups_of(config["tasks"])
    if manifest_path.is_file():
        manifest = json.loads(manifest_path.read_text())
        files = [folder / f"{g.key}.npz" for g in groups]
        if manifest.get("config") == dict(config) and all(f.is_file() for f in files):
            return {g.key: _load(f) for g, f in zip(groups, files, strict=True)}, manifest, True
    folder.mkdir(parents=True, exist_ok=True)
    data, seconds = _collect_all(groups, counts, config, progress=progress, workers=workers)
    for key, arrays in data.items():
        np.savez_compressed(folder / f"{key}.npz", **arrays)  # type: ignore[arg-type]
    manifest = {
        "config": dict(config),
        "profile_description": description,
        "collection_seconds": round(seconds, 1),
        "workers": workers,
        "env_steps": int(sum(a["actions"].shape[0] * a["actions"].shape[1] for a in data.values())),
        "oracle": "scripted end-effector phase machines (oracles.py)",
        "success_rates": {k: float(a["success"].mean()) for k, a in data.items()},
        "other_cube_success_rates": {k: float(a["other_success"].mean()) for k, a in data.items()},
        "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    manifest_path.write_text(json.dumps(manifest, indent=2))
    return data, manifest, False


Job = tuple[Group, tuple[int, ...], Mapping[str, Any]]


def _jobs(groups: Sequence[Group], counts: Counts, config: Mapping[str, Any]) -> list[Job]:
    """Fixed chunks of episodes (each in a fresh environment), whatever the worker count."""
    return [
        (g, tuple(range(i, min(i + CHUNK, counts.of(g.split)))), config)
        for g in groups
        for i in range(0, counts.of(g.split), CHUNK)
    ]


def _run(job: Job) -> tuple[Job, dict[str, np.ndarray]]:
    return job, collect_episodes(*job)


def _init_worker() -> None:
    import torch

    # The simulator's tensors are tiny; one thread each keeps two workers off each other.
    torch.set_num_threads(1)


def _results(jobs: Sequence[Job], workers: int) -> Iterator[tuple[Job, dict[str, np.ndarray]]]:
    if workers <= 1:
        yield from map(_run, jobs)
        return
    # spawn, not fork: a child forked after SAPIEN started in the parent hangs (measured).
    # Scripts calling this need the usual ``if __name__ == "__main__":`` guard.
    with mp.get_context("spawn").Pool(workers, initializer=_init_worker) as pool:
        yield from pool.imap_unordered(_run, jobs)


def _collect_all(
    groups: Sequence[Group],
    counts: Counts,
    config: Mapping[str, Any],
    *,
    progress: bool,
    workers: int,
) -> tuple[dict[str, dict[str, np.ndarray]], float]:
    from tqdm.auto import tqdm

    jobs = _jobs(groups, counts, config)
    parts: dict[tuple[str, int], dict[str, np.ndarray]] = {}
    start = time.perf_counter()
    total = sum(len(job[1]) for job in jobs)
    bar = tqdm(total=total, desc="ManiSkill oracle episodes", unit="ep", disable=not progress)
    with bar:
        for (group, indices, _), arrays in _results(jobs, workers):
            parts[group.key, indices[0]] = arrays
            bar.update(len(indices))
    data = {
        g.key: {
            k: np.concatenate([parts[g.key, i][k] for i in range(0, counts.of(g.split), CHUNK)])
            for k in parts[g.key, 0]
        }
        for g in groups
    }
    return data, time.perf_counter() - start


def _load(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as archive:
        return {k: archive[k] for k in archive.files}
