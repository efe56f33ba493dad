"""The trajectory encoders and the reward model (docs/method.md §1)."""

from __future__ import annotations

import pytest
import torch

from recouple_core.encoders.trajectory import ImageEncoder, StateEncoder
from recouple_core.reward.model import RewardModel


def test_state_mlp_shape_and_init() -> None:
    enc = StateEncoder(52, 7, 384)
    widths = [
        (m.in_features, m.out_features) for m in enc.modules() if isinstance(m, torch.nn.Linear)
    ]
    assert widths == [(59, 512), (512, 512), (512, 384)]
    w = enc.head.weight.detach()
    torch.testing.assert_close(w @ w.T, torch.eye(384), atol=1e-4, rtol=0)  # orthogonal rows
    assert all(
        float(m.bias.detach().abs().max()) == 0
        for m in enc.modules()
        if isinstance(m, torch.nn.Linear)
    )


@pytest.mark.parametrize("discount", [1.0, 0.9])
def test_sum_before_last_layer_equals_plain_sum(discount: float) -> None:
    torch.manual_seed(0)
    enc = StateEncoder(5, 2, 16, hidden=(32, 32)).double()
    enc.set_normalization(torch.randn(5).double(), torch.rand(5).double() + 0.5)
    obs, act = torch.randn(3, 7, 5).double(), torch.randn(3, 7, 2).double()
    weights = discount ** torch.arange(7, dtype=torch.float64)
    plain = (enc.step_embeddings(obs, act) * weights[None, :, None]).sum(1)
    torch.testing.assert_close(enc.segment_embedding(obs, act, discount), plain)


def test_a_feature_constant_in_training_is_centred_not_scaled() -> None:
    enc = StateEncoder(3, 1, 4, hidden=(8,))
    enc.set_normalization(torch.tensor([1.0, 2.0, 0.0]), torch.tensor([2.0, 0.0, 1e-9]))
    torch.testing.assert_close(enc.obs_std, torch.tensor([2.0, 1.0, 1.0]))
    seen = torch.tensor([[[3.0, 2.0, 0.0]]])  # the constant slots at their training values
    moved = torch.tensor([[[3.0, 2.5, 0.7]]])  # filled at inference
    act = torch.zeros(1, 1, 1)
    gap = (enc.hidden(moved, act) - enc.hidden(seen, act)).abs().max()
    assert float(gap) < 10  # a 1e-6 clamp made it about a million times the slots' change


def test_image_encoder_shapes_and_fast_path() -> None:
    torch.manual_seed(0)
    enc = ImageEncoder((32, 32, 3), 4, 8, hidden=(16, 16))
    obs = torch.randint(0, 256, (2, 3, 32, 32, 3), dtype=torch.uint8)
    act = torch.randn(2, 3, 4)
    steps = enc.step_embeddings(obs, act)
    assert steps.shape == (2, 3, 8)
    torch.testing.assert_close(enc.segment_embedding(obs, act), steps.sum(1), rtol=1e-5, atol=1e-5)


def test_per_step_rewards_sum_to_the_segment_return() -> None:
    torch.manual_seed(0)
    model = RewardModel(StateEncoder(5, 2, 8, hidden=(16, 16)))
    obs, act, theta = torch.randn(4, 6, 5), torch.randn(4, 6, 2), torch.randn(4, 8)
    psi = torch.randn(4, 8)
    values = model.segment_values(obs, act, theta, psi)
    rewards = model.step_rewards(obs, act, theta)
    torch.testing.assert_close(rewards.sum(1), values.total, rtol=1e-5, atol=1e-5)
    total, aligned, orth = model.step_decomposition(obs, act, theta, psi)
    torch.testing.assert_close(aligned.sum(1), values.aligned, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(total, aligned + orth)


@pytest.mark.parametrize("kind", ["state", "image", "scalar"])
def test_step_rewards_fold_the_task_into_the_head(kind: str) -> None:
    """r_t = h_t·(Wᵀθ) + b·θ is e_t·θ, for both encoders and the scalar (BT) model."""
    torch.manual_seed(0)
    if kind == "image":
        enc = ImageEncoder((32, 32, 3), 2, 8, hidden=(16, 16))
        obs = torch.randint(0, 256, (3, 4, 32, 32, 3), dtype=torch.uint8)
    else:
        enc = StateEncoder(5, 2, 1 if kind == "scalar" else 8, hidden=(16, 16))
        obs = torch.randn(3, 4, 5)
    for layer in enc.modules():
        if isinstance(layer, torch.nn.Linear):
            torch.nn.init.normal_(layer.bias)  # non-zero: the b·θ term counts
    model = RewardModel(enc, conditioned=kind != "scalar")
    act = torch.randn(3, 4, 2)
    theta = None if kind == "scalar" else torch.randn(3, 8)
    emb = enc.step_embeddings(obs, act)
    expected = emb[..., 0] if theta is None else torch.einsum("btd,bd->bt", emb, theta)
    torch.testing.assert_close(model.step_rewards(obs, act, theta), expected)


def test_scalar_model_ignores_language() -> None:
    model = RewardModel(StateEncoder(5, 2, 1, hidden=(8, 8)), conditioned=False)
    obs, act = torch.randn(2, 3, 5), torch.randn(2, 3, 2)
    values = model.segment_values(obs, act, None)
    assert values.total.shape == (2,)
    with pytest.raises(ValueError, match="embed_dim = 1"):
        RewardModel(StateEncoder(5, 2, 4), conditioned=False)


def test_wrong_task_embedding_shape_is_an_error() -> None:
    model = RewardModel(StateEncoder(5, 2, 8, hidden=(8, 8)))
    with pytest.raises(ValueError, match="task embedding"):
        model.segment_values(torch.randn(2, 3, 5), torch.randn(2, 3, 2), torch.randn(2, 7))


def test_config_round_trip_rebuilds_the_architecture() -> None:
    model = RewardModel(ImageEncoder((16, 16, 3), 2, 4, hidden=(8, 8)), discount=0.99)
    clone = RewardModel.from_config(model.config())
    assert clone.config() == model.config()
    assert {k: v.shape for k, v in clone.state_dict().items()} == {
        k: v.shape for k, v in model.state_dict().items()
    }
