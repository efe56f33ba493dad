"""Properties of the rationale decomposition (docs/method.md §2)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from recouple_core.reward.decomposition import decompose_return, project_onto


def _vectors(seed: int, b: int, d: int) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    return tuple(torch.randn(b, d, generator=g, dtype=torch.float64) for _ in range(3))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), b=st.integers(1, 8), d=st.integers(2, 32))
def test_projection_splits_and_is_orthogonal(seed: int, b: int, d: int) -> None:
    x, psi, _ = _vectors(seed, b, d)
    aligned, orth = project_onto(x, psi)
    torch.testing.assert_close(aligned + orth, x)
    torch.testing.assert_close((orth * psi).sum(-1), torch.zeros(b, dtype=x.dtype))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    b=st.integers(1, 8),
    d=st.integers(2, 32),
    scale=st.floats(1e-3, 1e3),
    sign=st.sampled_from([-1.0, 1.0]),
)
def test_return_splits_and_is_invariant_to_rescaling_psi(
    seed: int, b: int, d: int, scale: float, sign: float
) -> None:
    phi, theta, psi = _vectors(seed, b, d)
    mask = torch.ones(b, dtype=torch.bool)
    v = decompose_return(phi, theta, psi, mask)
    torch.testing.assert_close(v.aligned + v.orthogonal, v.total)
    torch.testing.assert_close(v.total, (phi * theta).sum(-1))
    # Closed form R∥ = (φ·ψ)(ψ·θ)/‖ψ‖² equals the projection of φ onto ψ read out by θ.
    aligned_vec, _ = project_onto(phi, psi)
    torch.testing.assert_close(v.aligned, (aligned_vec * theta).sum(-1))
    w = decompose_return(phi, theta, sign * scale * psi, mask)
    torch.testing.assert_close(w.aligned, v.aligned)
    torch.testing.assert_close(w.orthogonal, v.orthogonal)


def test_missing_rationale_takes_zero_aligned_part_without_nan() -> None:
    phi, theta, psi = _vectors(0, 4, 8)
    psi[1] = 0.0
    psi[2] = float("nan")
    phi.requires_grad_(True)
    mask = torch.tensor([True, True, True, False])
    v = decompose_return(phi, theta, psi, mask)
    assert torch.isfinite(torch.stack(list(v))).all()
    assert v.aligned[1:].abs().max() == 0
    torch.testing.assert_close(v.orthogonal[1:], v.total[1:])
    (v.aligned.sum() + v.orthogonal.sum()).backward()
    assert phi.grad is not None and torch.isfinite(phi.grad).all()


def test_project_onto_rejects_a_zero_direction() -> None:
    with pytest.raises(ValueError, match="zero norm"):
        project_onto(torch.ones(2, 3), torch.zeros(2, 3))


def test_numpy_example_by_hand() -> None:
    phi = torch.tensor([[1.0, 2.0]])
    theta = torch.tensor([[3.0, 1.0]])
    psi = torch.tensor([[0.0, 2.0]])
    v = decompose_return(phi, theta, psi, torch.tensor([True]))
    # R = 5; φ∥ = (0, 2) so R∥ = 2; R⊥ = 3; q = φ·ψ = 4.
    np.testing.assert_allclose(
        [v.total, v.aligned, v.orthogonal, v.reason_score], [[5], [2], [3], [4]]
    )
