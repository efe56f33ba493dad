"""Frames stored once, segments as indices: the same pairs, files and training as dense data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from recouple_core.config import TrainConfig
from recouple_core.dataset import DatasetError, PreferenceData, concat_preferences, load_preferences
from recouple_core.encoders.language import load_language_encoder
from recouple_core.segments import SegmentArray
from recouple_core.training.data import PairTensors, StoredSegments
from recouple_core.training.trainer import RewardTrainer

ENC = load_language_encoder("hashing:16")


def _episodes(rng: np.random.Generator, n: int, steps: int = 9, size: int = 32) -> np.ndarray:
    return rng.integers(0, 256, (n, steps, size, size, 3), dtype=np.uint8)


def _draw(rng: np.random.Generator, episodes: list[np.ndarray], n: int, length: int) -> tuple:
    source = rng.integers(0, len(episodes), n)
    episode = np.array([rng.integers(0, len(episodes[s])) for s in source])
    start = rng.integers(0, episodes[0].shape[1] - length + 1, n)
    dense = np.stack(
        [episodes[s][e, t : t + length] for s, e, t in zip(source, episode, start, strict=True)]
    )
    return SegmentArray.from_episodes(episodes, source, episode, start, length), dense


def _pairs(rng: np.random.Generator, n: int = 24, length: int = 4) -> PreferenceData:
    episodes = [_episodes(rng, 5), _episodes(rng, 3)]
    (obs_a, _), (obs_b, _) = _draw(rng, episodes, n, length), _draw(rng, episodes, n, length)
    return PreferenceData(
        obs_a=obs_a,
        act_a=rng.normal(size=(n, length, 4)).astype(np.float32),
        obs_b=obs_b,
        act_b=rng.normal(size=(n, length, 4)).astype(np.float32),
        label=rng.integers(0, 2, n).astype(np.float32),
        task_id=rng.integers(0, 2, n),
        task_texts=("lift the cube", "push the cube"),
        rationale=np.where(rng.random(n) < 0.5, "the cube is larger", ""),
    )


def _dense(data: PreferenceData) -> PreferenceData:
    return PreferenceData(
        **{**data._fields(), "obs_a": np.asarray(data.obs_a), "obs_b": np.asarray(data.obs_b)}
    )


def test_segments_read_the_episode_windows_without_copying_frames(
    rng: np.random.Generator,
) -> None:
    episodes = [_episodes(rng, 5), _episodes(rng, 3)]
    segments, dense = _draw(rng, episodes, 40, 4)
    assert segments.shape == dense.shape == (40, 4, 32, 32, 3) and segments.dtype == np.uint8
    np.testing.assert_array_equal(np.asarray(segments), dense)
    assert all(np.shares_memory(s, e) for s, e in zip(segments.sources, episodes, strict=True))
    assert segments.nbytes == sum(e.nbytes for e in episodes)
    picked = segments[np.array([3, 0, 7])]
    masked = segments[np.arange(40) % 2 == 0]
    assert isinstance(picked, SegmentArray) and picked.sources == segments.sources
    np.testing.assert_array_equal(picked.gather(), dense[[3, 0, 7]])
    np.testing.assert_array_equal(masked.gather(), dense[::2])
    np.testing.assert_array_equal(segments[5:9].gather(), dense[5:9])


def test_concat_keeps_shared_sources_once(rng: np.random.Generator) -> None:
    episodes = [_episodes(rng, 4)]
    first, dense_first = _draw(rng, episodes, 6, 3)
    second, dense_second = _draw(rng, episodes, 5, 3)
    plain = rng.integers(0, 256, (2, 3, 32, 32, 3), dtype=np.uint8)
    both = SegmentArray.concat([first, second, plain])
    assert len(both.sources) == 2 and both.sources[0] is first.sources[0]
    np.testing.assert_array_equal(both.gather(), np.concatenate([dense_first, dense_second, plain]))
    with pytest.raises(ValueError, match="lengths"):
        SegmentArray.concat([first, SegmentArray.from_dense(plain[:, :2])])


def test_bad_indices_are_refused(rng: np.random.Generator) -> None:
    episodes = [_episodes(rng, 2, steps=5)]
    with pytest.raises(ValueError, match="overruns its episode"):
        SegmentArray.from_episodes(episodes, [0], [1], [3], 3)
    flat = episodes[0].reshape(10, 32, 32, 3)
    with pytest.raises(ValueError, match=r"segment 1 .* runs outside"):
        SegmentArray([flat], np.array([0, 0]), np.array([0, 8]), 3)
    with pytest.raises(ValueError, match="source id"):
        SegmentArray([flat], np.array([1]), np.array([0]), 3)
    with pytest.raises(ValueError, match="source 1"):
        SegmentArray([flat, flat[:, :8]], np.array([0]), np.array([0]), 3)


def test_a_dataset_of_stored_segments_saves_frames_once_and_loads_back(
    rng: np.random.Generator, tmp_path: Path
) -> None:
    data = _pairs(rng)
    assert data.stores_segments and data.is_image and data.segment_length == 4
    path = data.save(tmp_path / "stored.npz")
    with np.load(path) as archive:
        assert "obs_a" not in archive.files and "obs_a_segments" in archive.files
        assert sum(k.startswith("obs_frames_") for k in archive.files) == 2
    loaded = load_preferences(path)
    assert loaded.stores_segments
    for key in ("obs_a", "obs_b"):
        np.testing.assert_array_equal(np.asarray(getattr(loaded, key)), getattr(data, key))
    np.testing.assert_array_equal(loaded.rationale, data.rationale)
    dense = _dense(data)
    assert not dense.stores_segments
    np.testing.assert_array_equal(
        load_preferences(dense.save(tmp_path / "d.npz")).obs_a, dense.obs_a
    )


def test_subsets_and_concatenation_stay_stored(rng: np.random.Generator) -> None:
    data = _pairs(rng)
    sub = data.select_tasks(["task1"])
    assert sub.stores_segments and sub.obs_a.sources == data.obs_a.sources
    np.testing.assert_array_equal(np.asarray(sub.obs_b), np.asarray(data.obs_b)[data.task_id == 1])
    both = concat_preferences([data, _dense(data)])
    assert both.stores_segments and both.n_pairs == 2 * data.n_pairs
    np.testing.assert_array_equal(np.asarray(both.obs_a)[data.n_pairs :], np.asarray(data.obs_a))


def test_a_stored_file_with_a_bad_index_names_the_field(
    rng: np.random.Generator, tmp_path: Path
) -> None:
    data = _pairs(rng)
    path = data.save(tmp_path / "stored.npz")
    with np.load(path) as archive:
        arrays = dict(archive)
    arrays["obs_b_segments"] = arrays["obs_b_segments"].copy()
    arrays["obs_b_segments"][2, 1] = 10_000
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(DatasetError, match=r"field obs_b_segments: .*segment 2"):
        load_preferences(tmp_path / "bad.npz")


def test_batches_and_training_match_dense_pairs(rng: np.random.Generator) -> None:
    data = _pairs(rng)
    stored, dense = PairTensors(data, ENC), PairTensors(_dense(data), ENC)
    index = torch.tensor([5, 0, 23, 5, 11])
    for side in ("obs_a", "obs_b"):
        torch.testing.assert_close(
            getattr(stored.batch(index), side), getattr(dense.batch(index), side)
        )
    cfg = TrainConfig(
        method="recouple-ec", max_updates=4, batch_size=8, eval_every=2, hidden=(16, 16), seed=3
    )
    runs = [
        RewardTrainer(cfg, ENC.dim, progress=False).train(p, {"val": p}) for p in (stored, dense)
    ]
    assert [h["loss"] for h in runs[0].history] == [h["loss"] for h in runs[1].history]
    assert runs[0].history[-1]["acc"] == runs[1].history[-1]["acc"]


def test_the_device_path_indexes_one_flat_copy_shared_by_both_sides(
    rng: np.random.Generator,
) -> None:
    # The path every non-CPU device takes, run on the CPU: sources concatenated once.
    data = _pairs(rng)
    frames: dict = {}
    sides = [
        StoredSegments(getattr(data, k), frames, torch.device("cpu"), flat=True)
        for k in ("obs_a", "obs_b")
    ]
    assert len(frames) == 1 and sides[0].flat is sides[1].flat
    assert sides[0].flat.shape[0] == sum(len(s) for s in data.obs_a.sources)
    index = torch.tensor([5, 0, 23, 5, 11])
    for side, key in zip(sides, ("obs_a", "obs_b"), strict=True):
        expected = np.asarray(getattr(data, key))[index.numpy()]
        np.testing.assert_array_equal(side[index].numpy(), expected)
