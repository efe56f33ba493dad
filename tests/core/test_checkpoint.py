"""Checkpoints round-trip, and the scorer gives the model's numbers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from recouple_core.checkpoint import load_checkpoint, save_checkpoint
from recouple_core.config import TrainConfig
from recouple_core.encoders.language import load_language_encoder
from recouple_core.inference import RewardScorer
from recouple_core.testing import make_random_pairs
from recouple_core.training.data import PairTensors
from recouple_core.training.trainer import RewardTrainer

ENC = load_language_encoder("hashing:16")


@pytest.fixture
def trained(rng: np.random.Generator):  # type: ignore[no-untyped-def]
    data = make_random_pairs(rng, 32)
    cfg = TrainConfig(method="recouple-ec", max_updates=20, batch_size=16, hidden=(16, 16))
    return data, RewardTrainer(cfg, ENC.dim, progress=False).train(PairTensors(data, ENC))


def test_round_trip_gives_identical_scores(trained, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    data, result = trained
    path = save_checkpoint(
        tmp_path / "ckpt",
        result.model,
        encoder_spec=ENC.spec,
        encoder_dim=ENC.dim,
        extra={"method": "recouple-ec"},
    )
    ckpt = load_checkpoint(path)
    config = json.loads((path / "config.json").read_text())
    assert config["encoder"] == {"spec": "hashing:16", "dim": 16}
    assert len(config["normalization"]["obs_mean"]) == data.obs_shape[0]
    assert config["model"]["encoder"]["hidden"] == [16, 16]
    before = RewardScorer(result.model, ENC).score(
        data.obs_a, data.act_a, data.task_texts[0], "moves the block further"
    )
    after = RewardScorer(ckpt.model, load_language_encoder(ckpt.encoder_spec)).score(
        data.obs_a, data.act_a, data.task_texts[0], "moves the block further"
    )
    for name in ("step_rewards", "returns", "aligned", "orthogonal"):
        np.testing.assert_array_equal(getattr(before, name), getattr(after, name))


def test_scorer_agrees_with_the_model_and_decomposes(trained) -> None:  # type: ignore[no-untyped-def]
    data, result = trained
    scorer = RewardScorer(result.model, ENC)
    out = scorer.score(
        data.obs_a[:5], data.act_a[:5], data.task_texts[1], "moves the block further"
    )
    theta = torch.as_tensor(ENC.encode([data.task_texts[1]] * 5))
    with torch.no_grad():
        ref = result.model.segment_values(
            torch.as_tensor(data.obs_a[:5]), torch.as_tensor(data.act_a[:5]), theta
        ).total
    np.testing.assert_allclose(out.returns, ref.numpy(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out.step_rewards.sum(1), out.returns, rtol=1e-5, atol=1e-5)
    assert out.aligned is not None and out.orthogonal is not None
    np.testing.assert_allclose(out.aligned + out.orthogonal, out.returns, rtol=1e-5, atol=1e-5)
    single = scorer.score(data.obs_a[0], data.act_a[0], data.task_texts[1])
    assert single.step_rewards.shape == (1, data.segment_length)


def test_scorer_rejects_bad_shapes_and_values(trained) -> None:  # type: ignore[no-untyped-def]
    data, result = trained
    scorer = RewardScorer(result.model, ENC)
    with pytest.raises(ValueError, match="obs"):
        scorer.score(data.obs_a[:, :, :3], data.act_a, "x")
    with pytest.raises(ValueError, match="act"):
        scorer.score(data.obs_a, data.act_a[:, :2], "x")
    bad = data.obs_a.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        scorer.score(bad, data.act_a, "x")


def test_a_directory_without_files_is_not_a_checkpoint(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"missing model\.safetensors"):
        load_checkpoint(tmp_path)


def test_overwriting_leaves_no_temporary_directories(trained, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _, result = trained
    for _ in range(2):
        save_checkpoint(tmp_path / "ckpt", result.model, encoder_spec="hashing:16", encoder_dim=16)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]
