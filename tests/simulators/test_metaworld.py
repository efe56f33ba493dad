"""The Meta-World suite: rollouts, the reward decomposition, rendering, pairs and the builder."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: headless rendering

from pathlib import Path

import numpy as np
import pytest

from recouple_core.simulators.metaworld import (
    POLICIES,
    TASKS,
    Episode,
    collect_episode,
    render_states,
    task_spec,
)
from recouple_core.simulators.metaworld.collection import TrajectoryCounts, collect_jobs, plan_jobs
from recouple_core.simulators.metaworld.pairs import label_pairs, play_segments, segment_windows
from recouple_core.simulators.metaworld.suite import build_metaworld_suite, default_annotator

pytestmark = pytest.mark.sim


@pytest.mark.parametrize("policy", POLICIES)
def test_each_policy_collects(policy: str) -> None:
    ep = collect_episode("push", policy=policy, noise=0.1, seed=3, max_steps=40)
    assert ep.obs.shape == (40, 39) and ep.obs.dtype == np.float32
    assert ep.actions.shape == (40, 4) and ep.actions.dtype == np.float32
    assert np.all(np.abs(ep.actions) <= 1.0)
    assert np.all(ep.obs[:, 36:39] == 0.0)
    assert ep.rewards.shape == (40,)
    assert list(ep.features) == list(task_spec("push").feature_codes)
    assert ep.states.shape == (0, 41)
    again = collect_episode("push", policy=policy, noise=0.1, seed=3, max_steps=40)
    np.testing.assert_array_equal(ep.actions, again.actions)


def test_policies_differ_and_seeds_matter() -> None:
    runs = {p: collect_episode("pick-place", policy=p, seed=5, max_steps=30) for p in POLICIES}
    for p in ("random", "other-init", "sibling"):
        assert not np.allclose(runs[p].actions, runs["expert"].actions), p
    other_seed = collect_episode("pick-place", seed=6, max_steps=30)
    assert not np.allclose(other_seed.obs[0], runs["expert"].obs[0])


@pytest.mark.parametrize("task", list(TASKS))
def test_features_sum_to_env_reward(task: str) -> None:
    expert = collect_episode(task, policy="expert", noise=0.1, seed=11)
    random = collect_episode(task, policy="random", seed=11, max_steps=100)
    for ep in (expert, random):
        total = np.sum(list(ep.features.values()), axis=0)
        # the environment adds in float32 (the caging reward is float32), hence not exactly 0
        np.testing.assert_allclose(total, ep.rewards, rtol=0, atol=1e-5)
    assert expert.success
    # every gated branch of the v2 reward was exercised by the expert's episode
    active = [code for code, values in expert.features.items() if np.any(values != 0)]
    assert active == list(task_spec(task).feature_codes)
    done = expert.features["S"] > 0
    assert np.all(expert.rewards[done] == 10.0)
    others = [v for code, v in expert.features.items() if code != "S"]
    assert np.all(np.asarray(others)[:, done] == 0.0)


def test_episode_ends_25_steps_after_success() -> None:
    ep = collect_episode("push", seed=2)
    first = int(np.flatnonzero(ep.features["S"] > 0)[0])
    assert ep.success and len(ep) == first + 26
    assert len(collect_episode("push", policy="random", seed=2, max_steps=70)) == 70


def test_render_states_frames_change() -> None:
    ep = collect_episode("push", seed=4, record_states=True, max_steps=60)
    assert ep.states.shape == (60, 41) and ep.states.dtype == np.float64
    # states[t] is the state obs[t] was observed in: the puck's free joint (qpos 9:12) is obs 4:7
    np.testing.assert_allclose(ep.states[:, 9:12], ep.obs[:, 4:7], atol=1e-6)
    frames = render_states("push", ep.states[::10])
    assert frames.shape == (6, 128, 128, 3) and frames.dtype == np.uint8
    diffs = np.abs(np.diff(frames.astype(np.int16), axis=0)).mean(axis=(1, 2, 3))
    assert np.all(diffs > 0.1)
    assert frames.std() > 10  # not a blank image
    # the same state renders the same frame
    np.testing.assert_array_equal(render_states("push", ep.states[:1]), frames[:1])
    with pytest.raises(ValueError, match="41"):
        render_states("push", ep.states[:, :30])
    with pytest.raises(ValueError, match="no camera 'nope'"):
        render_states("push", ep.states[:1], camera="nope")


@pytest.mark.parametrize("camera", ["corner", "corner2", "corner3", "corner4", "behindGripper"])
def test_frames_are_upright_for_every_camera(camera: str) -> None:
    """Lifting the puck (painted magenta) by 15 cm moves it up in the frame (corner2 used to
    come out upside down)."""
    import mujoco

    from recouple_core.simulators.metaworld.episode import make_env, render_frame

    env = make_env("push", 0)
    env.reset()
    model, data = env.model, env.data
    model.vis.quality.offsamples = 0
    for geom in np.flatnonzero(model.geom_bodyid == model.body("obj").id):
        model.geom_matid[geom], model.geom_rgba[geom] = -1, [1.0, 0.0, 1.0, 1.0]
    renderer = mujoco.Renderer(model, height=96, width=96)
    rows = []
    try:
        for lift in (0.0, 0.15):
            data.qpos[11] += lift  # the puck's free joint: qpos 9:12 is its position
            mujoco.mj_forward(model, data)
            frame = render_frame(renderer, env, camera).astype(int)
            magenta = (frame[..., 0] > 150) & (frame[..., 2] > 150) & (frame[..., 1] < 90)
            assert magenta.sum() >= 3, "the puck is not in view"
            rows.append(np.argwhere(magenta)[:, 0].mean())
    finally:
        renderer.close()
        env.close()
    assert rows[1] < rows[0] - 2, rows  # image rows grow downwards


def test_invalid_arguments() -> None:
    with pytest.raises(ValueError, match="task"):
        collect_episode("reach", seed=0)
    with pytest.raises(ValueError, match="policy"):
        collect_episode("push", policy="oracle", seed=0)
    with pytest.raises(ValueError, match="max_steps"):
        collect_episode("push", seed=0, max_steps=501)


def fake_episode(index: int, length: int) -> Episode:
    """Episode whose obs encode (episode, step) and whose reward is the episode index."""
    obs = np.zeros((length, 39), dtype=np.float32)
    obs[:, 0], obs[:, 1] = index, np.arange(length)
    codes = task_spec("push").feature_codes
    features = {c: np.zeros(length) for c in codes}
    features["G"] = np.full(length, float(index))
    return Episode(
        task="push",
        policy="expert",
        noise=0.0,
        seed=index,
        obs=obs,
        actions=np.zeros((length, 4), dtype=np.float32),
        rewards=np.full(length, float(index)),
        features=features,
        success=False,
    )


def test_pairs_stay_within_episodes_and_follow_returns() -> None:
    episodes = [fake_episode(i, n) for i, n in enumerate([40, 10, 33, 64])]
    windows = segment_windows(episodes, 32)
    assert len(windows) == 9 + 0 + 2 + 33
    rng = np.random.default_rng(0)
    pairs = label_pairs(episodes, 300, default_annotator(task_spec("push")), rng)
    for obs in (pairs.obs_a, pairs.obs_b):
        assert np.all(obs[:, :, 0] == obs[:, :1, 0])  # one episode per segment
        assert np.all(np.diff(obs[:, :, 1], axis=1) == 1)  # consecutive steps
        assert not np.any(obs[:, 0, 0] == 1)  # the 10-step episode is too short
    ep_a, ep_b = pairs.obs_a[:, 0, 0], pairs.obs_b[:, 0, 0]
    expected = np.where(ep_a > ep_b, 1.0, np.where(ep_a < ep_b, 0.0, 0.5))
    np.testing.assert_array_equal(pairs.label, expected)
    assert set(pairs.rationale[pairs.label != 0.5]) == {"maintains firm grip on puck"}
    assert set(pairs.rationale[pairs.label == 0.5]) == {""}
    play = play_segments(episodes, 50, rng)
    np.testing.assert_array_equal(play.next_obs[:, :-1], play.obs[:, 1:])
    assert np.all(play.next_obs[:, -1, 1] == play.obs[:, -1, 1] + 1)


def test_job_seeds_are_distinct() -> None:
    counts = {"train": TrajectoryCounts(6, 2, 2, 2), "val": TrajectoryCounts(3, 1, 1, 1)}
    jobs = plan_jobs(list(TASKS), counts, seed=0)
    assert len(jobs) == 4 * (12 + 6)
    assert len({j.seed for j in jobs}) == len(jobs)
    assert [j.noise for j in jobs[:6]] == [0.1, 0.3, 0.5, 0.1, 0.3, 0.5]


def test_collection_same_with_one_or_two_workers() -> None:
    counts = {"train": TrajectoryCounts(2, 1, 1, 1, max_steps=40)}
    jobs = plan_jobs(["push-wall"], counts, seed=3)
    serial, cpu = collect_jobs(jobs, workers=1, progress=False)
    parallel, _ = collect_jobs(jobs, workers=2, progress=False)
    assert cpu > 0
    key = ("push-wall", "train")
    assert [e.policy for e in parallel[key]] == [
        "expert",
        "expert",
        "random",
        "other-init",
        "sibling",
    ]
    for a, b in zip(serial[key], parallel[key], strict=True):
        np.testing.assert_array_equal(a.obs, b.obs)
        np.testing.assert_array_equal(a.rewards, b.rewards)


def test_build_suite_tiny_and_reuse(tmp_path: Path) -> None:
    kwargs = {
        "train_counts": TrajectoryCounts(3, 1, 1, 1, max_steps=48),
        "val_counts": TrajectoryCounts(1, 1, 0, 1, max_steps=48),
        "train_pairs": 20,
        "val_pairs": 8,
        "play_per_task": 6,
        "progress": False,
    }
    suite = build_metaworld_suite(tmp_path, seed=1, **kwargs)  # type: ignore[arg-type]
    assert not suite.reused
    assert suite.train.task_names == ("push", "push-wall", "pick-place-wall")
    assert suite.train.task_texts[0] == "make contact and push puck to goal"
    assert suite.train.n_pairs == 60 and suite.train.segment_length == 32
    assert suite.train.obs_shape == (39,) and suite.train.act_dim == 4
    assert np.all(suite.train.obs_a[..., 36:39] == 0)
    assert sorted(suite.val) == sorted(TASKS)
    assert all(d.n_pairs == 8 for d in suite.val.values())
    assert suite.val["pick-place"].task_texts == (task_spec("pick-place").text,)
    assert all(len(p) == 6 for p in suite.play.values())
    codes = {t for spec in TASKS.values() for t in spec.rationale_texts.values()}
    assert set(suite.train.rationale) <= codes | {""}
    summary = suite.summary()
    assert summary["train_pairs"] == {"push": 20, "push-wall": 20, "pick-place-wall": 20}
    manifest = suite.manifest
    assert manifest["seed"] == 1 and manifest["counts"]["train"]["expert"] == 3
    assert manifest["packages"]["metaworld"] != "absent"
    assert manifest["collection_cpu_seconds"] > 0 and manifest["env_steps"]["push/train"] > 0
    assert (suite.cache_path / "manifest.json").is_file()
    again = build_metaworld_suite(tmp_path, seed=1, **kwargs)  # type: ignore[arg-type]
    assert again.reused and again.cache_path == suite.cache_path
    np.testing.assert_array_equal(again.train.obs_a, suite.train.obs_a)
    np.testing.assert_array_equal(again.train.rationale, suite.train.rationale)
