"""The Meta-World suite (docs/benchmarks.md §2): trajectories, labelled pairs and play data.

Profiles (trajectories per task; pair counts are the same in all):

- ``paper``: the paper's counts for training trajectories, 400 noisy expert (σ 0.1 / 0.3 / 0.5),
  100 random, 100 other-init, 100 sibling; validation trajectories (collected separately, with
  other seeds; the paper gives no count) a quarter of that: 100 / 25 / 25 / 25.
- ``quick``: the same data (the tables' ``quick`` profile cuts only the training budget; the
  collection takes about 10 minutes on two cores and is cached).
- ``half-trajectories`` (alias ``half``, the name the earlier reports' commands use): half of
  every trajectory count (training 200 / 50 / 50 / 50, validation 50 / 12 / 12 / 12), the same
  pair counts. With these data BT-Multi transfers to the novel task better and the paper's
  Meta-World claim does not show; with the paper's counts it does
  (results/metaworld_novel/findings.md).

Trajectories are collected for all four tasks (pick-place's training trajectories feed only its
play data: it is the held-out task), cached under ``cache_dir`` in a folder named by the seed
and a hash of the counts and package versions (not the profile: profiles with equal counts
share it), with a ``manifest.json``; a second call with the same settings reuses them. Pairs
and play segments are drawn afresh from the cache (seeded).

Exact ties are labelled "equal" (0.5, no rationale). They are common in pick-place-wall (about
47% of its pairs): its v2 reward is exactly 0 until the gripper cages and
closes on the puck (the caging term of ``high_density=False`` is gated), so two segments of
random, other-init or early expert steps both sum to 0. To redraw such pairs instead, pass an
annotator with a skip threshold, e.g. ``SimulatedAnnotator(skip_threshold=1e-9, rationale=...)``
(skipped pairs are redrawn).

Measured collection cost: about 850 environment steps per CPU-second (other-init about 450: it
steps two simulators); the paper's counts are about 920k steps (10.4 minutes on two idle
cores).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from recouple_core.dataset import PreferenceData
from recouple_core.simulators.metaworld.collection import (
    SPLITS,
    TrajectoryCounts,
    collect_jobs,
    package_versions,
    plan_jobs,
)
from recouple_core.simulators.metaworld.episode import Episode
from recouple_core.simulators.metaworld.pairs import (
    LabelledPairs,
    PlaySegments,
    label_pairs,
    play_segments,
)
from recouple_core.simulators.metaworld.store import (
    load_episodes,
    read_manifest,
    save_episodes,
    write_manifest,
)
from recouple_core.simulators.metaworld.tasks import TASKS, TRAIN_TASKS, TaskSpec, task_spec
from recouple_core.synthetic.annotator import FeatureRationale, SimulatedAnnotator

CACHE_FORMAT = 1


@dataclass(frozen=True)
class SuiteProfile:
    """How much data a suite build collects and draws (module docstring for the two profiles).

    Args:
        name: Profile name.
        train: Training trajectories per task.
        val: Validation trajectories per task.
        train_pairs: Pairs per training task.
        val_pairs: Validation pairs per task (all four tasks).
        play_segments: Play segments per task (all four tasks).
        description: What the profile reduces, for the manifest and the summary.
    """

    name: str
    train: TrajectoryCounts
    val: TrajectoryCounts
    train_pairs: int = 2000
    val_pairs: int = 100
    play_segments: int = 4000
    description: str = ""


PROFILES: Mapping[str, SuiteProfile] = {
    "paper": SuiteProfile(
        "paper",
        TrajectoryCounts(400, 100, 100, 100),
        TrajectoryCounts(100, 25, 25, 25),
        description="the paper's trajectory and pair counts",
    ),
    "quick": SuiteProfile(
        "quick",
        TrajectoryCounts(400, 100, 100, 100),
        TrajectoryCounts(100, 25, 25, 25),
        description="the paper's trajectory and pair counts (quick cuts the training budget only)",
    ),
    "half-trajectories": SuiteProfile(
        "half-trajectories",
        TrajectoryCounts(200, 50, 50, 50),
        TrajectoryCounts(50, 12, 12, 12),
        description="half the paper's trajectories per task (train 200/50/50/50, val "
        "50/12/12/12); pair counts unchanged",
    ),
}
PROFILE_ALIASES = {"half": "half-trajectories"}
"""Old profile names that committed reports' commands use, and the profile each names."""


def default_annotator(spec: TaskSpec) -> SimulatedAnnotator:
    """The paper's annotator: argmax of the segment return, reason from softmax(Δ) at T = 1."""
    return SimulatedAnnotator(rationale=FeatureRationale(spec.rationale_texts, temperature=1.0))


@dataclass(frozen=True)
class MetaWorldSuite:
    """The built suite.

    Args:
        train: Pairs of the three training tasks together (task names and texts of §2).
        val: Task -> its validation pairs, for all four tasks.
        play: Task -> unlabelled play segments, for all four tasks.
        manifest: The cache manifest (seed, counts, packages, collection time, success rates).
        cache_path: The folder holding the trajectories.
        reused: Whether the trajectories came from an existing cache.
        episodes: (task, split) -> the cached episodes the pairs and play segments come from
            (goal-visible play data for a policy: :mod:`recouple_core.simulators.metaworld.goals`).
    """

    train: PreferenceData
    val: dict[str, PreferenceData]
    play: dict[str, PlaySegments]
    manifest: dict[str, Any] = field(default_factory=dict)
    cache_path: Path = Path()
    reused: bool = False
    episodes: dict[tuple[str, str], list[Episode]] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """Counts, label balance, reason frequencies and expert success rates, as JSON-able data."""
        return {
            "profile": self.manifest.get("profile"),
            "profile_description": self.manifest.get("profile_description"),
            "seed": self.manifest.get("seed"),
            "cache_path": str(self.cache_path),
            "reused_cache": self.reused,
            "collection_seconds": self.manifest.get("collection_seconds"),
            "collection_cpu_seconds": self.manifest.get("collection_cpu_seconds"),
            "env_steps": self.manifest.get("env_steps"),
            "train_pairs": _pair_counts(self.train),
            "val_pairs": {t: d.n_pairs for t, d in self.val.items()},
            "play_segments": {t: len(p) for t, p in self.play.items()},
            "train_labels": _label_shares(self.train),
            "val_labels": {t: _label_shares(d)[t] for t, d in self.val.items()},
            "train_rationales": dict(Counter(self.train.rationale.tolist()).most_common()),
            "success_rates": self.manifest.get("success_rates", {}),
        }


def _pair_counts(data: PreferenceData) -> dict[str, int]:
    counts = np.bincount(data.task_id, minlength=len(data.task_names))
    return {name: int(c) for name, c in zip(data.task_names, counts, strict=True)}


def _label_shares(data: PreferenceData) -> dict[str, dict[str, float]]:
    """Task -> share of labels "a" (1), "b" (0) and "equal" (0.5)."""
    return {
        name: {
            key: round(float(np.mean(data.label[data.task_id == i] == v)), 4)
            for key, v in (("a", 1.0), ("b", 0.0), ("equal", 0.5))
        }
        for i, name in enumerate(data.task_names)
    }


def success_rates(episodes: Sequence[Episode]) -> dict[str, float]:
    """Share of successful episodes per behaviour category ("expert σ=0.1", "random", ...)."""
    groups: dict[str, list[bool]] = {}
    for ep in episodes:
        name = f"expert σ={ep.noise:g}" if ep.policy == "expert" else ep.policy
        groups.setdefault(name, []).append(ep.success)
    return {name: float(np.mean(v)) for name, v in groups.items()}


def _cache_config(profile: SuiteProfile, seed: int) -> dict[str, Any]:
    return {
        "cache_format": CACHE_FORMAT,
        "seed": seed,
        "tasks": list(TASKS),
        "counts": {"train": asdict(profile.train), "val": asdict(profile.val)},
        "packages": package_versions(),
    }


def _cache_dir(cache_dir: Path, config: Mapping[str, Any]) -> Path:
    digest = hashlib.sha1(json.dumps(config, sort_keys=True).encode()).hexdigest()[:10]
    return Path(cache_dir) / f"metaworld-seed{config['seed']}-{digest}"


def _episode_file(folder: Path, task: str, split: str) -> Path:
    return folder / f"{task}-{split}.npz"


def _collect(
    folder: Path, profile: SuiteProfile, config: dict[str, Any], workers: int, progress: bool
) -> dict[str, Any]:
    counts = {"train": profile.train, "val": profile.val}
    jobs = plan_jobs(list(TASKS), counts, int(config["seed"]))
    start = time.perf_counter()
    episodes, cpu_seconds = collect_jobs(jobs, workers=workers, progress=progress)
    seconds = time.perf_counter() - start
    for (task, split), eps in episodes.items():
        save_episodes(_episode_file(folder, task, split), eps)
    manifest = {
        "config": config,
        **{k: config[k] for k in ("seed", "counts", "packages")},
        "profile": profile.name,
        "profile_description": profile.description,
        "noise_levels": [0.1, 0.3, 0.5],
        "workers": workers,
        "collection_seconds": round(seconds, 1),
        "collection_cpu_seconds": round(cpu_seconds, 1),
        "env_steps": {
            f"{t}/{s}": int(sum(len(e) for e in eps)) for (t, s), eps in episodes.items()
        },
        "success_rates": {f"{t}/{s}": success_rates(eps) for (t, s), eps in episodes.items()},
        "files": sorted(p.name for p in folder.glob("*.npz")),
    }
    write_manifest(folder, manifest)
    return manifest


def _load_or_collect(
    cache_dir: Path, profile: SuiteProfile, seed: int, workers: int, progress: bool
) -> tuple[Path, dict[str, Any], bool, dict[tuple[str, str], list[Episode]]]:
    config = _cache_config(profile, seed)
    folder = _cache_dir(cache_dir, config)
    manifest = read_manifest(folder)
    files = [_episode_file(folder, t, s) for t in TASKS for s in SPLITS]
    reused = bool(manifest and manifest.get("config") == config and all(f.is_file() for f in files))
    if not reused:
        manifest = _collect(folder, profile, config, workers, progress)
    assert manifest is not None
    episodes = {
        (t, s): load_episodes(_episode_file(folder, t, s), t) for t in TASKS for s in SPLITS
    }
    return folder, manifest, reused, episodes


def _preference_data(
    tasks: Sequence[str], parts: Sequence[LabelledPairs], meta: Mapping[str, Any]
) -> PreferenceData:
    return PreferenceData(
        obs_a=np.concatenate([p.obs_a for p in parts]),
        act_a=np.concatenate([p.act_a for p in parts]),
        obs_b=np.concatenate([p.obs_b for p in parts]),
        act_b=np.concatenate([p.act_b for p in parts]),
        label=np.concatenate([p.label for p in parts]),
        task_id=np.concatenate([np.full(len(p.label), i) for i, p in enumerate(parts)]),
        task_texts=tuple(task_spec(t).text for t in tasks),
        task_names=tuple(tasks),
        rationale=np.concatenate([p.rationale for p in parts]),
        meta=dict(meta),
    )


def play_rng(seed: int, task: str) -> np.random.Generator:
    """The generator that draws ``task``'s play segments of a suite built with ``seed``."""
    return _rng(seed, task, 2)


def _rng(seed: int, task: str, stream: int) -> np.random.Generator:
    return np.random.default_rng([seed, list(TASKS).index(task), stream])


def build_metaworld_suite(
    cache_dir: Path,
    *,
    profile: str = "quick",
    seed: int = 0,
    progress: bool = True,
    workers: int = 2,
    train_counts: TrajectoryCounts | None = None,
    val_counts: TrajectoryCounts | None = None,
    train_pairs: int | None = None,
    val_pairs: int | None = None,
    play_per_task: int | None = None,
    annotator: Callable[[TaskSpec], SimulatedAnnotator] = default_annotator,
) -> MetaWorldSuite:
    """Collect (or reuse) the trajectories and draw the labelled pairs and play segments.

    Args:
        cache_dir: Where trajectory caches live (one sub-folder per seed and settings).
        profile: "quick" or "paper" (module docstring).
        seed: Seeds every episode, pair draw, label and rationale.
        progress: Show a tqdm progress bar while collecting.
        workers: Collection processes (2 uses both cores of our machines).
        train_counts: Override of the profile's training trajectories per task.
        val_counts: Override of the profile's validation trajectories per task.
        train_pairs: Override of the pairs per training task (2000).
        val_pairs: Override of the validation pairs per task (100).
        play_per_task: Override of the play segments per task (4000).
        annotator: Builds each task's simulated annotator (default: the paper's rule).

    Returns:
        The suite; ``suite.summary()`` reports counts, timings and expert success rates.

    Raises:
        ValueError: On an unknown profile.
    """
    profile = PROFILE_ALIASES.get(profile, profile)
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; expected one of {sorted(PROFILES)}")
    base = PROFILES[profile]
    chosen = replace(
        base,
        train=train_counts or base.train,
        val=val_counts or base.val,
        train_pairs=base.train_pairs if train_pairs is None else train_pairs,
        val_pairs=base.val_pairs if val_pairs is None else val_pairs,
        play_segments=base.play_segments if play_per_task is None else play_per_task,
    )
    folder, manifest, reused, episodes = _load_or_collect(
        cache_dir, chosen, seed, workers, progress
    )
    meta = {"benchmark": "metaworld", "profile": chosen.name, "seed": seed}

    def pairs(task: str, split: str, n: int) -> LabelledPairs:
        rng = _rng(seed, task, SPLITS.index(split))
        return label_pairs(episodes[(task, split)], n, annotator(task_spec(task)), rng)

    train = [pairs(t, "train", chosen.train_pairs) for t in TRAIN_TASKS]
    val = {
        t: _preference_data([t], [pairs(t, "val", chosen.val_pairs)], {**meta, "split": "val"})
        for t in TASKS
    }
    play = {
        t: play_segments(episodes[(t, "train")], chosen.play_segments, play_rng(seed, t))
        for t in TASKS
    }
    return MetaWorldSuite(
        train=_preference_data(TRAIN_TASKS, train, {**meta, "split": "train"}),
        val=val,
        play=play,
        manifest=manifest,
        cache_path=folder,
        reused=reused,
        episodes=episodes,
    )
