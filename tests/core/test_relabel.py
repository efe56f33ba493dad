"""Relabelling transitions with a reward model, the transition file, and the Minari export."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from recouple_core.checkpoint import save_checkpoint
from recouple_core.encoders.language import HashingEncoder
from recouple_core.encoders.trajectory import StateEncoder
from recouple_core.inference import RewardScorer
from recouple_core.offline import relabel as relabel_module
from recouple_core.offline.relabel import load_scorer, minmax_normalise, relabel
from recouple_core.offline.transitions import TransitionData, load_transitions
from recouple_core.reward.model import RewardModel
from recouple_core.seeding import seed_everything

TASK = "pick up the puck"


def play_segments(rng: np.random.Generator, n: int = 6, steps: int = 5) -> dict[str, np.ndarray]:
    """N segments of one trajectory each: next_obs[t] is obs[t + 1]."""
    states = rng.normal(size=(n, steps + 1, 4)).astype(np.float32)
    return {
        "obs": states[:, :-1],
        "actions": rng.uniform(-1, 1, size=(n, steps, 2)).astype(np.float32),
        "next_obs": states[:, 1:],
        "env_rewards": rng.normal(size=(n, steps)),
    }


@pytest.fixture
def segments(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return play_segments(rng)


@pytest.fixture
def data(segments: dict[str, np.ndarray]) -> TransitionData:
    return TransitionData.from_segments(**segments, task_text=TASK, meta={"source": "test"})


@pytest.fixture
def scorer() -> RewardScorer:
    seed_everything(0)
    model = RewardModel(StateEncoder(4, 2, 16, hidden=(8,)))
    return RewardScorer(model, HashingEncoder(16))


def test_minmax_normalise_by_hand() -> None:
    out = minmax_normalise(np.array([3.0, -1.0, 1.0, 7.0]))
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, [0.5, 0.0, 0.25, 1.0])
    np.testing.assert_array_equal(minmax_normalise(np.full(3, 2.5)), np.zeros(3))


def test_relabel_matches_the_scorer(
    data: TransitionData,
    segments: dict[str, np.ndarray],
    scorer: RewardScorer,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(relabel_module, "CHUNK", 7)  # several chunks, one cut mid-segment
    out = relabel(scorer, data, source="ckpt")
    raw = scorer.score(segments["obs"], segments["actions"], TASK).step_rewards.reshape(-1)
    expected = (raw - raw.min()) / (raw.max() - raw.min())
    np.testing.assert_allclose(out.rewards, expected, rtol=1e-5, atol=1e-6)
    assert out.rewards.min() == 0.0 and out.rewards.max() == 1.0
    np.testing.assert_array_equal(out.env_rewards, data.env_rewards)
    info = out.meta["relabelled"]
    assert info["raw_min"] == pytest.approx(raw.min(), rel=1e-5)
    assert info["raw_max"] == pytest.approx(raw.max(), rel=1e-5)
    assert info["source"] == "ckpt" and out.meta["source"] == "test"
    other = relabel(scorer, data, task_text="push the puck")
    assert not np.allclose(other.rewards, out.rewards)


def test_relabel_needs_a_task_text(data: TransitionData, scorer: RewardScorer) -> None:
    untitled = TransitionData(data.obs, data.actions, data.rewards, data.next_obs, data.episode)
    with pytest.raises(ValueError, match="no task text"):
        relabel(scorer, untitled)


def test_load_scorer_reads_checkpoints_and_per_task_runs(
    tmp_path: Path, data: TransitionData, scorer: RewardScorer
) -> None:
    save_checkpoint(tmp_path / "bt" / "t0", scorer.model, encoder_spec="hashing:16", encoder_dim=16)
    (tmp_path / "bt" / "tasks.json").write_text(json.dumps({TASK: "t0"}))
    loaded = load_scorer(tmp_path / "bt", TASK)
    np.testing.assert_allclose(
        relabel(loaded, data).rewards, relabel(scorer, data).rewards, rtol=1e-6
    )
    with pytest.raises(ValueError, match="no single-task model"):
        load_scorer(tmp_path / "bt", "another task")


def test_transition_file_round_trip(tmp_path: Path, data: TransitionData) -> None:
    back = load_transitions(data.save(tmp_path / "play.npz"))
    for key in ("obs", "actions", "rewards", "next_obs", "episode", "env_rewards"):
        np.testing.assert_array_equal(getattr(back, key), getattr(data, key))
    assert back.task_text == TASK and back.meta == {"source": "test"}
    assert back.episode_bounds() == [(5 * k, 5 * k + 5) for k in range(6)]
    np.savez(tmp_path / "bad.npz", obs=data.obs)
    with pytest.raises(ValueError, match="missing actions"):
        load_transitions(tmp_path / "bad.npz")


def test_transitions_are_validated(data: TransitionData) -> None:
    episode = data.episode.copy()
    episode[-1] = 0  # episode 0 appears again after the others
    with pytest.raises(ValueError, match="contiguous"):
        TransitionData(data.obs, data.actions, data.rewards, data.next_obs, episode)
    rewards = data.rewards.copy()
    rewards[3] = np.nan
    with pytest.raises(ValueError, match="rewards: contains NaN"):
        TransitionData(data.obs, data.actions, rewards, data.next_obs, data.episode)
    with pytest.raises(ValueError, match="next_obs"):
        TransitionData(data.obs, data.actions, data.rewards, data.next_obs[:, :3], data.episode)


def test_minari_round_trip(
    tmp_path: Path, data: TransitionData, monkeypatch: pytest.MonkeyPatch
) -> None:
    from recouple_core.offline.minari_format import export_minari, import_minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    relabelled = data.with_rewards(minmax_normalise(data.env_rewards), note="scaled")
    path = export_minari(relabelled, "recouple/test-play-v0")
    assert path == tmp_path / "recouple" / "test-play-v0"
    back = import_minari("recouple/test-play-v0")
    for key in ("obs", "actions", "rewards", "next_obs", "episode", "env_rewards"):
        np.testing.assert_array_equal(getattr(back, key), getattr(relabelled, key))
    assert back.task_text == TASK and back.meta["note"] == "scaled"
    broken = TransitionData(data.obs, data.actions, data.rewards, data.obs, data.episode)
    with pytest.raises(ValueError, match="not one trajectory"):
        export_minari(broken, "recouple/broken-v0")
