"""Meta-World task table and the per-step feature decomposition of the v2 reward.

docs/benchmarks.md §2 fixes four tasks, their instructions, and for each an ordered list of
weighted, gated features F_j with ``reward == Σ_j F_j``. The features here are computed from the
very terms that Meta-World 3's ``sawyer_*_v3.py`` use in ``compute_reward``
(``reward_function_version="v2"``): ``tolerance`` in-place terms, ``_gripper_caging_reward`` and
``hamacher_product``, evaluated on the same observation and action the environment scored. When
the object is within the target radius the reward is the success bonus S = 10 and every other
feature is zero.

Measured on real rollouts of all four tasks, ``Σ_j F_j`` matches the environment's reward to
within 1e-6: the features are float64, while the environment's gripper term inherits float32 from
the float32 action, so its sum is rounded to float32 (about 5e-7 at a reward of 5). No task has
a term that the features miss.

Simulator modules are imported lazily so that importing this module needs numpy only.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

TARGET_RADIUS = 0.05
"""Radius of the success bonus in every task's v2 reward (``_TARGET_RADIUS``)."""
SUCCESS_BONUS = 10.0
WALL_Y = 0.75
"""The object has passed the wall when its y coordinate exceeds this."""

RATIONALE_TEXTS: Mapping[str, str] = {
    "G": "maintains firm grip on puck",
    "T": "makes contact with puck sooner",
    "G_T": "pushes more decisively after making contact",
    "I_goal_T": "pushes puck closer to goal",
    "I_mid_T": "pushes puck toward waypoint",
    "T_PW": "guides puck past wall",
    "I_goal_T_PW": "pushes puck toward goal after clearing wall",
    "H_GG": "keeps firm grip while moving puck toward goal",
    "H_GM": "keeps firm grip while moving puck toward waypoint",
    "L": "lifts puck cleanly",
    "I_goal_L": "carries puck toward goal while lifted",
    "I_mid_L_noPW": "carries puck toward waypoint while lifted",
    "L_PW": "clears wall with puck lifted",
    "I_goal_L_PW": "carries puck toward goal after clearing wall",
    "S": "finishes at goal spot",
}
"""Rationale text of every feature code (docs/benchmarks.md §2)."""

FeatureFn = Callable[[Any, np.ndarray, np.ndarray], dict[str, float]]


@dataclass(frozen=True)
class TaskSpec:
    """One Meta-World task of the suite.

    Args:
        name: Short name ("push", "push-wall", "pick-place", "pick-place-wall").
        env_name: Meta-World 3 environment name (``push-v3``, ...).
        text: The task instruction embedded by the language model.
        sibling: Short name of the sibling task whose expert gives the "sibling" trajectories.
        policy_class: Name of the scripted expert in ``metaworld.policies``.
        feature_codes: Feature codes in the table's order; the last is always "S".
    """

    name: str
    env_name: str
    text: str
    sibling: str
    policy_class: str
    feature_codes: tuple[str, ...]

    @property
    def rationale_texts(self) -> dict[str, str]:
        """Feature code -> rationale text, in this task's feature order."""
        return {code: RATIONALE_TEXTS[code] for code in self.feature_codes}


TASKS: Mapping[str, TaskSpec] = {
    spec.name: spec
    for spec in (
        TaskSpec(
            "push",
            "push-v3",
            "make contact and push puck to goal",
            "push-wall",
            "SawyerPushV3Policy",
            ("G", "T", "G_T", "I_goal_T", "S"),
        ),
        TaskSpec(
            "push-wall",
            "push-wall-v3",
            "make contact, bypass wall via waypoint, and push puck to goal",
            "push",
            "SawyerPushWallV3Policy",
            ("G", "T", "I_mid_T", "T_PW", "I_goal_T_PW", "S"),
        ),
        TaskSpec(
            "pick-place",
            "pick-place-v3",
            "pick up puck, lift it, and place it on goal",
            "pick-place-wall",
            "SawyerPickPlaceV3Policy",
            ("H_GG", "L", "I_goal_L", "S"),
        ),
        TaskSpec(
            "pick-place-wall",
            "pick-place-wall-v3",
            "pick up puck, use waypoint to bypass wall, and place it on goal",
            "pick-place",
            "SawyerPickPlaceWallV3Policy",
            ("H_GM", "L", "I_mid_L_noPW", "L_PW", "I_goal_L_PW", "S"),
        ),
    )
}
"""The suite's tasks in docs/benchmarks.md order."""
TRAIN_TASKS = ("push", "push-wall", "pick-place-wall")
NOVEL_TASK = "pick-place"


def task_spec(task: str) -> TaskSpec:
    """The spec of a short task name.

    Raises:
        ValueError: If ``task`` is not one of the four suite tasks.
    """
    if task not in TASKS:
        raise ValueError(f"unknown Meta-World task {task!r}; expected one of {sorted(TASKS)}")
    return TASKS[task]


def _tolerance(x: float, margin: float) -> float:
    from metaworld.utils import reward_utils

    return float(
        reward_utils.tolerance(x, bounds=(0, TARGET_RADIUS), margin=margin, sigmoid="long_tail")
    )


def _hamacher(a: float, b: float) -> float:
    from metaworld.utils import reward_utils

    return float(reward_utils.hamacher_product(a, b))


def _grasp(env: Any, action: np.ndarray, obj: np.ndarray, high_density: bool) -> float:
    return float(
        env._gripper_caging_reward(
            action,
            obj,
            object_reach_radius=0.01,
            obj_radius=0.015,
            pad_success_thresh=0.05,
            xz_thresh=0.005,
            high_density=high_density,
        )
    )


def _in_place(env: Any, obj: np.ndarray, point: np.ndarray, scale: np.ndarray) -> float:
    dist = float(np.linalg.norm((obj - point) * scale))
    dist_init = float(np.linalg.norm((env.obj_init_pos - point) * scale))
    return _tolerance(dist, dist_init)


def _contact(env: Any, obs: np.ndarray, lift: float | None) -> bool:
    """The gate of the shaped terms: tcp at the object, gripper open, and lifted if asked."""
    obj = obs[4:7]
    near = float(np.linalg.norm(obj - env.tcp_center)) < 0.02 and obs[3] > 0
    if lift is None:
        return bool(near)
    return bool(near and obj[2] - lift > env.obj_init_pos[2])


def _push(env: Any, obs: np.ndarray, action: np.ndarray) -> dict[str, float]:
    obj, target = obs[4:7], env._target_pos
    grasp = _grasp(env, action, obj, high_density=True)
    in_place = _in_place(env, obj, target, np.ones(3))
    touch = float(_contact(env, obs, lift=None))
    return {
        "G": 2.0 * grasp,
        "T": touch,
        "G_T": 2.0 * touch * grasp,
        "I_goal_T": 5.0 * touch * in_place,
    }


def _push_wall(env: Any, obs: np.ndarray, action: np.ndarray) -> dict[str, float]:
    obj, target = obs[4:7], env._target_pos
    midpoint = np.array([-0.05, 0.77, obj[2]])
    grasp = _grasp(env, action, obj, high_density=True)
    in_mid = _in_place(env, obj, midpoint, np.array([3.0, 1.0, 1.0]))
    in_goal = _in_place(env, obj, target, np.ones(3))
    touch = float(_contact(env, obs, lift=None))
    past = float(obj[1] > WALL_Y)
    return {
        "G": 2.0 * grasp,
        "T": touch,
        "I_mid_T": 4.0 * touch * (1.0 - past) * in_mid,
        "T_PW": 4.0 * touch * past,
        "I_goal_T_PW": 3.0 * touch * past * in_goal,
    }


def _pick_place(env: Any, obs: np.ndarray, action: np.ndarray) -> dict[str, float]:
    obj, target = obs[4:7], env._target_pos
    grasp = float(env._gripper_caging_reward(action, obj))
    in_place = _in_place(env, obj, target, np.ones(3))
    lift = float(_contact(env, obs, lift=0.01))
    return {
        "H_GG": _hamacher(grasp, in_place),
        "L": lift,
        "I_goal_L": 5.0 * lift * in_place,
    }


def _pick_place_wall(env: Any, obs: np.ndarray, action: np.ndarray) -> dict[str, float]:
    obj, target = obs[4:7], env._target_pos
    midpoint = np.array([target[0], 0.77, 0.25])
    grasp = _grasp(env, action, obj, high_density=False)
    in_mid = _in_place(env, obj, midpoint, np.array([1.0, 1.0, 3.0]))
    in_goal = _in_place(env, obj, target, np.ones(3))
    lift = float(_contact(env, obs, lift=0.015))
    past = float(obj[1] > WALL_Y)
    return {
        "H_GM": _hamacher(grasp, in_mid),
        "L": lift,
        "I_mid_L_noPW": 4.0 * lift * (1.0 - past) * in_mid,
        "L_PW": 4.0 * lift * past,
        "I_goal_L_PW": 3.0 * lift * past * in_goal,
    }


_FEATURE_FNS: Mapping[str, FeatureFn] = {
    "push": _push,
    "push-wall": _push_wall,
    "pick-place": _pick_place,
    "pick-place-wall": _pick_place_wall,
}


def step_features(task: str, env: Any, obs: np.ndarray, action: np.ndarray) -> dict[str, float]:
    """The features F_j of one step, whose sum is that step's v2 reward.

    Args:
        task: Short task name.
        env: The unwrapped Meta-World environment, right after ``step(action)``.
        obs: (39,) the full (goal-visible, clipped) observation that ``step`` returned.
        action: (4,) the action passed to ``step``.

    Returns:
        Feature code -> value, in the task's feature order (S last).
    """
    spec = task_spec(task)
    obj = obs[4:7]
    done = float(np.linalg.norm(obj - env._target_pos)) < TARGET_RADIUS
    if done:
        return {code: (SUCCESS_BONUS if code == "S" else 0.0) for code in spec.feature_codes}
    values = _FEATURE_FNS[task](env, obs, action)
    values["S"] = 0.0
    return {code: values[code] for code in spec.feature_codes}
