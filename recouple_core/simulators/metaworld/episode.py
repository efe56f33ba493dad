"""Rolling out one Meta-World episode with a chosen behaviour policy, and re-rendering it.

Policies (docs/benchmarks.md §2):

- ``expert``: the task's scripted expert (``metaworld.policies``), plus Gaussian action noise.
- ``random``: actions uniform in [-1, 1]^4 (``noise`` is ignored).
- ``other-init``: the expert acting for a different random initialisation of the same task. A
  twin environment, reset from a seed derived from ``seed``, runs the expert in closed loop; the
  expert's actions are applied to this episode's environment step by step.
- ``sibling``: the sibling task's expert (push <-> push-wall, pick-place <-> pick-place-wall)
  acting in closed loop on this task's observations.

The experts see the full observation (goal visible); the stored observations have the goal slots
(36:39) zeroed. Actions are clipped to [-1, 1] after the noise. An episode ends after
``max_steps`` steps or 25 steps after the first step with ``info["success"]``.

Stored states, one row per step, the state in which ``obs[t]`` was observed:
``qpos (16) | qvel (15) | mocap_pos (3) | mocap_quat (4) | goal site position (3)``, 41 float64
values, enough to re-render the frame.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from recouple_core.simulators.metaworld.tasks import step_features, task_spec

POLICIES = ("expert", "random", "other-init", "sibling")
ACT_DIM = 4
GOAL_SLICE = slice(36, 39)
STEPS_AFTER_SUCCESS = 25
MAX_STEPS = 500


@dataclass(frozen=True)
class Episode:
    """One rollout.

    Args:
        task: Short task name.
        policy: The behaviour policy's category (one of ``POLICIES``).
        noise: Standard deviation of the Gaussian action noise.
        seed: The seed that determines the initialisation and the noise.
        obs: (T, 39) float32 observations before each action, goal slots zeroed.
        actions: (T, 4) float32 actions in [-1, 1].
        rewards: (T,) float64 environment (v2) rewards.
        features: Feature code -> (T,) float64 per-step values; they sum to ``rewards``.
        success: Whether ``info["success"]`` was reached.
        states: (T, 41) float64 simulator states at each ``obs`` row, or (0, 41) if not recorded.
    """

    task: str
    policy: str
    noise: float
    seed: int
    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    features: dict[str, np.ndarray]
    success: bool
    states: np.ndarray = field(default_factory=lambda: np.zeros((0, 41)))

    def __len__(self) -> int:
        return len(self.rewards)


def make_env(task: str, seed: int) -> Any:
    """A goal-visible Meta-World 3 environment of ``task`` whose resets are seeded by ``seed``.

    Every ``reset`` draws a fresh initialisation (object and goal) from the seeded generator.
    """
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    env = ALL_V3_ENVIRONMENTS[task_spec(task).env_name]()
    env._partially_observable = False
    if "sawyer_observation_space" in env.__dict__:
        del env.sawyer_observation_space  # cached with the goal hidden
    env._freeze_rand_vec = False
    env.seeded_rand_vec = True
    env._set_task_called = True
    reseed(env, seed)
    return env


def reseed(env: Any, seed: int) -> None:
    """Re-seed an environment so that its next reset is that of a fresh ``make_env(task, seed)``."""
    env.seed(int(seed))


def make_expert(task: str) -> Any:
    """The scripted expert of ``task``."""
    from metaworld import policies

    return getattr(policies, task_spec(task).policy_class)()


def _derived_seed(seed: int, stream: int) -> int:
    return int(np.random.SeedSequence([seed, stream]).generate_state(1)[0])


@contextmanager
def _quiet() -> Iterator[None]:
    # The experts warn on every step whose proportional response exceeds the action bounds.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Constant\\(s\\) may be too high")
        yield


def sim_state(env: Any) -> np.ndarray:
    """(41,) float64 state of the environment (layout in the module docstring)."""
    data = env.data
    goal = env.model.site("goal").pos
    return np.concatenate(
        [data.qpos, data.qvel, data.mocap_pos.ravel(), data.mocap_quat.ravel(), goal]
    ).astype(np.float64)


class EnvPool:
    """Environments and experts kept across episodes (building an environment costs ~0.1 s).

    One pool per process; ``close`` releases the simulators.
    """

    def __init__(self) -> None:
        self._envs: dict[tuple[str, str], Any] = {}
        self._experts: dict[str, Any] = {}

    def env(self, task: str, role: str, seed: int) -> Any:
        """The pool's ``role`` ("main" or "twin") environment of ``task``, re-seeded by ``seed``."""
        key = (task, role)
        env = self._envs.get(key)
        if env is not None and env._did_see_sim_exception:
            # Meta-World's instability flag is sticky: that simulator is unusable from now on.
            env.close()
            env = None
        if env is None:
            env = self._envs[key] = make_env(task, seed)
        else:
            reseed(env, seed)
        return env

    def expert(self, task: str) -> Any:
        """The (stateless) scripted expert of ``task``."""
        if task not in self._experts:
            self._experts[task] = make_expert(task)
        return self._experts[task]

    def close(self) -> None:
        """Close every environment of the pool."""
        for env in self._envs.values():
            env.close()
        self._envs.clear()

    def collect(
        self,
        task: str,
        *,
        policy: str,
        noise: float,
        seed: int,
        record_states: bool,
        max_steps: int,
    ) -> Episode:
        """Roll out one episode with this pool's environments (see :func:`collect_episode`)."""
        _check_args(task, policy, noise, max_steps)
        env = self.env(task, "main", seed)
        obs, _ = env.reset()
        actor = self._actor(task, policy, noise, seed)
        rec = _Recorder(task)
        first_success: int | None = None
        with _quiet():
            for t in range(max_steps):
                action = actor.act(obs)
                state = sim_state(env) if record_states else None
                next_obs, reward, _, _, info = env.step(action)
                actor.observe(action)
                rec.add(env, obs, action, float(reward), next_obs, state)
                obs = next_obs
                if first_success is None and info["success"]:
                    first_success = t
                if first_success is not None and t - first_success >= STEPS_AFTER_SUCCESS:
                    break
        return rec.episode(policy, noise, seed, success=first_success is not None)

    def _actor(self, task: str, policy: str, noise: float, seed: int) -> _Actor:
        twin = None
        if policy == "other-init":
            twin = self.env(task, "twin", _derived_seed(seed, 2))
        expert = self.expert(task_spec(task).sibling if policy == "sibling" else task)
        rng = np.random.default_rng(_derived_seed(seed, 1))
        return _Actor(expert if policy != "random" else None, noise, rng, twin)


class _Actor:
    """Chooses the actions: uniform (no expert), or the expert on this or the twin's scene."""

    def __init__(self, expert: Any, noise: float, rng: np.random.Generator, twin: Any) -> None:
        self.expert = expert
        self.noise = noise
        self.rng = rng
        self.twin = twin
        self.twin_obs = twin.reset()[0] if twin is not None else None

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.expert is None:
            action = self.rng.uniform(-1.0, 1.0, ACT_DIM)
        else:
            action = self.expert.get_action(obs if self.twin is None else self.twin_obs)
            if self.noise > 0:
                action = action + self.rng.normal(0.0, self.noise, ACT_DIM)
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def observe(self, action: np.ndarray) -> None:
        # The twin scene follows the actions actually taken, so its expert stays in closed loop.
        if self.twin is not None:
            self.twin_obs = self.twin.step(action)[0]


class _Recorder:
    def __init__(self, task: str) -> None:
        self.task = task
        self.obs: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.features: dict[str, list[float]] = {c: [] for c in task_spec(task).feature_codes}
        self.states: list[np.ndarray] = []

    def add(
        self,
        env: Any,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        state: np.ndarray | None,
    ) -> None:
        self.obs.append(obs)
        self.actions.append(action)
        self.rewards.append(reward)
        if env._did_see_sim_exception:
            feats = dict.fromkeys(self.features, 0.0)  # the env scores an unstable step 0
        else:
            feats = step_features(self.task, env, next_obs, action)
        for code, value in feats.items():
            self.features[code].append(value)
        if state is not None:
            self.states.append(state)

    def episode(self, policy: str, noise: float, seed: int, *, success: bool) -> Episode:
        obs = np.asarray(self.obs, dtype=np.float32)
        obs[:, GOAL_SLICE] = 0.0
        states = np.asarray(self.states, dtype=np.float64).reshape(-1, 41)
        return Episode(
            task=self.task,
            policy=policy,
            noise=float(noise),
            seed=int(seed),
            obs=obs,
            actions=np.asarray(self.actions, dtype=np.float32),
            rewards=np.asarray(self.rewards, dtype=np.float64),
            features={c: np.asarray(v, dtype=np.float64) for c, v in self.features.items()},
            success=success,
            states=states,
        )


def _check_args(task: str, policy: str, noise: float, max_steps: int) -> None:
    task_spec(task)
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; expected one of {POLICIES}")
    if noise < 0:
        raise ValueError(f"noise must be >= 0, got {noise}")
    if not 1 <= max_steps <= MAX_STEPS:
        raise ValueError(f"max_steps must be in [1, {MAX_STEPS}], got {max_steps}")


def collect_episode(
    task: str,
    *,
    policy: str = "expert",
    noise: float = 0.0,
    seed: int,
    record_states: bool = False,
    max_steps: int = MAX_STEPS,
) -> Episode:
    """Roll out one episode of a Meta-World task.

    Args:
        task: "push", "push-wall", "pick-place" or "pick-place-wall".
        policy: "expert", "random", "other-init" or "sibling" (module docstring).
        noise: Standard deviation of Gaussian noise added to the policy's actions before
            clipping (ignored by "random").
        seed: Determines the initialisation, the noise and the other initialisation.
        record_states: Also store the simulator state of every step (for :func:`render_states`).
        max_steps: Step limit (at most 500); the episode also ends 25 steps after first success.

    Returns:
        The episode, its per-step rewards and features.

    Raises:
        ValueError: On an unknown task or policy, negative noise or ``max_steps`` out of range.

    >>> ep = collect_episode("push", seed=0, max_steps=5)  # doctest: +SKIP
    >>> ep.obs.shape, ep.actions.shape
    ((5, 39), (5, 4))
    """
    pool = EnvPool()
    try:
        return pool.collect(
            task,
            policy=policy,
            noise=noise,
            seed=seed,
            record_states=record_states,
            max_steps=max_steps,
        )
    finally:
        pool.close()


def _set_state(env: Any, state: np.ndarray) -> None:
    import mujoco

    model, data = env.model, env.data
    nq, nv, nm = model.nq, model.nv, model.nmocap
    parts = np.split(state, np.cumsum([nq, nv, 3 * nm, 4 * nm]))
    data.qpos[:], data.qvel[:] = parts[0], parts[1]
    data.mocap_pos[:] = parts[2].reshape(nm, 3)
    data.mocap_quat[:] = parts[3].reshape(nm, 4)
    model.site("goal").pos = parts[4]
    mujoco.mj_forward(model, data)


def render_frame(renderer: Any, env: Any, camera: str) -> np.ndarray:
    """One upright RGB frame of ``env``'s current state seen from ``camera``.

    Uses the fast settings of docs/environment.md (no shadows or reflections). Meta-World poses its
    corner cameras with the image's up axis pointing below the horizon (world z of -0.96, -0.87,
    -0.53, -0.87 for ``corner`` to ``corner4``), so MuJoCo draws their views upside down; a
    frame is turned by 180° whenever the camera's up axis points downwards, which leaves the
    other cameras (``behindGripper``, ``topview``, ...) as they are.

    Raises:
        ValueError: If the scene has no camera named ``camera``.
    """
    import mujoco

    cam = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cam < 0:
        raise ValueError(f"the Meta-World scene has no camera {camera!r}")
    renderer.update_scene(env.data, camera=cam)
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
    frame = renderer.render()
    upside_down = env.data.cam_xmat[cam].reshape(3, 3)[2, 1] < 0
    return frame[::-1, ::-1] if upside_down else frame


def render_states(
    task: str, states: np.ndarray, *, size: int = 128, camera: str = "corner"
) -> np.ndarray:
    """Re-render stored simulator states as RGB frames.

    Rendering uses the fast settings of docs/environment.md (no shadows, reflections or
    multisampling), frames upright whatever the camera (:func:`render_frame`).
    The OpenGL backend is the caller's choice (``MUJOCO_GL=egl`` on a headless machine).

    Args:
        task: Short task name the states come from.
        states: (T, 41) float64 rows of :attr:`Episode.states`.
        size: Frame height and width in pixels.
        camera: A camera of the Meta-World scene ("corner", "topview", "behindGripper", ...).

    Returns:
        (T, size, size, 3) uint8 frames.

    Raises:
        ValueError: If ``states`` is not a (T, 41) array.
    """
    import mujoco

    states = np.asarray(states, dtype=np.float64)
    if states.ndim != 2 or states.shape[1] != 41:
        raise ValueError(f"states must have shape (T, 41), got {states.shape}")
    env = make_env(task, 0)
    env.reset()
    env.model.vis.quality.offsamples = 0
    renderer = mujoco.Renderer(env.model, height=size, width=size)
    frames = np.empty((len(states), size, size, 3), dtype=np.uint8)
    try:
        for t, state in enumerate(states):
            _set_state(env, state)
            frames[t] = render_frame(renderer, env, camera)
    finally:
        renderer.close()
        env.close()
    return frames
