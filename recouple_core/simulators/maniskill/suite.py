"""The ManiSkill suite (docs/benchmarks.md §1): oracle trajectories -> labelled preference pairs.

Every pair joins a segment of a larger-cube oracle trajectory with one of a smaller-cube oracle
trajectory of the same task; the shared simulated annotator prefers the larger-cube segment
(ground-truth return 1 per step against 0) and gives the rationale "the cube is larger" (or one
of 16 paraphrases per task with ``paraphrases=True``). Which side (A / B) holds the larger-cube
segment is drawn at random per pair.

Profiles (oracle episodes per task and target; pair counts are the same in all):

- ``paper``: 500 training episodes per target (on average two segments per episode for the
  1000 state pairs, one per episode for the 500 whole-episode image pairs) and 50 per target in
  each validation split.
- ``quick``: the paper's episodes for states (quick cuts only the training budget); 100 / 25
  for images (each 64-step episode offers 57 windows of T = 8; validation from half as many
  episodes), whose 500 episodes per target would take about 4 h to render on our CPU.
  Collecting the paper's state data of the four tasks (4800 episodes) takes about 7 minutes
  with 2 workers on an idle 2-core CPU; a 64-step image episode costs about 2.5 s on a quiet
  CPU (2.1 s at 64×64).
- ``episodes-100`` (alias ``fifth``, the name the earlier reports' commands use): states from
  100 training episodes per task and target (a fifth of the paper's) and 25 per validation split
  (half), for ``--data-profile``. On these data the 4-task methods are 7–10 points lower out
  of distribution (results/maniskill/findings.md).

With 25 / 8 image episodes the models fit their training pairs and fail on new episodes
(results/maniskill-image/curve/findings.md); the image profile takes 100 / 25.

Observations: ``obs_mode="state"`` gives 52-d states, 50-step episodes, T = 4, 1000 training
pairs per task; ``"image"`` gives RGB camera frames and 500 training pairs per task, from
64-step episodes (the oracle holds the cube at its goal after finishing):

- ``paper``: 128×128 frames and T = 64, so each segment is a whole episode.
- ``quick``: the same 128×128 frames, T = 8: windows drawn at random starts of the 64-step
  episodes. On a 2-core CPU one update of the image encoder (forward and backward) on a batch
  of 32 pairs at T = 8 costs 0.57 s in bfloat16 where the CPU has native bf16 kernels, 2.0 s in
  float32 on an AVX2-only one (``encoders.trajectory.bf16_is_native``). At 64×64 the smaller
  cube is about one pixel wide, so the quick profile shortens the segments rather than
  shrinking the frames.

Validation: 50 in-distribution and 50 colour-swapped pairs per task, from separately collected
episodes. Memory: image pairs hold no frames of their own. Their observations are
:class:`~recouple_core.segments.SegmentArray` indices into the collected episodes (frames
stored once), and concatenating the tasks or taking subsets copies only the indices. A task's
frames are its episodes': 2 × (500 + 50 + 50) episodes of 65 frames of 48 KiB, 3.8 GB, in the
paper profile (15.3 GB for the 4-task suite, which fits our 24 GB machine; with the frames
copied into every pair the 4-task paper suite peaks at about 38 GB, results/pair-memory), 0.96 GB
in the quick one. The trainer moves the frames to its device once and gathers each batch's windows.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from recouple_core.dataset import PreferenceData, concat_preferences
from recouple_core.segments import SegmentArray
from recouple_core.simulators.maniskill.collection import (
    SPLITS,
    Counts,
    collection_config,
    load_or_collect,
)
from recouple_core.simulators.maniskill.texts import PARAPHRASES, RATIONALE, TASK_TEXTS
from recouple_core.synthetic.annotator import FixedRationale, SegmentTruth, SimulatedAnnotator

TASKS = ("pick", "place", "push", "pull")
PROFILES: dict[tuple[str, str], Counts] = {
    ("paper", "state"): Counts(train=500, val=50),
    ("quick", "state"): Counts(train=500, val=50),
    ("episodes-100", "state"): Counts(train=100, val=25),
    ("paper", "image"): Counts(train=500, val=50),
    ("quick", "image"): Counts(train=100, val=25),
}
PROFILE_DESCRIPTIONS = {
    "paper": "paper pair counts; about one oracle episode per pair side; images 128×128, T = 64",
    "quick": "paper pair counts; states from the paper's oracle episodes; images from a fifth as "
    "many (validation: half as many), 128×128, T = 8 windows of the 64-step episodes",
    "episodes-100": "paper pair counts, segments drawn from a fifth as many oracle episodes "
    "(validation: half as many)",
}
PROFILE_ALIASES = {"fifth": "episodes-100"}
"""Old profile names that committed reports' commands use, and the profile each names."""


@dataclass(frozen=True)
class Frames:
    """Camera frames of an image suite: ``size``×``size`` pixels, segments of ``length`` steps."""

    size: int
    length: int


IMAGE_FRAMES = {"paper": Frames(128, 64), "quick": Frames(128, 8)}
STATE_SEGMENT_LENGTH = 4
TRAIN_PAIRS = {"state": 1000, "image": 500}
VAL_PAIRS = 50


@dataclass(frozen=True)
class ManiSkillSuite:
    """The built suite.

    Args:
        train: Training pairs of all requested tasks together (names pick/place/push/pull).
        val_id: Task -> in-distribution validation pairs.
        val_ood: Task -> colour-swapped validation pairs.
        manifest: The cache manifest (config, collection time, oracle success rates).
        cache_path: The folder holding the trajectories.
        reused: Whether the trajectories came from an existing cache.
    """

    train: PreferenceData
    val_id: dict[str, PreferenceData]
    val_ood: dict[str, PreferenceData]
    manifest: dict[str, Any] = field(default_factory=dict)
    cache_path: Path = Path()
    reused: bool = False

    def summary(self) -> dict[str, Any]:
        """Counts, label balance, rationales, collection time and oracle success, JSON-able."""
        names = self.train.task_names
        return {
            "profile_description": self.manifest.get("profile_description"),
            "config": self.manifest.get("config"),
            "cache_path": str(self.cache_path),
            "reused_cache": self.reused,
            "collection_seconds": self.manifest.get("collection_seconds"),
            "simulation_seconds": self.manifest.get("simulation_seconds"),
            "env_steps": self.manifest.get("env_steps"),
            "train_pairs": dict(Counter(names[i] for i in self.train.task_id.tolist())),
            "val_id_pairs": {t: d.n_pairs for t, d in self.val_id.items()},
            "val_ood_pairs": {t: d.n_pairs for t, d in self.val_ood.items()},
            "train_a_preferred": float((self.train.label == 1.0).mean()),
            "train_rationales": len(set(self.train.rationale.tolist())),
            "oracle_success_rates": self.manifest.get("success_rates", {}),
        }


def default_annotator(texts: Sequence[str] = (RATIONALE,)) -> SimulatedAnnotator:
    """The paper's ManiSkill annotator: prefer the larger-cube segment, say why with ``texts``."""
    return SimulatedAnnotator(rationale=FixedRationale(list(texts)))


def _side(
    larger: np.ndarray,
    smaller: np.ndarray,
    picks: tuple[np.ndarray, np.ndarray],
    take_larger: np.ndarray,
    length: int,
) -> np.ndarray:
    """One side's segments: ``larger[episode, start:start + length]`` where ``take_larger``,
    else the smaller-cube episode's; filled in place."""
    out = np.empty((len(take_larger), length, *larger.shape[2:]), dtype=larger.dtype)
    steps = np.arange(length)
    for source, pick, mask in ((larger, picks[0], take_larger), (smaller, picks[1], ~take_larger)):
        ep, start = pick[mask, 0][:, None], pick[mask, 1][:, None] + steps
        out[mask] = source[ep, start]
    return out


def _stored_sides(
    larger: np.ndarray,
    smaller: np.ndarray,
    picks: tuple[np.ndarray, np.ndarray],
    a_larger: np.ndarray,
    length: int,
) -> tuple[SegmentArray, SegmentArray]:
    """Both sides' frame segments as indices into the episodes (each frame held once)."""
    take = np.concatenate([a_larger, ~a_larger])  # side A's segments, then side B's
    pick = np.where(take[:, None], np.concatenate([picks[0]] * 2), np.concatenate([picks[1]] * 2))
    both = SegmentArray.from_episodes(
        [larger, smaller], np.where(take, 0, 1), pick[:, 0], pick[:, 1], length
    )
    n = len(a_larger)
    return both[:n], both[n:]


def _draw_sides(
    n_larger: int, n_smaller: int, horizon: int, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(n, 2) [episode, start] picks for the larger and the smaller side of ``n`` pairs.

    Episode pairs are distinct while ``n`` does not exceed the number of combinations (this
    matters for whole-episode image segments, ``horizon == 1``).
    """
    combos = n_larger * n_smaller
    flat = rng.choice(combos, size=n, replace=n > combos)
    starts = rng.integers(0, horizon, size=(n, 2))
    larger = np.stack([flat // n_smaller, starts[:, 0]], axis=1)
    smaller = np.stack([flat % n_smaller, starts[:, 1]], axis=1)
    return larger, smaller


def make_pairs(
    larger: Mapping[str, np.ndarray],
    smaller: Mapping[str, np.ndarray],
    *,
    n: int,
    length: int,
    annotator: SimulatedAnnotator,
    rng: np.random.Generator,
    obs_key: str = "obs",
) -> dict[str, Any]:
    """``n`` labelled pairs of a larger-cube and a smaller-cube segment, sides randomised.

    Args:
        larger: Arrays of the larger-cube episodes (``obs`` (E, L + 1, O) or ``images``,
            ``actions`` (E, L, A)).
        smaller: The same for the smaller-cube episodes.
        n: Pairs to draw.
        length: Segment length T (at most L).
        annotator: Labels and explains each pair from the segments' ground truth.
        rng: Draws episodes, starts, sides and the annotator's randomness.
        obs_key: ``"obs"`` for states, ``"images"`` for frames.

    Returns:
        ``obs_a, act_a, obs_b, act_b, label, rationale`` arrays; skipped pairs are left out.
        Frames (``obs_key="images"``) come as :class:`SegmentArray` indices into the episodes,
        so the pairs hold no frame of their own.
    """
    horizon = larger["actions"].shape[1] - length + 1
    if horizon < 1:
        raise ValueError(f"segments of {length} steps do not fit {horizon + length - 1}-step runs")
    picks_l, picks_s = _draw_sides(len(larger["actions"]), len(smaller["actions"]), horizon, n, rng)
    a_is_larger = rng.random(n) < 0.5
    good, bad = SegmentTruth(rewards=np.ones(length)), SegmentTruth(rewards=np.zeros(length))
    judgements = [
        annotator.judge(good, bad, rng) if first else annotator.judge(bad, good, rng)
        for first in a_is_larger
    ]
    keep = np.array([j.label is not None for j in judgements], dtype=bool)
    picks, a_larger = (picks_l[keep], picks_s[keep]), a_is_larger[keep]
    obs_l, obs_s = larger[obs_key], smaller[obs_key]
    act_l, act_s = larger["actions"], smaller["actions"]
    obs_a: np.ndarray | SegmentArray
    obs_b: np.ndarray | SegmentArray
    if obs_key == "images":
        obs_a, obs_b = _stored_sides(obs_l, obs_s, picks, a_larger, length)
    else:
        obs_a, obs_b = (_side(obs_l, obs_s, picks, side, length) for side in (a_larger, ~a_larger))
    return {
        "obs_a": obs_a,
        "act_a": _side(act_l, act_s, picks, a_larger, length),
        "obs_b": obs_b,
        "act_b": _side(act_l, act_s, picks, ~a_larger, length),
        "label": np.array([j.label for j in judgements if j.label is not None], np.float32),
        "rationale": np.array([j.rationale for j in judgements if j.label is not None], str),
    }


def build_maniskill_suite(
    cache_dir: Path,
    *,
    tasks: Sequence[str],
    obs_mode: str = "state",
    profile: str = "quick",
    seed: int = 0,
    paraphrases: bool = False,
    progress: bool = True,
    workers: int = 2,
    shuffle: str = "episode",
    annotator: SimulatedAnnotator | None = None,
    train_episodes: int | None = None,
    val_episodes: int | None = None,
    train_pairs: int | None = None,
    val_pairs: int | None = None,
    frames: Frames | None = None,
) -> ManiSkillSuite:
    """Collect (or reuse) oracle trajectories and draw the suite's labelled pairs.

    Args:
        cache_dir: Where trajectories are cached (a sub-folder per configuration).
        tasks: Any of ``"pick"``, ``"place"``, ``"push"``, ``"pull"`` (2-task: pick, place).
        obs_mode: ``"state"`` or ``"image"`` (module docstring).
        profile: ``"quick"`` or ``"paper"``: how many oracle episodes (module docstring).
        seed: Seeds the episodes and the pair draws.
        paraphrases: Training rationales drawn from 16 paraphrases per task (diversity table).
        progress: Show a tqdm bar while collecting.
        workers: Processes collecting trajectories (the data do not depend on it).
        shuffle: Cube order in the state reshuffled per ``"episode"`` or per ``"step"``.
        annotator: Labels the pairs; default :func:`default_annotator` (validation pairs always
            use the default).
        train_episodes: Override the profile's training episodes per task and target.
        val_episodes: Override the profile's validation episodes per task, target and split.
        train_pairs: Override the training pairs per task (1000 state, 500 image).
        val_pairs: Override the validation pairs per task and split (50).
        frames: Override the profile's frame size and segment length (images only).

    Returns:
        The suite; ``suite.summary()`` reports counts, timings and oracle success rates.

    Raises:
        ValueError: On an unknown task, observation mode or profile.
    """
    profile = PROFILE_ALIASES.get(profile, profile)
    counts = _episode_counts(tasks, obs_mode, profile, train_episodes, val_episodes)
    frames = frames or IMAGE_FRAMES.get(profile, IMAGE_FRAMES["quick"])  # states: unused
    config = collection_config(
        tasks, counts, obs_mode=obs_mode, seed=seed, shuffle=shuffle, image_size=frames.size
    )
    data, manifest, reused = load_or_collect(
        Path(cache_dir),
        config,
        counts,
        progress=progress,
        workers=workers,
        description=f"{profile}: {PROFILE_DESCRIPTIONS[profile]}",
    )
    length = frames.length if obs_mode == "image" else STATE_SEGMENT_LENGTH
    draw = _SplitDrawer(data, obs_mode, length, seed)
    n_train = train_pairs or TRAIN_PAIRS[obs_mode]
    n_val = val_pairs or VAL_PAIRS
    validator = default_annotator()
    train_labeller = {
        t: annotator or default_annotator(PARAPHRASES[t] if paraphrases else (RATIONALE,))
        for t in tasks
    }
    return ManiSkillSuite(
        train=concat_preferences([draw(t, "train", n_train, train_labeller[t]) for t in tasks]),
        val_id={t: draw(t, "val_id", n_val, validator) for t in tasks},
        val_ood={t: draw(t, "val_ood", n_val, validator) for t in tasks},
        manifest=manifest,
        cache_path=Path(cache_dir),
        reused=reused,
    )


def _episode_counts(
    tasks: Sequence[str],
    obs_mode: str,
    profile: str,
    train_episodes: int | None,
    val_episodes: int | None,
) -> Counts:
    unknown = sorted(set(tasks) - set(TASKS))
    if unknown or not tasks:
        raise ValueError(f"tasks must be a non-empty subset of {TASKS}, got {list(tasks)}")
    if (profile, obs_mode) not in PROFILES:
        raise ValueError(f"unknown profile/obs_mode {profile!r}/{obs_mode!r}")
    base = PROFILES[profile, obs_mode]
    return Counts(train=train_episodes or base.train, val=val_episodes or base.val)


class _SplitDrawer:
    """Draws one task's pairs of one split from the collected episodes.

    Each (task, split) has its own rng, seeded by the suite seed and the names, so a task's
    pairs do not depend on which other tasks the suite holds.
    """

    def __init__(
        self,
        data: Mapping[str, Mapping[str, np.ndarray]],
        obs_mode: str,
        length: int,
        seed: int,
    ) -> None:
        self.data = data
        self.length = length
        self.obs_key = "images" if obs_mode == "image" else "obs"
        self.seed = seed

    def __call__(
        self, task: str, split: str, n: int, annotator: SimulatedAnnotator
    ) -> PreferenceData:
        pairs = make_pairs(
            self.data[f"{task}-{split}-larger"],
            self.data[f"{task}-{split}-smaller"],
            n=n,
            length=self.length,
            annotator=annotator,
            rng=np.random.default_rng([self.seed, TASKS.index(task), SPLITS.index(split)]),
            obs_key=self.obs_key,
        )
        meta = {"suite": "maniskill", "split": split, "seed": self.seed}
        return PreferenceData(
            **pairs,
            task_id=np.zeros(len(pairs["label"]), dtype=np.int64),
            task_texts=(TASK_TEXTS[task],),
            task_names=(task,),
            meta=meta,
        )
