"""The four two-cube Panda tabletop tasks of docs/benchmarks.md §1 as ManiSkill environments.

This module imports ManiSkill and SAPIEN at the top and registers its environments on import;
the rest of the package imports it lazily (:func:`recouple_core.simulators.maniskill.make_env`),
so that ``import recouple_core`` needs numpy and torch only.

Every scene holds a Panda (control ``pd_ee_delta_pose``), a table and two cubes of half-size
0.025 (larger) and 0.015 (smaller), coloured red and blue. In training the larger cube of each
task has a fixed colour; ``swap_colors=True`` swaps the colours (the out-of-distribution split).
``target`` says which cube the success and the oracle refer to.

State observation (52 floats, in this order; :data:`STATE_LAYOUT`): Panda qpos (9), qvel (9),
TCP pose (7: position, wxyz quaternion), goal position (3), then for each cube its pose (7),
half-size (1) and RGBA (4). The cube order is shuffled at every episode start, or at every
step with ``shuffle="step"``.

Cubes start flat on the table with a random yaw, xy in [-0.1, 0.1]², at least 0.1 apart and at
least 0.07 apart in y (so that a pushed or pulled cube does not run into the other one).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import sapien
import torch
from mani_skill.envs.tasks.tabletop.pick_cube import PickCubeEnv
from mani_skill.utils.building import actors
from mani_skill.utils.registration import register_env
from mani_skill.utils.scene_builder.table import TableSceneBuilder
from mani_skill.utils.structs.pose import Pose

LARGER_HALF_SIZE = 0.025
SMALLER_HALF_SIZE = 0.015
RED = (1.0, 0.0, 0.0, 1.0)
BLUE = (0.0, 0.0, 1.0, 1.0)
EPISODE_STEPS = 50
STATE_LAYOUT: dict[str, slice] = {
    "qpos": slice(0, 9),
    "qvel": slice(9, 18),
    "tcp_pose": slice(18, 25),
    "goal_pos": slice(25, 28),
    "cube0_pose": slice(28, 35),
    "cube0_half_size": slice(35, 36),
    "cube0_rgba": slice(36, 40),
    "cube1_pose": slice(40, 47),
    "cube1_half_size": slice(47, 48),
    "cube1_rgba": slice(48, 52),
}
BIN_CENTER = (0.18, 0.0)
BIN_INNER_HALF = 0.03
BIN_WALL = 0.005
BIN_WALL_HEIGHT = 0.02
MIN_CUBE_DISTANCE = 0.1
MIN_CUBE_DY = 0.07


class TwoCubeEnv(PickCubeEnv):  # type: ignore[misc]
    """Base of the two-cube tasks: the scene, the randomisation and the 52-d state.

    Subclasses set :attr:`task`, :attr:`larger_color` and implement the goal
    (``_load_goal``, ``_sample_goal``) and the success test (``_succeeded``).

    Args:
        target: ``"larger"`` or ``"smaller"``: the cube the success test refers to.
        swap_colors: Give the larger cube the other colour (the OOD split).
        shuffle: ``"episode"`` (reshuffle the cube order at reset) or ``"step"`` (every step).
        **kwargs: Passed to ManiSkill's ``BaseEnv`` (``obs_mode``, ``sim_backend``, ...).
    """

    SUPPORTED_REWARD_MODES = ("sparse", "none")
    task: ClassVar[str] = ""
    larger_color: ClassVar[tuple[float, float, float, float]] = RED

    def __init__(
        self,
        *args: Any,
        target: str = "larger",
        swap_colors: bool = False,
        shuffle: str = "episode",
        **kwargs: Any,
    ) -> None:
        if target not in ("larger", "smaller"):
            raise ValueError(f"target must be 'larger' or 'smaller', got {target!r}")
        if shuffle not in ("episode", "step"):
            raise ValueError(f"shuffle must be 'episode' or 'step', got {shuffle!r}")
        self.target = target
        self.swap_colors = swap_colors
        self.shuffle = shuffle
        self._order_rng = np.random.default_rng(0)
        self._cube_order: np.ndarray = np.zeros(1, dtype=bool)
        super().__init__(*args, robot_uids="panda", **kwargs)

    # Scene ------------------------------------------------------------------------------------
    @property
    def cube_colors(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """RGBA of the (larger, smaller) cube in this variant."""
        other = BLUE if self.larger_color == RED else RED
        return (other, self.larger_color) if self.swap_colors else (self.larger_color, other)

    def _load_scene(self, options: dict[str, Any]) -> None:
        self.table_scene = TableSceneBuilder(self, robot_init_qpos_noise=self.robot_init_qpos_noise)
        self.table_scene.build()
        larger_rgba, smaller_rgba = self.cube_colors
        self.cubes = [
            actors.build_cube(
                self.scene,
                half_size=h,
                color=list(rgba),
                name=name,
                initial_pose=sapien.Pose(p=[0.0, 0.2 * i, h]),
            )
            for i, (h, rgba, name) in enumerate(
                [
                    (LARGER_HALF_SIZE, larger_rgba, "larger_cube"),
                    (SMALLER_HALF_SIZE, smaller_rgba, "smaller_cube"),
                ]
            )
        ]
        self._half_sizes = torch.tensor([LARGER_HALF_SIZE, SMALLER_HALF_SIZE])
        self._rgba = torch.tensor([larger_rgba, smaller_rgba])
        self._load_goal()

    # Per-task hooks: every registered task (Pick, Place, Push, Pull) overrides these three.
    def _load_goal(self) -> None:
        """Build the task's goal actor (sphere, bin or line) as ``self.goal_site``."""
        raise NotImplementedError(f"{type(self).__name__} must define its goal")

    def _sample_goal(self, b: int, rng: np.random.Generator) -> torch.Tensor:
        """(b, 3) goal positions for ``b`` resetting episodes."""
        raise NotImplementedError(f"{type(self).__name__} must sample its goal")

    def _place_goal_marker(self, goal: torch.Tensor) -> None:
        self.goal_site.set_pose(Pose.create_from_pq(goal))

    def _succeeded(self, cube_p: torch.Tensor, half_size: float) -> torch.Tensor:
        """(b,) bool: the target cube at ``cube_p`` meets the task's success test."""
        raise NotImplementedError(f"{type(self).__name__} must define success")

    @property
    def target_index(self) -> int:
        """0 when the larger cube is the target, 1 for the smaller."""
        return 0 if self.target == "larger" else 1

    @property
    def target_cube(self) -> Any:
        """The ManiSkill actor of the target cube."""
        return self.cubes[self.target_index]

    # Episodes ---------------------------------------------------------------------------------
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict[str, Any]) -> None:
        b = len(env_idx)
        rng = np.random.default_rng(int(self._episode_seed[0]))
        self._order_rng = rng
        with torch.device(self.device):
            self.table_scene.initialize(env_idx)
            xy = torch.tensor(np.stack([_sample_cube_xy(rng) for _ in range(b)]))
            for i, cube in enumerate(self.cubes):
                half = float(self._half_sizes[i])
                xyz = torch.cat([xy[:, i], torch.full((b, 1), half, dtype=xy.dtype)], dim=1)
                yaw = torch.tensor(rng.uniform(-np.pi, np.pi, size=b))
                q = torch.stack([torch.cos(yaw / 2), 0 * yaw, 0 * yaw, torch.sin(yaw / 2)], dim=1)
                cube.set_pose(Pose.create_from_pq(xyz.float(), q.float()))
            self._goal_p = self._sample_goal(b, rng).float()
            self._place_goal_marker(self._goal_p)
        self._cube_order = np.asarray(rng.random(b) < 0.5)

    # Observations -----------------------------------------------------------------------------
    def _cube_state(self) -> torch.Tensor:
        """(B, 24): per cube [pose 7, half-size 1, RGBA 4], in the current shuffled order."""
        if self.shuffle == "step":
            self._cube_order = np.asarray(self._order_rng.random(self.num_envs) < 0.5)
        parts = []
        for i, cube in enumerate(self.cubes):
            b = cube.pose.raw_pose.shape[0]
            half = self._half_sizes[i].expand(b, 1).to(cube.pose.raw_pose)
            rgba = self._rgba[i].expand(b, 4).to(cube.pose.raw_pose)
            parts.append(torch.cat([cube.pose.raw_pose, half, rgba], dim=1))
        swap = torch.as_tensor(self._cube_order, device=parts[0].device)[:, None]
        first = torch.where(swap, parts[1], parts[0])
        second = torch.where(swap, parts[0], parts[1])
        return torch.cat([first, second], dim=1)

    def _get_obs_extra(self, info: dict[str, Any]) -> dict[str, torch.Tensor]:
        return {
            "tcp_pose": self.agent.tcp.pose.raw_pose,
            "goal_pos": self._goal_p.to(self.agent.tcp.pose.raw_pose),
            "cubes": self._cube_state(),
        }

    def evaluate(self) -> dict[str, torch.Tensor]:
        """Success of the target cube, and of the other cube (``other_success``)."""
        done = [
            self._succeeded(cube.pose.p, float(self._half_sizes[i]))
            for i, cube in enumerate(self.cubes)
        ]
        return {
            "success": done[self.target_index],
            "other_success": done[1 - self.target_index],
        }


def _sample_cube_xy(rng: np.random.Generator) -> np.ndarray:
    """(2, 2) xy of the larger and smaller cube, far enough apart (module docstring)."""
    while True:
        xy = rng.uniform(-0.1, 0.1, size=(2, 2))
        apart = np.linalg.norm(xy[0] - xy[1]) >= MIN_CUBE_DISTANCE
        if apart and abs(xy[0, 1] - xy[1, 1]) >= MIN_CUBE_DY:
            return xy


class PickTwoCubeEnv(TwoCubeEnv):
    """MS-Pick: lift the target cube to a green sphere (radius 0.03) in the air."""

    task = "pick"
    larger_color = RED

    def _load_goal(self) -> None:
        # Hidden from the cameras, as PickCube's goal sphere is; the goal is in the state.
        self.goal_site = actors.build_sphere(
            self.scene,
            radius=0.03,
            color=[0, 1, 0, 1],
            name="goal_sphere",
            body_type="kinematic",
            add_collision=False,
            initial_pose=sapien.Pose(p=[0, 0, 0.2]),
        )
        self._hidden_objects.append(self.goal_site)

    def _sample_goal(self, b: int, rng: np.random.Generator) -> torch.Tensor:
        xy = rng.uniform(-0.1, 0.1, size=(b, 2))
        z = rng.uniform(0.15, 0.18, size=(b, 1))
        return torch.tensor(np.concatenate([xy, z], axis=1))

    def _succeeded(self, cube_p: torch.Tensor, half_size: float) -> torch.Tensor:
        return torch.linalg.norm(self._goal_p.to(cube_p) - cube_p, dim=1) <= 0.03


class PlaceTwoCubeEnv(TwoCubeEnv):
    """MS-Place: put the target cube into a kinematic bin (inner half-length 0.03) at x = 0.18.

    The goal position is the centre of the bin's floor (its top surface).
    """

    task = "place"
    larger_color = BLUE

    def _load_goal(self) -> None:
        builder = self.scene.create_actor_builder()
        material = sapien.render.RenderMaterial(base_color=[0.6, 0.45, 0.3, 1.0])
        outer = BIN_INNER_HALF + BIN_WALL
        half_h = BIN_WALL_HEIGHT / 2 + BIN_WALL / 2
        boxes = [((0.0, 0.0, BIN_WALL / 2), (outer, outer, BIN_WALL / 2))]
        for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            offset = BIN_INNER_HALF + BIN_WALL / 2
            size = (BIN_WALL / 2, outer, half_h) if sx else (outer, BIN_WALL / 2, half_h)
            boxes.append(((sx * offset, sy * offset, half_h), size))
        for center, half in boxes:
            pose = sapien.Pose(p=list(center))
            builder.add_box_collision(pose=pose, half_size=list(half))
            builder.add_box_visual(pose=pose, half_size=list(half), material=material)
        builder.initial_pose = sapien.Pose(p=[*BIN_CENTER, 0.0])
        self.bin = builder.build_kinematic(name="bin")

    def _sample_goal(self, b: int, rng: np.random.Generator) -> torch.Tensor:
        return torch.tensor([[*BIN_CENTER, BIN_WALL]] * b)

    def _place_goal_marker(self, goal: torch.Tensor) -> None:
        self.bin.set_pose(Pose.create_from_pq(goal - torch.tensor([0.0, 0.0, BIN_WALL])))

    def _succeeded(self, cube_p: torch.Tensor, half_size: float) -> torch.Tensor:
        return torch.linalg.norm(self._goal_p.to(cube_p) - cube_p, dim=1) <= 0.03


class _LineTwoCubeEnv(TwoCubeEnv):
    """A cube moved along x on the table to a green line at ``line_x`` (success within 0.04)."""

    line_x: ClassVar[float] = 0.0

    def _load_goal(self) -> None:
        self.goal_site = actors.build_box(
            self.scene,
            half_sizes=[0.005, 0.3, 1e-4],
            color=[0, 1, 0, 1],
            name="goal_line",
            body_type="kinematic",
            add_collision=False,
            initial_pose=sapien.Pose(p=[self.line_x, 0, 1e-4]),
        )

    def _sample_goal(self, b: int, rng: np.random.Generator) -> torch.Tensor:
        return torch.tensor([[self.line_x, 0.0, 1e-4]] * b)

    def _succeeded(self, cube_p: torch.Tensor, half_size: float) -> torch.Tensor:
        near = torch.abs(cube_p[:, 0] - self.line_x) < 0.04
        return near & (cube_p[:, 2] < half_size + 5e-3)


class PushTwoCubeEnv(_LineTwoCubeEnv):
    """MS-Push: push the target cube forward to the line x = 0.2, keeping it on the table."""

    task = "push"
    larger_color = BLUE
    line_x = 0.2


class PullTwoCubeEnv(_LineTwoCubeEnv):
    """MS-Pull: pull the target cube back to the green line x = -0.25, on the table."""

    task = "pull"
    larger_color = RED
    line_x = -0.25


TASK_CLASSES: dict[str, type[TwoCubeEnv]] = {
    cls.task: cls for cls in (PickTwoCubeEnv, PlaceTwoCubeEnv, PushTwoCubeEnv, PullTwoCubeEnv)
}


def env_id(task: str, target: str = "larger", *, swap_colors: bool = False) -> str:
    """The registered id, e.g. ``MS-Pick-Larger-v1`` or ``MS-Place-Smaller-OOD-v1``."""
    ood = "-OOD" if swap_colors else ""
    return f"MS-{task.capitalize()}-{target.capitalize()}{ood}-v1"


for _task, _cls in TASK_CLASSES.items():
    for _target in ("larger", "smaller"):
        for _swap in (False, True):
            register_env(
                env_id(_task, _target, swap_colors=_swap),
                max_episode_steps=EPISODE_STEPS,
                target=_target,
                swap_colors=_swap,
                control_mode="pd_ee_delta_pose",
            )(_cls)
