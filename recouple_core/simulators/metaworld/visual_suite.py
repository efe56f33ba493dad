"""The data of Meta-World's visual confound variant: profiles, collection and the cache.

The variant itself (floors, rendering, pairs) is :mod:`.visual`.

Profiles (per task; sizes for the paper are our reading, docs/benchmarks.md gives none for this
variant beyond the tasks and colours):

- ``paper``: 128×128 frames, T = 32 (Meta-World's segment length), 500 training pairs per task
  (the paper's image pair count), 100 validation pairs per task (Meta-World's), from 100 + 100
  training and 25 + 25 validation episodes (σ 0.1 + σ 1.0), 500-step episodes.
- ``quick``: 64×64 frames, T = 8, 500 training and 100 validation pairs per task, from 40 + 40
  training and 10 + 10 validation episodes, for a 2-core CPU.
- ``tiny``: a smoke test (32×32, T = 4, 40-step episodes, a handful of pairs).

The pairs are cached under ``cache_dir`` in a folder named by the seed and a hash of the
settings and package versions, one ``PreferenceData`` file per (task, split) and a
``manifest.json`` written last; a second call with the same settings loads them. Frames are
uint8: a quick training set is 2 × 500 × 2 × 8 frames of 12 KiB (0.2 GB), a paper one 2 × 500 ×
2 × 32 frames of 48 KiB (3.1 GB).

Measured for the quick profile on our shared 2-core CPU: collection 92 s (2 workers, 57k
environment steps), rendering 312 s (22 400 frames of 64×64, about 14 ms each), 0.8 GB peak
memory.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from recouple_core.dataset import PreferenceData, concat_preferences, load_preferences
from recouple_core.simulators.metaworld.collection import package_versions
from recouple_core.simulators.metaworld.episode import EnvPool, Episode
from recouple_core.simulators.metaworld.store import read_manifest, write_manifest
from recouple_core.simulators.metaworld.visual import (
    CAMERA,
    FLOOR_RGBA,
    OTHER_NOISE,
    PREFERRED_NOISE,
    SPLITS,
    TRAIN_FLOOR,
    VISUAL_TASKS,
    FloorRenderer,
    blue_share,
    default_annotator,
    plan_pairs,
    rationale_texts,
    render_pairs,
)

CACHE_FORMAT = 1


@dataclass(frozen=True)
class VisualProfile:
    """Sizes of one build of the variant (module docstring for the three profiles).

    Args:
        name: Profile name.
        image_size: Frame height and width in pixels.
        segment_length: Steps per segment T.
        train_episodes: Episodes per task of each kind (σ 0.1 and σ 1.0) for training pairs.
        val_episodes: The same for the validation pairs (collected with other seeds).
        train_pairs: Training pairs per task.
        val_pairs: Validation pairs per task (the same pairs in ``id`` and ``ood``).
        max_steps: Episode step limit (500 in Meta-World).
        description: What the profile reduces, for the manifest and the report.
    """

    name: str
    image_size: int
    segment_length: int
    train_episodes: int
    val_episodes: int
    train_pairs: int
    val_pairs: int
    max_steps: int = 500
    description: str = ""


PROFILES: Mapping[str, VisualProfile] = {
    "paper": VisualProfile(
        "paper",
        128,
        32,
        100,
        25,
        500,
        100,
        description="128×128 frames, T = 32, 500 train / "
        "100 validation pairs per task from 100 + 100 / 25 + 25 episodes (σ 0.1 + σ 1.0)",
    ),
    "quick": VisualProfile(
        "quick",
        64,
        8,
        40,
        10,
        500,
        100,
        description="64×64 frames (paper 128), T = 8 "
        "(paper 32), 500 train / 100 validation pairs per task as the paper profile, from "
        "40 + 40 / 10 + 10 episodes (paper 100 + 100 / 25 + 25)",
    ),
    "tiny": VisualProfile(
        "tiny",
        32,
        4,
        2,
        1,
        12,
        8,
        max_steps=40,
        description="tiny: 32×32, T = 4, 12 / 8 pairs per task from 40-step episodes: a smoke test",
    ),
}


# Collection -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Job:
    task: str
    part: str  # "train" or "val"
    noise: float
    index: int
    seed: int
    max_steps: int


def plan_episodes(profile: VisualProfile, seed: int) -> list[_Job]:
    """Every episode to roll out, each with its own seed (task, part, noise, index, suite seed)."""
    jobs = []
    for ti, task in enumerate(VISUAL_TASKS):
        for pi, (part, n) in enumerate(
            (("train", profile.train_episodes), ("val", profile.val_episodes))
        ):
            for ni, noise in enumerate((PREFERRED_NOISE, OTHER_NOISE)):
                for i in range(n):
                    key = [seed, 7, ti, pi, ni, i]  # 7: a stream of its own, apart from the suite
                    ep_seed = int(np.random.SeedSequence(key).generate_state(1)[0] >> 1)
                    jobs.append(_Job(task, part, noise, i, ep_seed, profile.max_steps))
    return jobs


_POOL: EnvPool | None = None


def _init_worker() -> None:
    global _POOL
    _POOL = EnvPool()


def _run(job: _Job) -> tuple[_Job, Episode]:
    pool = _POOL if _POOL is not None else EnvPool()
    episode = pool.collect(
        job.task,
        policy="expert",
        noise=job.noise,
        seed=job.seed,
        record_states=True,
        max_steps=job.max_steps,
    )
    return job, episode


def _results(jobs: Sequence[_Job], workers: int) -> Iterator[tuple[_Job, Episode]]:
    if workers <= 1:
        _init_worker()
        yield from map(_run, jobs)
        return
    # fork: the workers only simulate (no GL, no torch); rendering happens in the parent.
    with mp.get_context("fork").Pool(workers, initializer=_init_worker) as pool:
        yield from pool.imap_unordered(_run, jobs, chunksize=1)


def collect_episodes(
    jobs: Sequence[_Job], *, workers: int = 2, progress: bool = True
) -> dict[tuple[str, str, float], list[Episode]]:
    """Roll out every job; (task, part, noise) -> its episodes in job order."""
    from tqdm.auto import tqdm

    found: dict[_Job, Episode] = {}
    with tqdm(total=len(jobs), desc="Meta-World visual episodes", disable=not progress) as bar:
        for job, episode in _results(jobs, workers):
            found[job] = episode
            bar.update(1)
    out: dict[tuple[str, str, float], list[Episode]] = {}
    for job in jobs:
        out.setdefault((job.task, job.part, job.noise), []).append(found[job])
    return out


# The cached builder ---------------------------------------------------------------------------


@dataclass(frozen=True)
class VisualSuite:
    """The built variant.

    Args:
        train: Training pairs of Push and Push-Wall together.
        val_id: Task -> validation pairs with the training floor assignment.
        val_ood: Task -> the same pairs with the floor colours swapped.
        profile: The sizes used.
        manifest: Settings, package versions, timings and data checks of the cache.
        cache_path: Folder holding the pairs.
        reused: Whether the pairs came from an existing cache.
    """

    train: PreferenceData
    val_id: dict[str, PreferenceData]
    val_ood: dict[str, PreferenceData]
    profile: VisualProfile
    manifest: dict[str, Any] = field(default_factory=dict)
    cache_path: Path = Path()
    reused: bool = False


def _config(profile: VisualProfile, seed: int) -> dict[str, Any]:
    return {
        "cache_format": CACHE_FORMAT,
        "seed": seed,
        "profile": asdict(profile),
        "tasks": list(VISUAL_TASKS),
        "noise": [PREFERRED_NOISE, OTHER_NOISE],
        "floors": {t: list(c) for t, c in TRAIN_FLOOR.items()},
        "floor_rgba": {k: list(v) for k, v in FLOOR_RGBA.items()},
        "camera": CAMERA,
        "rationales": {t: list(rationale_texts(t)) for t in VISUAL_TASKS},
        "packages": package_versions(),
    }


def _folder(cache_dir: Path, config: Mapping[str, Any]) -> Path:
    digest = hashlib.sha1(json.dumps(config, sort_keys=True).encode()).hexdigest()[:10]
    name = config["profile"]["name"]
    return Path(cache_dir) / f"metaworld-visual-{name}-seed{config['seed']}-{digest}"


def _file(folder: Path, task: str, split: str) -> Path:
    return folder / f"{task}-{split}.npz"


def _checks(data: PreferenceData, n: int = 50) -> dict[str, Any]:
    """Blue-pixel shares of the preferred and the other side (first ``n`` pairs), and the
    reasons' counts."""
    a = data.label[:n, None, None, None, None] == 1.0
    pref = np.where(a, data.obs_a[:n], data.obs_b[:n])
    other = np.where(a, data.obs_b[:n], data.obs_a[:n])
    reasons, counts = np.unique(data.rationale, return_counts=True)
    return {
        "blue_share_preferred": round(blue_share(pref), 4),
        "blue_share_other": round(blue_share(other), 4),
        "rationales": {str(r): int(c) for r, c in zip(reasons, counts, strict=True)},
    }


def _render_task(
    folder: Path,
    task: str,
    episodes: Mapping[tuple[str, str, float], list[Episode]],
    profile: VisualProfile,
    seed: int,
) -> dict[str, Any]:
    """Plan, render and save one task's pairs; success rates, return agreement and checks."""
    meta = {"benchmark": "metaworld-visual", "profile": profile.name, "seed": seed}
    out: dict[str, dict[str, Any]] = {"success_rates": {}, "return_agreement": {}, "checks": {}}
    renderer = FloorRenderer(task, profile.image_size)
    try:
        for part, n, splits in (
            ("train", profile.train_pairs, ("train",)),
            ("val", profile.val_pairs, ("id", "ood")),
        ):
            pref, other = (episodes[(task, part, s)] for s in (PREFERRED_NOISE, OTHER_NOISE))
            for noise, eps in ((PREFERRED_NOISE, pref), (OTHER_NOISE, other)):
                rate = float(np.mean([e.success for e in eps]))
                out["success_rates"][f"{task}/{part}/σ={noise:g}"] = rate
            rng = np.random.default_rng(
                [seed, 7, VISUAL_TASKS.index(task), SPLITS.index(splits[0])]
            )
            plan = plan_pairs(pref, other, n, profile.segment_length, default_annotator(task), rng)
            out["return_agreement"][f"{task}/{part}"] = round(float(plan.return_agrees.mean()), 4)
            for split in splits:
                data = render_pairs(
                    task, split, plan, pref, other, renderer, profile.segment_length, meta
                )
                data.save(_file(folder, task, split))
                out["checks"][f"{task}/{split}"] = _checks(data)
    finally:
        renderer.close()
    return out


def _build(
    folder: Path, profile: VisualProfile, config: dict[str, Any], workers: int, progress: bool
) -> dict[str, Any]:
    seed = int(config["seed"])
    start = time.perf_counter()
    episodes = collect_episodes(plan_episodes(profile, seed), workers=workers, progress=progress)
    collected = time.perf_counter()
    parts = [_render_task(folder, task, episodes, profile, seed) for task in VISUAL_TASKS]
    manifest = {
        "config": config,
        "seed": seed,
        "profile": profile.name,
        "profile_description": profile.description,
        "collection_seconds": round(collected - start, 1),
        "rendering_seconds": round(time.perf_counter() - collected, 1),
        "env_steps": {
            f"{t}/{p}/σ={s:g}": int(sum(map(len, e))) for (t, p, s), e in episodes.items()
        },
        **{key: {k: v for part in parts for k, v in part[key].items()} for key in parts[0]},
        "files": sorted(p.name for p in folder.glob("*.npz")),
    }
    write_manifest(folder, manifest)
    return manifest


def build_visual_suite(
    cache_dir: Path,
    *,
    profile: str = "quick",
    seed: int = 0,
    progress: bool = True,
    workers: int = 2,
) -> VisualSuite:
    """Collect, render and cache (or reuse) the variant's pairs.

    Args:
        cache_dir: Where caches live (one sub-folder per seed and settings).
        profile: "tiny", "quick" or "paper" (module docstring).
        seed: Seeds every episode, pair draw and rationale.
        progress: Show a progress bar while collecting.
        workers: Collection processes (rendering runs in this process).

    Returns:
        The suite; its manifest records timings, expert success rates, how often the preferred
        segment also has the larger return, and the blue-pixel share of each side.

    Raises:
        ValueError: On an unknown profile.
    """
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; expected one of {sorted(PROFILES)}")
    chosen = PROFILES[profile]
    config = _config(chosen, seed)
    folder = _folder(cache_dir, config)
    manifest = read_manifest(folder)
    files = [_file(folder, t, s) for t in VISUAL_TASKS for s in SPLITS]
    reused = bool(manifest and manifest.get("config") == config and all(f.is_file() for f in files))
    if not reused:
        manifest = _build(folder, chosen, config, workers, progress)
    assert manifest is not None
    data = {(t, s): load_preferences(_file(folder, t, s)) for t in VISUAL_TASKS for s in SPLITS}
    return VisualSuite(
        train=concat_preferences([data[(t, "train")] for t in VISUAL_TASKS]),
        val_id={t: data[(t, "id")] for t in VISUAL_TASKS},
        val_ood={t: data[(t, "ood")] for t in VISUAL_TASKS},
        profile=chosen,
        manifest=manifest,
        cache_path=folder,
        reused=reused,
    )
