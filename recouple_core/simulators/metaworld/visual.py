"""Meta-World's visual confound variant (docs/benchmarks.md §2, "Visual confound variant").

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
zero, so it says that the task is done, not what the better segment did. (The paper's counts
4 and 5 mean that one feature present in both lists was dropped: S or G. G, the gripper caging
term, is a shaped term of both rewards, so it stays.)

What the OOD split can tell apart: the reward model sees (frame, action), and the σ = 1.0
actions are visibly noisier (quick profile: 36% of the non-preferred segments' action entries
sit at the ±1 clip against 9% / 14% of the preferred ones in Push / Push-Wall; "the segment whose
actions change less from step to step is preferred" is right on 100% of the training pairs). So
a model can be right OOD by reading the actions or the motion of the arm, without seeing the
puck's progress; a model that follows the floor is wrong on every OOD pair.

The data sizes, the collection and the cache are in :mod:`.visual_suite`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from recouple_core.dataset import PreferenceData
from recouple_core.simulators.metaworld.episode import Episode, _set_state, make_env, render_frame
from recouple_core.simulators.metaworld.pairs import segment_windows
from recouple_core.simulators.metaworld.tasks import task_spec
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

    Rendering uses docs/environment.md's fast settings (no shadows, reflections or multisampling),
    frames upright (:func:`~recouple_core.simulators.metaworld.episode.render_frame`).
    ``close`` releases the GL context and the simulator.

    Args:
        task: Short task name the states come from.
        size: Frame height and width in pixels.
        camera: A camera of the Meta-World scene.
    """

    def __init__(self, task: str, size: int, camera: str = CAMERA) -> None:
        import mujoco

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
        frames = np.empty((len(states), self.renderer.height, self.renderer.width, 3), np.uint8)
        for t, state in enumerate(states):
            _set_state(self.env, state)
            frames[t] = render_frame(self.renderer, self.env, self.camera)
        return frames

    def close(self) -> None:
        """Release the renderer and the environment."""
        self.renderer.close()
        self.env.close()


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
