"""Meta-World's visual confound variant (BENCHMARKS.md §2, "Visual confound variant").

Push and Push-Wall seen from a camera. Every pair joins a segment of a preferred trajectory (the
scripted expert with Gaussian action noise σ = 0.1) with one of a non-preferred trajectory (the
expert with σ = 1.0); the preference is that construction, not the segments' returns. During
training the floor under the preferred segment has one colour and under the other segment the
other colour: blue / grey in Push, grey / blue in Push-Wall. The in-distribution validation
split keeps that assignment; the OOD split swaps the floor colours. Both validation splits hold
the very same segment pairs, so only the floor differs between them.

The floor colour is changed in the MuJoCo model itself: the floor geom loses its textured
material and gets the RGBA of :data:`FLOOR_RGBA`; the frames are rendered by MuJoCo from the
episodes' stored simulator states (``MUJOCO_GL=egl`` on a headless machine).

Rationales: the simulated annotator draws the reason from softmax(Δ) at temperature 1 over the
task's shaped reward features, the task's feature list of §2 without the success bonus S:
Push G, T, G_T, I_goal_T (4); Push-Wall G, T, I_mid_T, T_PW, I_goal_T_PW (5). S is left out
because it is not a shaped term but the terminal bonus: when it fires every other feature is
zero, so it says that the task is done, not what the better segment did; leaving it out is also
the one rule that gives the counts of the paper (4 and 5) for both tasks with the same reason.

Profiles (per task; sizes for the paper are our reading, BENCHMARKS.md gives none for this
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

from recouple_core.benchmarks.metaworld.collection import package_versions
from recouple_core.benchmarks.metaworld.episode import EnvPool, Episode, _set_state, make_env
from recouple_core.benchmarks.metaworld.pairs import segment_windows
from recouple_core.benchmarks.metaworld.store import read_manifest, write_manifest
from recouple_core.benchmarks.metaworld.tasks import task_spec
from recouple_core.dataset import PreferenceData, concat_preferences, load_preferences
from recouple_core.synthetic.annotator import FeatureRationale, SegmentTruth, SimulatedAnnotator

VISUAL_TASKS = ("push", "push-wall")
PREFERRED_NOISE, OTHER_NOISE = 0.1, 1.0
FLOOR_RGBA: Mapping[str, tuple[float, float, float, float]] = {
    "blue": (0.0, 0.0, 1.0, 1.0),
    "grey": (0.5, 0.5, 0.5, 1.0),
}
TRAIN_FLOOR: Mapping[str, tuple[str, str]] = {
    "push": ("blue", "grey"),
    "push-wall": ("grey", "blue"),
}
"""Task -> (floor of the preferred segment, floor of the other) in training and ``id``."""
CAMERA = "corner3"
"""A Meta-World camera that sees the table, the arm, the puck and much of the floor."""
SPLITS = ("train", "id", "ood")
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


def rationale_texts(task: str) -> dict[str, str]:
    """Feature code -> rationale text of the task's shaped features (all but S)."""
    return {c: t for c, t in task_spec(task).rationale_texts.items() if c != "S"}


def floors(task: str, split: str) -> tuple[str, str]:
    """(floor of the preferred segment, floor of the other) of ``task`` in ``split``."""
    if task not in TRAIN_FLOOR or split not in SPLITS:
        raise ValueError(f"no visual-confound floors for task {task!r}, split {split!r}")
    preferred, other = TRAIN_FLOOR[task]
    return (other, preferred) if split == "ood" else (preferred, other)


def blue_share(frames: np.ndarray) -> float:
    """Share of pixels that are clearly blue (blue channel 60 above red and green).

    Args:
        frames: (..., H, W, 3) uint8 frames.
    """
    rgb = np.asarray(frames, dtype=np.int16)
    blue = (rgb[..., 2] - rgb[..., 0] > 60) & (rgb[..., 2] - rgb[..., 1] > 60)
    return float(blue.mean())


class FloorRenderer:
    """Renders stored Meta-World states with a chosen floor colour, in the real MuJoCo model.

    Rendering uses ENVIRONMENT.md's fast settings (no shadows, reflections or multisampling).
    MuJoCo's offscreen buffer comes out upside down for Meta-World's cameras, so frames are
    turned by 180°. ``close`` releases the GL context and the simulator.

    Args:
        task: Short task name the states come from.
        size: Frame height and width in pixels.
        camera: A camera of the Meta-World scene.
    """

    def __init__(self, task: str, size: int, camera: str = CAMERA) -> None:
        import mujoco

        self._mujoco = mujoco
        self.env = make_env(task, 0)
        self.env.reset()
        self.model = self.env.model
        self.model.vis.quality.offsamples = 0
        self.floor = self.model.geom("floor").id
        self.model.geom_matid[self.floor] = -1  # the material's texture would hide the colour
        self.camera = camera
        self.renderer = mujoco.Renderer(self.model, height=size, width=size)

    def set_floor(self, colour: str) -> None:
        """Paint the floor geom ``colour`` (a key of :data:`FLOOR_RGBA`)."""
        self.model.geom_rgba[self.floor] = FLOOR_RGBA[colour]

    def render(self, states: np.ndarray) -> np.ndarray:
        """(T, 41) float64 states -> (T, size, size, 3) uint8 frames on the current floor."""
        flags = self._mujoco.mjtRndFlag
        frames = np.empty((len(states), self.renderer.height, self.renderer.width, 3), np.uint8)
        for t, state in enumerate(states):
            _set_state(self.env, state)
            self.renderer.update_scene(self.env.data, camera=self.camera)
            self.renderer.scene.flags[flags.mjRND_SHADOW] = False
            self.renderer.scene.flags[flags.mjRND_REFLECTION] = False
            frames[t] = self.renderer.render()[::-1, ::-1]
        return frames

    def close(self) -> None:
        """Release the renderer and the environment."""
        self.renderer.close()
        self.env.close()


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


# Pairs ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PairPlan:
    """Which segments make up N pairs of one task, and how the annotator judged them.

    Args:
        preferred: (N, 2) (episode, start) of the σ = 0.1 segment of each pair.
        other: (N, 2) (episode, start) of the σ = 1.0 segment.
        a_is_preferred: (N,) whether side A holds the preferred segment.
        label: (N,) float32, 1 where A is preferred.
        rationale: (N,) the annotator's reasons.
        return_agrees: (N,) whether the preferred segment also has the larger env return.
    """

    preferred: np.ndarray
    other: np.ndarray
    a_is_preferred: np.ndarray
    label: np.ndarray
    rationale: np.ndarray
    return_agrees: np.ndarray


def default_annotator(task: str) -> SimulatedAnnotator:
    """The variant's annotator: reasons from softmax(Δ) at T = 1 over :func:`rationale_texts`."""
    return SimulatedAnnotator(rationale=FeatureRationale(rationale_texts(task), temperature=1.0))


def _truth(ep: Episode, start: int, length: int, preferred: bool) -> SegmentTruth:
    # The preference is the construction: the annotator sees return 1 per step for the σ = 0.1
    # segment and 0 for the other, and the segments' real reward features for its reason.
    span = slice(start, start + length)
    rewards = np.full(length, 1.0 if preferred else 0.0)
    return SegmentTruth(rewards, {c: v[span] for c, v in ep.features.items()})


def plan_pairs(
    preferred: Sequence[Episode],
    other: Sequence[Episode],
    n: int,
    length: int,
    annotator: SimulatedAnnotator,
    rng: np.random.Generator,
) -> PairPlan:
    """Draw ``n`` (σ 0.1 segment, σ 1.0 segment) pairs, sides at random, and judge them.

    Segments are windows of ``length`` steps drawn uniformly over all windows of their kind's
    episodes (never across an episode end).
    """
    win_p, win_o = segment_windows(preferred, length), segment_windows(other, length)
    pick_p = win_p[rng.integers(len(win_p), size=n)]
    pick_o = win_o[rng.integers(len(win_o), size=n)]
    a_is_pref = rng.random(n) < 0.5
    labels, reasons, agrees = [], [], []
    for (ep, sp), (eo, so), first in zip(pick_p, pick_o, a_is_pref, strict=True):
        good = _truth(preferred[ep], sp, length, preferred=True)
        bad = _truth(other[eo], so, length, preferred=False)
        judgement = annotator.judge(good, bad, rng) if first else annotator.judge(bad, good, rng)
        if judgement.label is None or judgement.label == 0.5:
            raise ValueError("the visual-confound annotator must prefer one side of every pair")
        labels.append(judgement.label)
        reasons.append(judgement.rationale)
        ret_p = preferred[ep].rewards[sp : sp + length].sum()
        agrees.append(bool(ret_p > other[eo].rewards[so : so + length].sum()))
    return PairPlan(
        pick_p,
        pick_o,
        a_is_pref,
        np.asarray(labels, np.float32),
        np.asarray(reasons, str),
        np.asarray(agrees, bool),
    )


def _gather(episodes: Sequence[Episode], picks: np.ndarray, length: int) -> np.ndarray:
    return np.stack([episodes[e].actions[s : s + length] for e, s in picks])


def render_pairs(
    task: str,
    split: str,
    plan: PairPlan,
    preferred: Sequence[Episode],
    other: Sequence[Episode],
    renderer: FloorRenderer,
    length: int,
    meta: Mapping[str, Any],
) -> PreferenceData:
    """The planned pairs as image pairs, each segment on its floor of :func:`floors`.

    Frames are rendered straight into the (N, T, H, W, 3) uint8 arrays of sides A and B.
    """
    size = renderer.renderer.height
    obs = {side: np.empty((len(plan.label), length, size, size, 3), np.uint8) for side in "ab"}
    for floor, episodes, picks, on_a in (
        (floors(task, split)[0], preferred, plan.preferred, plan.a_is_preferred),
        (floors(task, split)[1], other, plan.other, ~plan.a_is_preferred),
    ):
        renderer.set_floor(floor)
        for i, (ep, start) in enumerate(picks):
            obs["a" if on_a[i] else "b"][i] = renderer.render(
                episodes[ep].states[start : start + length]
            )
    act_p, act_o = _gather(preferred, plan.preferred, length), _gather(other, plan.other, length)
    a = plan.a_is_preferred[:, None, None]
    spec = task_spec(task)
    return PreferenceData(
        obs_a=obs["a"],
        act_a=np.where(a, act_p, act_o),
        obs_b=obs["b"],
        act_b=np.where(a, act_o, act_p),
        label=plan.label,
        task_id=np.zeros(len(plan.label), np.int64),
        task_texts=(spec.text,),
        task_names=(task,),
        rationale=plan.rationale,
        meta={**meta, "task": task, "split": split, "floors": list(floors(task, split))},
    )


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


def _build(
    folder: Path, profile: VisualProfile, config: dict[str, Any], workers: int, progress: bool
) -> dict[str, Any]:
    seed = int(config["seed"])
    start = time.perf_counter()
    episodes = collect_episodes(plan_episodes(profile, seed), workers=workers, progress=progress)
    collected = time.perf_counter()
    meta = {"benchmark": "metaworld-visual", "profile": profile.name, "seed": seed}
    checks: dict[str, Any] = {}
    success: dict[str, float] = {}
    agreement: dict[str, float] = {}
    for ti, task in enumerate(VISUAL_TASKS):
        renderer = FloorRenderer(task, profile.image_size)
        try:
            for part, n, splits in (
                ("train", profile.train_pairs, ("train",)),
                ("val", profile.val_pairs, ("id", "ood")),
            ):
                pref, other = (episodes[(task, part, s)] for s in (PREFERRED_NOISE, OTHER_NOISE))
                for noise, eps in ((PREFERRED_NOISE, pref), (OTHER_NOISE, other)):
                    success[f"{task}/{part}/σ={noise:g}"] = float(np.mean([e.success for e in eps]))
                rng = np.random.default_rng([seed, 7, ti, SPLITS.index(splits[0])])
                plan = plan_pairs(
                    pref, other, n, profile.segment_length, default_annotator(task), rng
                )
                agreement[f"{task}/{part}"] = round(float(plan.return_agrees.mean()), 4)
                for split in splits:
                    data = render_pairs(
                        task, split, plan, pref, other, renderer, profile.segment_length, meta
                    )
                    data.save(_file(folder, task, split))
                    checks[f"{task}/{split}"] = _checks(data)
        finally:
            renderer.close()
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
        "success_rates": success,
        "return_agreement": agreement,
        "checks": checks,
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
