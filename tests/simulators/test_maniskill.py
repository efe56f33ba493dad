"""The ManiSkill two-cube suite: tasks, state layout, shuffle, colours, oracles, pair building.

Needs ManiSkill and the software Vulkan driver (scripts/setup.sh; scripts/test.sh sources
.vendor/vulkan.env), except the pair-drawing tests at the end.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from recouple_core.dataset import PreferenceData
from recouple_core.segments import SegmentArray
from recouple_core.simulators.maniskill import (
    PARAPHRASES,
    RATIONALE,
    TASK_TEXTS,
    TASKS,
    ScriptedOracle,
    build_maniskill_suite,
    collection,
    default_annotator,
    make_env,
    make_pairs,
    rollout,
)
from recouple_core.simulators.maniskill.collection import Counts, cache_folder, collection_config
from recouple_core.simulators.maniskill.suite import Frames, _SplitDrawer
from tests.simulators.bench_cli import run_paper_table

# ManiSkill 3.0.1 calls np.isnan on torch tensors every step (NumPy 2 deprecation, not ours).
pytestmark = pytest.mark.filterwarnings("ignore:__array_wrap__ must accept:DeprecationWarning")

RED, BLUE = [1.0, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0, 1.0]
LARGER_TRAIN_COLOUR = {"pick": RED, "place": BLUE, "push": BLUE, "pull": RED}


def _larger_rgba(state: np.ndarray) -> np.ndarray:
    """RGBA of the cube whose half-size is 0.025, found by its half-size (order is shuffled)."""
    slot = 0 if np.isclose(state[35], 0.025) else 1
    return state[36:40] if slot == 0 else state[48:52]


def _larger_slot(state: np.ndarray) -> int:
    return 0 if np.isclose(state[35], 0.025) else 1


@pytest.fixture(scope="module")
def pick_env() -> Iterator[Any]:
    env = make_env("pick", "larger")
    yield env
    env.close()


@pytest.mark.sim
@pytest.mark.parametrize("task", TASKS)
def test_every_variant_builds_steps_and_colours_swap(task: str) -> None:
    for target in ("larger", "smaller"):
        for swap in (False, True):
            env = make_env(task, target, swap_colors=swap)
            try:
                obs, _ = env.reset(seed=3)
                for _ in range(2):
                    obs, _, _, _, info = env.step(np.zeros(7, dtype=np.float32))
            finally:
                env.close()
            state = obs[0].cpu().numpy()
            assert state.shape == (52,) and np.isfinite(state).all()
            np.testing.assert_allclose(sorted(state[[35, 47]]), [0.015, 0.025], atol=1e-6)
            expected = LARGER_TRAIN_COLOUR[task]
            if swap:
                expected = BLUE if expected == RED else RED
            assert _larger_rgba(state).tolist() == expected, (task, target, swap)
            assert {"success", "other_success"} <= set(info)


@pytest.mark.sim
def test_state_layout_matches_the_simulator(pick_env: Any) -> None:
    obs, _ = pick_env.reset(seed=5)
    obs, *_ = pick_env.step(np.full(7, 0.3, dtype=np.float32))
    state, env = obs[0].cpu().numpy(), pick_env.unwrapped
    np.testing.assert_allclose(state[0:9], env.agent.robot.get_qpos()[0].numpy(), atol=1e-6)
    np.testing.assert_allclose(state[9:18], env.agent.robot.get_qvel()[0].numpy(), atol=1e-6)
    np.testing.assert_allclose(state[18:25], env.agent.tcp.pose.raw_pose[0].numpy(), atol=1e-6)
    goal = state[25:28]
    assert -0.1 <= goal[0] <= 0.1 and -0.1 <= goal[1] <= 0.1 and 0.15 <= goal[2] <= 0.18
    for base in (28, 40):
        cube = env.cubes[0] if np.isclose(state[base + 7], 0.025) else env.cubes[1]
        np.testing.assert_allclose(state[base : base + 7], cube.pose.raw_pose[0].numpy(), atol=1e-6)


@pytest.mark.sim
def test_cube_order_is_shuffled_per_episode(pick_env: Any) -> None:
    slots = []
    for seed in range(12):
        obs, _ = pick_env.reset(seed=seed)
        first = _larger_slot(obs[0].cpu().numpy())
        for _ in range(3):
            obs, *_ = pick_env.step(np.zeros(7, dtype=np.float32))
            assert _larger_slot(obs[0].cpu().numpy()) == first  # fixed within the episode
        slots.append(first)
    assert set(slots) == {0, 1}


@pytest.mark.sim
def test_cube_order_is_shuffled_per_step_as_an_option() -> None:
    env = make_env("push", "larger", shuffle="step")
    try:
        obs, _ = env.reset(seed=0)
        slots = {_larger_slot(obs[0].cpu().numpy())}
        for _ in range(12):
            obs, *_ = env.step(np.zeros(7, dtype=np.float32))
            slots.add(_larger_slot(obs[0].cpu().numpy()))
    finally:
        env.close()
    assert slots == {0, 1}


@pytest.mark.sim
@pytest.mark.parametrize("task", TASKS)
def test_oracle_moves_the_intended_cube(task: str) -> None:
    for target in ("larger", "smaller"):
        env = make_env(task, target)
        oracle = ScriptedOracle(task)
        try:
            episodes = [rollout(env, oracle, seed, 50) for seed in (11, 12, 13)]
        finally:
            env.close()
        assert sum(e.success for e in episodes) >= 2, (task, target)
        assert not any(e.other_success for e in episodes), (task, target)
        assert episodes[0].obs.shape == (51, 52) and episodes[0].actions.shape == (50, 7)


@pytest.mark.sim
def test_image_observations_come_with_the_state() -> None:
    env = make_env("push", "larger", obs_mode="image", episode_steps=2)
    try:
        episode = rollout(env, ScriptedOracle("push"), seed=0, steps=2)
    finally:
        env.close()
    assert episode.images is not None
    assert episode.images.shape == (3, 128, 128, 3) and episode.images.dtype == np.uint8
    assert episode.images.std() > 10  # a rendered scene, not a blank frame
    assert episode.obs.shape == (3, 52)


@pytest.mark.sim
def test_image_size_sets_the_camera_and_is_checked() -> None:
    env = make_env("pull", "smaller", obs_mode="image", episode_steps=1, image_size=40)
    try:
        episode = rollout(env, ScriptedOracle("pull"), seed=0, steps=1)
    finally:
        env.close()
    assert episode.images is not None and episode.images.shape == (2, 40, 40, 3)
    assert episode.images.std() > 10
    with pytest.raises(ValueError, match="image_size"):
        make_env("pull", obs_mode="image", image_size=8)


@pytest.mark.sim
def test_image_suite_holds_frames_of_its_size_and_caches_per_size(tmp_path: Path) -> None:
    kw: dict[str, Any] = {
        "tasks": ["push"],
        "obs_mode": "image",
        "train_episodes": 1,
        "val_episodes": 1,
        "train_pairs": 4,
        "val_pairs": 2,
        "progress": False,
        "workers": 1,
    }
    suite = build_maniskill_suite(tmp_path, frames=Frames(32, 4), **kw)
    assert suite.train.obs_a.shape == (4, 4, 32, 32, 3) and suite.train.obs_a.dtype == np.uint8
    assert suite.train.act_a.shape == (4, 4, 7)
    assert suite.val_ood["push"].obs_b.shape == (2, 4, 32, 32, 3)
    assert suite.manifest["config"]["image_size"] == 32
    assert build_maniskill_suite(tmp_path, frames=Frames(32, 4), **kw).reused
    (folder,) = tmp_path.glob("maniskill-image-seed0-*")
    config = suite.manifest["config"]
    assert cache_folder(tmp_path, config) == folder
    assert cache_folder(tmp_path, {**config, "image_size": 48}) != folder


def _rows(arrays: np.ndarray) -> set[bytes]:
    return {row.tobytes() for row in arrays.reshape(-1, arrays.shape[-1])}


def _tiny_suite(cache: Path, profile: str = "quick") -> Any:
    return build_maniskill_suite(
        cache,
        tasks=["pick"],
        profile=profile,
        seed=1,
        train_episodes=2,
        val_episodes=1,
        train_pairs=10,
        val_pairs=4,
        progress=False,
        workers=1,
    )


@pytest.mark.sim
def test_suite_builds_end_to_end_and_reuses_its_cache(tmp_path: Path) -> None:
    suite = _tiny_suite(tmp_path)
    train = suite.train
    assert isinstance(train, PreferenceData)
    assert train.obs_a.shape == (10, 4, 52) and train.act_a.shape == (10, 4, 7)
    assert train.task_names == ("pick",) and train.task_texts == (TASK_TEXTS["pick"],)
    assert set(train.label.tolist()) == {0.0, 1.0}
    assert set(train.rationale.tolist()) == {RATIONALE}
    assert suite.val_id["pick"].n_pairs == 4 and suite.val_ood["pick"].n_pairs == 4
    folder = next(tmp_path.glob("maniskill-state-seed1-*"))
    assert (folder / "manifest.json").is_file()
    with np.load(folder / "pick-train-larger" / "00000.npz") as f:
        larger_rows = _rows(f["obs"])
    preferred = np.where(train.label[:, None, None] == 1.0, train.obs_a, train.obs_b)
    other = np.where(train.label[:, None, None] == 1.0, train.obs_b, train.obs_a)
    assert _rows(preferred) <= larger_rows
    assert not _rows(other) & larger_rows
    ood_state = suite.val_ood["pick"].obs_a[0, 0]
    assert _larger_rgba(ood_state).tolist() == BLUE
    again = _tiny_suite(tmp_path, profile="fifth")  # every profile shares the cache
    assert again.reused
    np.testing.assert_array_equal(again.train.obs_a, train.obs_a)


@pytest.mark.sim
def test_collection_does_not_depend_on_the_worker_count(tmp_path: Path) -> None:
    built = [
        build_maniskill_suite(
            tmp_path / f"workers{workers}",
            tasks=["pull"],
            train_episodes=1,
            val_episodes=1,
            train_pairs=4,
            val_pairs=2,
            progress=False,
            workers=workers,
        )
        for workers in (1, 2)
    ]
    np.testing.assert_array_equal(built[0].train.obs_a, built[1].train.obs_a)
    np.testing.assert_array_equal(built[0].val_ood["pull"].obs_b, built[1].val_ood["pull"].obs_b)


@pytest.mark.sim
def test_cache_is_shared_across_tasks_and_grows_by_chunks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(collection, "CHUNK", 2)

    def load(tasks: list[str], train: int) -> tuple[dict[str, Any], dict[str, Any], bool]:
        counts = Counts(train=train, val=1)
        config = collection_config(tasks, counts, obs_mode="state", seed=3, shuffle="episode")
        return collection.load_or_collect(tmp_path, config, counts, progress=False, workers=1)

    both, manifest, reused = load(["pick", "pull"], train=2)
    assert not reused and manifest["collection_seconds"] > 0
    (folder,) = tmp_path.glob("maniskill-state-seed3-*")
    first_chunk = folder / "pull-train-larger" / "00000.npz"
    written = first_chunk.stat().st_mtime_ns
    one, manifest, reused = load(["pull"], train=1)
    assert reused and manifest["collection_seconds"] == 0
    assert manifest["simulation_seconds"] > 0  # the time once spent on the chunks it uses
    np.testing.assert_array_equal(
        one["pull-train-larger"]["obs"], both["pull-train-larger"]["obs"][:1]
    )
    more, _, reused = load(["pull"], train=3)
    assert not reused and first_chunk.stat().st_mtime_ns == written
    assert (folder / "pull-train-larger" / "00002.npz").is_file()
    assert more["pull-train-larger"]["obs"].shape[0] == 3
    np.testing.assert_array_equal(
        more["pull-train-smaller"]["obs"][:2], both["pull-train-smaller"]["obs"]
    )
    assert len(set(more["pull-train-smaller"]["seed"].tolist())) == 3


def _fake_episodes(value: float, n: int = 3, steps: int = 10) -> dict[str, np.ndarray]:
    obs = np.full((n, steps + 1, 52), value, dtype=np.float32)
    obs[:, :, 0] = np.arange(steps + 1)  # step index, to check the windows
    obs[:, :, 2] = np.arange(n)[:, None]  # episode index
    return {"obs": obs, "actions": np.full((n, steps, 7), value, dtype=np.float32)}


def test_pairs_prefer_the_larger_segment_on_either_side() -> None:
    rng = np.random.default_rng(0)
    pairs = make_pairs(
        _fake_episodes(1.0),
        _fake_episodes(-1.0),
        n=200,
        length=4,
        annotator=default_annotator(),
        rng=rng,
    )
    label = pairs["label"]
    assert 0.35 < label.mean() < 0.65
    a_larger = pairs["obs_a"][:, 0, 1] == 1.0
    np.testing.assert_array_equal(label == 1.0, a_larger)
    np.testing.assert_array_equal(pairs["act_b"][:, 0, 0] == 1.0, ~a_larger)
    steps = pairs["obs_a"][:, :, 0]
    np.testing.assert_array_equal(np.diff(steps, axis=1), 1.0)
    assert steps.max() <= 10 and (pairs["rationale"] == RATIONALE).all()


def test_paraphrases_are_sixteen_per_task_and_used() -> None:
    for task in TASKS:
        assert len(set(PARAPHRASES[task])) == 16 and PARAPHRASES[task][0] == RATIONALE
    assert "the red cube is larger" in PARAPHRASES["pick"]
    assert "the smaller cube is not picked" in PARAPHRASES["pick"]
    pairs = make_pairs(
        _fake_episodes(1.0),
        _fake_episodes(-1.0),
        n=300,
        length=4,
        annotator=default_annotator(PARAPHRASES["push"]),
        rng=np.random.default_rng(1),
    )
    assert set(pairs["rationale"].tolist()) == set(PARAPHRASES["push"])


def test_a_tasks_pairs_do_not_depend_on_the_other_tasks() -> None:
    groups = {
        f"{task}-train-{target}": _fake_episodes(1.0 if target == "larger" else -1.0)
        for task in ("pick", "pull")
        for target in ("larger", "smaller")
    }
    alone = _SplitDrawer(groups, "state", 4, seed=3)
    after_pick = _SplitDrawer(groups, "state", 4, seed=3)
    after_pick("pick", "train", 30, default_annotator())
    first = alone("pull", "train", 30, default_annotator())
    second = after_pick("pull", "train", 30, default_annotator())
    np.testing.assert_array_equal(first.obs_a, second.obs_a)
    np.testing.assert_array_equal(first.label, second.label)


def test_whole_episode_segments_pair_distinct_episodes() -> None:
    pairs = make_pairs(
        _fake_episodes(1.0, n=4),
        _fake_episodes(-1.0, n=5),
        n=20,
        length=10,
        annotator=default_annotator(),
        rng=np.random.default_rng(2),
    )
    assert pairs["obs_a"].shape == (20, 10, 52)
    larger = np.where(pairs["label"] == 1.0, pairs["obs_a"][:, 0, 2], pairs["obs_b"][:, 0, 2])
    smaller = np.where(pairs["label"] == 1.0, pairs["obs_b"][:, 0, 2], pairs["obs_a"][:, 0, 2])
    assert len(set(zip(larger.tolist(), smaller.tolist(), strict=True))) == 20
    with pytest.raises(ValueError, match="do not fit"):
        make_pairs(
            _fake_episodes(1.0),
            _fake_episodes(-1.0),
            n=2,
            length=11,
            annotator=default_annotator(),
            rng=np.random.default_rng(0),
        )


def test_image_pairs_index_the_episode_frames_instead_of_copying_them() -> None:
    def frames(value: float, n: int) -> dict[str, np.ndarray]:
        episodes = _fake_episodes(value, n=n)
        images = np.zeros((n, 11, 4, 4, 3), dtype=np.uint8)
        images[..., 0] = np.arange(11)[None, :, None, None]  # step index
        images[..., 1] = np.arange(n)[:, None, None, None]  # episode index
        images[..., 2] = 200 if value > 0 else 100  # which cube
        return {"images": images, "actions": episodes["actions"]}

    larger, smaller = frames(1.0, 4), frames(-1.0, 5)
    pairs = make_pairs(
        larger,
        smaller,
        n=60,
        length=3,
        annotator=default_annotator(),
        rng=np.random.default_rng(4),
        obs_key="images",
    )
    obs_a, obs_b = pairs["obs_a"], pairs["obs_b"]
    assert isinstance(obs_a, SegmentArray) and obs_a.shape == (60, 3, 4, 4, 3)
    assert obs_a.sources == obs_b.sources and len(obs_a.sources) == 2
    assert np.shares_memory(obs_a.sources[0], larger["images"])
    assert np.shares_memory(obs_a.sources[1], smaller["images"])
    dense_a, dense_b = np.asarray(obs_a), np.asarray(obs_b)
    np.testing.assert_array_equal(pairs["label"] == 1.0, dense_a[:, 0, 0, 0, 2] == 200)
    np.testing.assert_array_equal(dense_b[:, 0, 0, 0, 2] == 200, pairs["label"] == 0.0)
    np.testing.assert_array_equal(np.diff(dense_a[:, :, 0, 0, 0].astype(int), axis=1), 1)
    np.testing.assert_array_equal(pairs["act_a"][:, 0, 0] == 1.0, pairs["label"] == 1.0)


@pytest.mark.sim
def test_image_table_runs_end_to_end_at_tiny_size(tmp_path: Path) -> None:
    out = tmp_path / "out"
    rows = run_paper_table("maniskill-image", out, tmp_path / "data")
    assert {r["method"] for r in rows} == {"bt", "bt-multi", "rfp", "recouple-ec", "recouple-ic"}
    cells = {(r["setting"], r["task"]) for r in rows}
    assert cells == {("2-task", "pick"), ("2-task", "push")} | {("4-task", t) for t in TASKS}
    assert {r["split"] for r in rows} == {"ood"}
    assert all(0.0 <= float(r["accuracy"]) <= 1.0 for r in rows)
    report = (out / "results.md").read_text()
    assert "base camera 32×32 RGB, segments of T = 4 steps from 2 64-step oracle episodes" in report
    assert "Training: 2 updates per model, batch 8, precision fp32" in report
    assert (out / "results.png").stat().st_size > 0
