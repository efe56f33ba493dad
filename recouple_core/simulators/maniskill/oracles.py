"""Scripted end-effector oracles for the two-cube tasks, and their rollouts.

The paper trained SAC policies on the larger and smaller versions of each task; any oracle that
reliably manipulates the intended cube will do (docs/benchmarks.md §1). These are phase machines on
privileged simulator state (TCP pose, target cube pose, goal), acting through
``pd_ee_delta_pose``: a proportional servo on the TCP position, a yaw servo that keeps the
gripper pointing down, and the gripper command.

- pick: above the cube, descend, close, carry to the goal sphere and hold it there.
- place: pick, lift, carry over the bin turning the cube square to its walls, lower it in, open.
- push: behind the cube (−x side) at table height with a closed gripper, push to x = 0.2.
- pull: beyond the cube (+x side), descend, pull back to x = −0.25.

Measured success (quick profile, seed 0: per task and target 125 episodes in the training
colours, 25 colour-swapped): 100% everywhere except place with the larger cube, 99% (training
colours) and 96% (swapped). The other cube met the success test in 1 of the 1200 episodes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

POS_SCALE = 0.1  # metres of target offset per unit action (Panda's pd_ee_delta_pose)
ROT_SCALE = 0.1  # radians per unit action
POS_GAIN = 1.5
ROT_GAIN = 2.0
MAX_STEP = 0.5  # largest position action (norm), i.e. 5 cm of target offset
DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # wxyz: gripper pointing down, yaw 0
OPEN, CLOSED = 1.0, -1.0
LIFT_Z = 0.1
MIN_TCP_Z = 0.02  # the fingertips touch the table below this


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def _rotvec(q: np.ndarray) -> np.ndarray:
    """Axis-angle vector of a unit quaternion (wxyz), angle in [0, π]."""
    q = q if q[0] >= 0 else -q
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-9:
        return np.zeros(3)
    return 2.0 * np.arctan2(s, q[0]) * q[1:] / s


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def yaw_of(q: np.ndarray) -> float:
    """Yaw (rotation about world z) of a cube's quaternion, wxyz."""
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def tcp_yaw(q: np.ndarray) -> float:
    """Yaw of a downward-pointing TCP, relative to :data:`DOWN`."""
    r = _quat_mul(q, _conj(DOWN))
    return float(2 * np.arctan2(r[3], r[0]))


def nearest_face_yaw(face_yaw: float, current: float) -> float:
    """The yaw ``face_yaw + k·π/2`` closest to ``current`` (a cube looks the same every 90°)."""
    return current + _wrap(4 * (face_yaw - current)) / 4


@dataclass(frozen=True)
class View:
    """Privileged simulator state one step needs, as numpy (one environment)."""

    tcp_p: np.ndarray
    tcp_q: np.ndarray
    cube_p: np.ndarray
    cube_q: np.ndarray
    half: float
    goal: np.ndarray


def read_view(env: Any) -> View:
    """Read a :class:`View` from an (unwrapped) two-cube environment."""
    tcp = env.agent.tcp.pose
    cube = env.target_cube.pose
    return View(
        tcp_p=tcp.p[0].cpu().numpy().astype(float),
        tcp_q=tcp.q[0].cpu().numpy().astype(float),
        cube_p=cube.p[0].cpu().numpy().astype(float),
        cube_q=cube.q[0].cpu().numpy().astype(float),
        half=float(env._half_sizes[env.target_index]),
        goal=env._goal_p[0].cpu().numpy().astype(float),
    )


def servo(view: View, target: np.ndarray, yaw: float, grip: float) -> np.ndarray:
    """The 7-d normalised action that moves the TCP toward ``target`` at yaw ``yaw``."""
    dpos = POS_GAIN * (target - view.tcp_p) / POS_SCALE
    # Near the edge of the workspace the controller's IK gives up on far targets: keep the
    # commanded offset short.
    dpos *= min(1.0, MAX_STEP / max(float(np.linalg.norm(dpos)), 1e-9))
    q_des = _quat_mul(np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]), DOWN)
    # Measured: a positive rotation action turns the TCP the negative way about the world axis.
    rot_err = _rotvec(_quat_mul(q_des, _conj(view.tcp_q)))
    drot = np.clip(-ROT_GAIN * rot_err / ROT_SCALE, -1.0, 1.0)
    return np.concatenate([dpos, drot, [grip]]).astype(np.float32)


class ScriptedOracle:
    """Phase machine for one task; call :meth:`reset` at each episode start.

    Args:
        task: ``"pick"``, ``"place"``, ``"push"`` or ``"pull"``.
    """

    def __init__(self, task: str) -> None:
        if task not in ("pick", "place", "push", "pull"):
            raise ValueError(f"unknown task {task!r}")
        self.task = task
        self.phase = 0
        self.timer = 0
        self.yaw = 0.0

    def reset(self) -> None:
        """Start a new episode."""
        self.phase = 0
        self.timer = 0
        self.yaw = 0.0

    def act(self, env: Any) -> np.ndarray:
        """The next action for the (unwrapped) environment ``env``."""
        view = read_view(env)
        if self.task in ("pick", "place"):
            return self._grasp_task(view)
        return self._line_task(view, sign=1.0 if self.task == "push" else -1.0)

    def _advance(self, done: bool | np.bool_) -> None:
        if done:
            self.phase += 1
            self.timer = 0
        else:
            self.timer += 1

    def _grasp_task(self, v: View) -> np.ndarray:
        if self.phase == 0:  # above the cube, fingers along two opposite faces
            self.yaw = nearest_face_yaw(yaw_of(v.cube_q), tcp_yaw(v.tcp_q))
            target = np.array([*v.cube_p[:2], v.half + 0.06])
            self._advance(np.linalg.norm(target - v.tcp_p) < 0.015 or self.timer > 15)
            return servo(v, target, self.yaw, OPEN)
        if self.phase == 1:  # descend around the cube
            # Just above the centre: the fingertips then clear the bin walls when the cube goes
            # in, and the cube does not tilt in the grasp (it does when held 13 mm up).
            target = np.array([*v.cube_p[:2], max(2 * v.half - 0.022, MIN_TCP_Z)])
            self._advance(abs(target[2] - v.tcp_p[2]) < 0.006 or self.timer > 10)
            return servo(v, target, self.yaw, OPEN)
        if self.phase == 2:  # close
            self._advance(self.timer >= 3)
            return servo(v, v.tcp_p.copy(), self.yaw, CLOSED)
        if self.task == "pick":
            return servo(v, v.goal, self.yaw, CLOSED)
        return self._place(v)

    def _place(self, v: View) -> np.ndarray:
        # Turn the gripper until the held cube (not the gripper: it slips) is square to the bin.
        self.yaw = tcp_yaw(v.tcp_q) - _wrap(4 * yaw_of(v.cube_q)) / 4
        if self.phase == 3:  # lift clear of the other cube and the bin walls
            target = np.array([*v.tcp_p[:2], LIFT_Z])
            self._advance(v.tcp_p[2] > LIFT_Z - 0.03)
            return servo(v, target, self.yaw, CLOSED)
        if self.phase == 4:  # over the bin at lift height, cube faces square to its walls
            target = np.array([*v.goal[:2], LIFT_Z]) + (v.tcp_p - v.cube_p) * [1, 1, 0]
            err = np.linalg.norm(v.cube_p[:2] - v.goal[:2])
            self._advance(err < 0.008 or self.timer > 20)
            return servo(v, target, self.yaw, CLOSED)
        if self.phase == 5:  # lower the cube into the bin, just above its floor
            drop_z = v.goal[2] + v.half + 0.004
            target = np.array([*v.goal[:2], drop_z]) + (v.tcp_p - v.cube_p) * [1, 1, 0]
            square = abs(_wrap(4 * yaw_of(v.cube_q))) / 4 < 0.05
            centred = np.linalg.norm(v.cube_p[:2] - v.goal[:2]) < 0.004
            low = v.cube_p[2] < drop_z + 0.005
            self._advance((low and square and centred) or self.timer > 15)
            return servo(v, target, self.yaw, CLOSED)
        return servo(v, v.tcp_p + np.array([0.0, 0.0, 0.01]), self.yaw, OPEN)

    def _line_task(self, v: View, sign: float) -> np.ndarray:
        """Push (sign +1) or pull (sign −1) the cube along x to the goal line."""
        z = max(v.half, MIN_TCP_Z)
        behind = v.cube_p[0] - sign * (v.half + 0.025)
        if self.phase == 0:  # above the contact side, gripper closed
            self.yaw = nearest_face_yaw(yaw_of(v.cube_q), tcp_yaw(v.tcp_q))
            target = np.array([behind, v.cube_p[1], 2 * v.half + 0.04])
            self._advance(np.linalg.norm(target[:2] - v.tcp_p[:2]) < 0.01 or self.timer > 15)
            return servo(v, target, self.yaw, CLOSED)
        if self.phase == 1:  # down to table height beside the cube
            target = np.array([behind, v.cube_p[1], z])
            self._advance(abs(target[2] - v.tcp_p[2]) < 0.006 or self.timer > 10)
            return servo(v, target, self.yaw, CLOSED)
        # Push in steps that shrink as the cube nears the line, so that it does not slide past.
        remaining = sign * (v.goal[0] - v.cube_p[0])
        advance = sign * float(np.clip(0.6 * (remaining - 0.01), 0.0, 0.025))
        target = np.array([v.tcp_p[0] + advance, v.cube_p[1], z])
        return servo(v, target, nearest_face_yaw(yaw_of(v.cube_q), self.yaw), CLOSED)


@dataclass(frozen=True)
class Episode:
    """One oracle rollout.

    Attributes:
        obs: (T + 1, 52) float32 states.
        actions: (T, 7) float32.
        images: (T + 1, S, S, 3) uint8 camera frames (S = ``make_env``'s image size), or None.
        states: (T + 1, k) float32 flattened simulator states (``env.get_state()``: actor and
            articulation poses and velocities), or None; :func:`render_states` re-renders them.
        success: The target cube met the task's success test at the last step.
        other_success: The other cube did.
    """

    obs: np.ndarray
    actions: np.ndarray
    images: np.ndarray | None
    success: bool
    other_success: bool
    states: np.ndarray | None = None


def rollout(
    env: Any, oracle: ScriptedOracle, seed: int, steps: int, *, record_states: bool = False
) -> Episode:
    """Run the oracle for ``steps`` steps from ``env.reset(seed=seed)``.

    ``env`` is a gymnasium-made two-cube environment with ``obs_mode`` "state" or "rgb"
    (then both the state and the frames are recorded). ``record_states`` also records the
    simulator state at every observation (:attr:`Episode.states`).
    """
    obs, _ = env.reset(seed=seed)
    oracle.reset()
    states, frames, actions = [_state(obs)], [_frame(obs)], []
    sim_states = [_sim_state(env)] if record_states else []
    info: dict[str, Any] = {}
    for _ in range(steps):
        action = oracle.act(env.unwrapped)
        obs, _, _, _, info = env.step(action)
        actions.append(action)
        states.append(_state(obs))
        frames.append(_frame(obs))
        if record_states:
            sim_states.append(_sim_state(env))
    images = None if frames[0] is None else np.stack(frames)  # type: ignore[arg-type]
    return Episode(
        obs=np.stack(states).astype(np.float32),
        actions=np.stack(actions).astype(np.float32),
        images=images,
        success=bool(info["success"][0]),
        other_success=bool(info["other_success"][0]),
        states=np.stack(sim_states) if record_states else None,
    )


def _sim_state(env: Any) -> np.ndarray:
    """The flattened simulator state of the (single) environment, float32."""
    return np.asarray(env.unwrapped.get_state()[0].cpu().numpy(), dtype=np.float32)


def _state(obs: Any) -> np.ndarray:
    if not isinstance(obs, dict):
        return np.asarray(obs[0].cpu().numpy())
    agent, extra = obs["agent"], obs["extra"]
    parts = [agent["qpos"], agent["qvel"], extra["tcp_pose"], extra["goal_pos"], extra["cubes"]]
    return np.concatenate([p[0].cpu().numpy() for p in parts])


def _frame(obs: Any) -> np.ndarray | None:
    if not isinstance(obs, dict):
        return None
    return np.asarray(obs["sensor_data"]["base_camera"]["rgb"][0].cpu().numpy(), dtype=np.uint8)


def make_env(
    task: str,
    target: str = "larger",
    *,
    swap_colors: bool = False,
    obs_mode: str = "state",
    shuffle: str = "episode",
    episode_steps: int = 50,
    image_size: int = 128,
) -> Any:
    """One CPU-simulated two-cube environment (imports ManiSkill and registers the tasks).

    Args:
        task: ``"pick"``, ``"place"``, ``"push"`` or ``"pull"``.
        target: ``"larger"`` or ``"smaller"``.
        swap_colors: The colour-swapped (OOD) variant.
        obs_mode: ``"state"`` (52-d vectors) or ``"image"`` (camera frames plus the state).
        shuffle: ``"episode"`` or ``"step"`` (how often the cube order in the state changes).
        episode_steps: Time limit of an episode.
        image_size: Height and width of the camera frames in pixels (``"image"`` only).
    """
    import gymnasium as gym

    from recouple_core.simulators.maniskill import envs

    if obs_mode not in ("state", "image"):
        raise ValueError(f"obs_mode must be 'state' or 'image', got {obs_mode!r}")
    if image_size < 16:
        raise ValueError(f"image_size must be at least 16 pixels, got {image_size}")
    camera: dict[str, Any] = {"sensor_configs": {"width": image_size, "height": image_size}}
    return gym.make(
        envs.env_id(task, target, swap_colors=swap_colors),
        obs_mode="rgb" if obs_mode == "image" else "state",
        sim_backend="physx_cpu",
        num_envs=1,
        shuffle=shuffle,
        max_episode_steps=episode_steps,
        **(camera if obs_mode == "image" else {}),
    )


def measure_oracle_success(
    task: str,
    target: str = "larger",
    *,
    swap_colors: bool = False,
    episodes: int = 20,
    seed: int = 0,
) -> float:
    """Share of 50-step oracle rollouts whose target cube passes the task's success test.

    Episodes use the seeds ``seed``, ``seed + 1``, ... ``seed + episodes - 1``.
    """
    env = make_env(task, target, swap_colors=swap_colors)
    oracle = ScriptedOracle(task)
    try:
        wins = sum(rollout(env, oracle, seed + i, 50).success for i in range(episodes))
    finally:
        env.close()
    return wins / episodes
