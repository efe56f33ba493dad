"""Oracle trajectory collection for the ManiSkill suite, cached on disk with a manifest.

Trajectories come in groups: a task, a split (``train``, ``val_id``, ``val_ood``; the last in
the colour-swapped variant) and a target (``larger`` / ``smaller``). A group's episodes (seeds
derived from the suite seed, the group and the index, so disjoint across groups) are stored in
chunks of :data:`CHUNK`, one ``.npz`` per chunk (``pick-train-larger/00050.npz`` holds episodes
50 on), under a cache folder named by the observation mode, the seed and a hash of what decides
an episode (format, oracle version, shuffle, episode length, image size, package versions).
``manifest.json`` there records each chunk's episode count and collection time. A later
collection loads what the folder holds and simulates only what it lacks: the 4-task suite
reuses the 2-task suite's Pick and Push episodes, and more episodes per group add chunks.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from recouple_core.files import save_npz, save_text
from recouple_core.simulators.maniskill.oracles import ScriptedOracle, make_env, rollout
from recouple_core.simulators.provenance import installed_versions

CACHE_FORMAT = 2  # 2: one file per chunk of a group, shared across tasks and counts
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
    return installed_versions(PACKAGES)


def _shared(config: Mapping[str, Any]) -> dict[str, Any]:
    """The part of a config that decides every episode: all but the tasks and the counts."""
    return {k: v for k, v in config.items() if k not in ("tasks", "counts")}


def cache_folder(cache_dir: Path, config: Mapping[str, Any]) -> Path:
    """The cache folder for a collection config: mode, seed and a hash of what decides the
    episodes. Tasks and counts are left out, so every task and count shares one folder."""
    digest = hashlib.sha256(json.dumps(_shared(config), sort_keys=True).encode()).hexdigest()[:10]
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
    """Trajectories of every group, from the cache where it holds them.

    The cache keeps each group's episodes in chunks of :data:`CHUNK` (one file per chunk, named
    by its first episode index). A chunk is simulated in one fresh environment and an episode's
    seed depends only on its group and index, so a chunk of ``k`` episodes is the prefix of the
    same chunk with more: a request for fewer episodes slices what is there, and one for more
    (or for other tasks) simulates only the missing chunks. Collection runs ``workers`` processes
    (spawned) over those chunks; the data do not depend on ``workers``.

    Returns:
        (group key -> arrays, the manifest of this request, whether nothing had to be simulated).
        The manifest's ``collection_seconds`` is the wall time this call spent simulating (0 when
        the cache held everything), ``simulation_seconds`` the summed worker time once spent on
        the chunks it uses.
    """
    folder = cache_folder(cache_dir, config)
    groups = groups_of(config["tasks"])
    book = _read_book(folder, config)
    chunks, missing = {}, []
    for job in _jobs(groups, counts, config):
        group, indices, _ = job
        name = _chunk_name(group, indices[0])
        path = folder / f"{name}.npz"
        if book["chunks"].get(name, {}).get("episodes", 0) >= len(indices) and path.is_file():
            chunks[name] = {k: v[: len(indices)] for k, v in _load(path).items()}
        else:
            missing.append(job)
    start = time.perf_counter()
    for (group, indices, _), arrays, seconds in _collect_chunks(missing, progress, workers):
        name = _chunk_name(group, indices[0])
        (folder / group.key).mkdir(parents=True, exist_ok=True)
        _save(folder / f"{name}.npz", arrays)  # each chunk as it comes: a killed run keeps it
        book["chunks"][name] = {"episodes": len(indices), "seconds": round(seconds, 2)}
        _write_json(folder / "manifest.json", book)
        chunks[name] = arrays
    wall = time.perf_counter() - start if missing else 0.0
    data = {
        g.key: {
            k: np.concatenate([chunks[_chunk_name(g, i)][k] for i in _starts(counts, g)])
            for k in chunks[_chunk_name(g, 0)]
        }
        for g in groups
    }
    used = [_chunk_name(g, i) for g in groups for i in _starts(counts, g)]
    manifest = {
        "config": dict(config),
        "profile_description": description,
        "collection_seconds": round(wall, 1),
        "simulation_seconds": round(sum(book["chunks"][n]["seconds"] for n in used), 1),
        "workers": workers,
        "env_steps": int(sum(a["actions"].shape[0] * a["actions"].shape[1] for a in data.values())),
        "oracle": "scripted end-effector phase machines (oracles.py)",
        "success_rates": {k: float(a["success"].mean()) for k, a in data.items()},
        "other_cube_success_rates": {k: float(a["other_success"].mean()) for k, a in data.items()},
    }
    return data, manifest, not missing


Book = dict[str, Any]


def _read_book(folder: Path, config: Mapping[str, Any]) -> Book:
    """The folder's record of its chunks (``manifest.json``), empty for a new folder."""
    path = folder / "manifest.json"
    shared = _shared(config)
    if path.is_file():
        book = json.loads(path.read_text())
        if book.get("config") == shared:
            return dict(book)
    return {"config": shared, "chunks": {}}


def _chunk_name(group: Group, start: int) -> str:
    return f"{group.key}/{start:05d}"


def _starts(counts: Counts, group: Group) -> range:
    return range(0, counts.of(group.split), CHUNK)


def _save(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """Write an ``.npz`` whole or not at all (a killed run leaves no truncated chunk, and two
    runs building the same chunk do not mix their writes)."""
    save_npz(path, **arrays)


def _write_json(path: Path, value: Any) -> None:
    save_text(path, json.dumps(value, indent=2))


Job = tuple[Group, tuple[int, ...], Mapping[str, Any]]


def _jobs(groups: Sequence[Group], counts: Counts, config: Mapping[str, Any]) -> list[Job]:
    """Fixed chunks of episodes (each in a fresh environment), whatever the worker count."""
    return [
        (g, tuple(range(i, min(i + CHUNK, counts.of(g.split)))), config)
        for g in groups
        for i in _starts(counts, g)
    ]


def _run(job: Job) -> tuple[Job, dict[str, np.ndarray], float]:
    start = time.perf_counter()
    arrays = collect_episodes(*job)
    return job, arrays, time.perf_counter() - start


def _init_worker() -> None:
    import torch

    # The simulator's tensors are tiny; one thread each keeps two workers off each other.
    torch.set_num_threads(1)


def _results(
    jobs: Sequence[Job], workers: int
) -> Iterator[tuple[Job, dict[str, np.ndarray], float]]:
    if workers <= 1:
        yield from map(_run, jobs)
        return
    # spawn, not fork: a child forked after SAPIEN started in the parent hangs (measured).
    # Scripts calling this need the usual ``if __name__ == "__main__":`` guard.
    with mp.get_context("spawn").Pool(workers, initializer=_init_worker) as pool:
        yield from pool.imap_unordered(_run, jobs)


def _collect_chunks(
    jobs: Sequence[Job], progress: bool, workers: int
) -> Iterator[tuple[Job, dict[str, np.ndarray], float]]:
    """Simulate ``jobs``, yielding each chunk (with its worker seconds) as it is done."""
    from tqdm.auto import tqdm

    if not jobs:
        return
    total = sum(len(job[1]) for job in jobs)
    bar = tqdm(total=total, desc="ManiSkill oracle episodes", unit="ep", disable=not progress)
    with bar:
        for job, arrays, seconds in _results(jobs, workers):
            yield job, arrays, seconds
            bar.update(len(job[1]))


def _load(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as archive:
        return {k: archive[k] for k in archive.files}
