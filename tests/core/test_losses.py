"""Each loss against values computed by hand, plus the sparse mask and tie labels (§3, §4)."""

from __future__ import annotations

import math

import pytest
import torch

from recouple_core.reward.decomposition import SegmentValues
from recouple_core.reward.losses import LOSSES, LossWeights, bce


def sp(x: float) -> float:
    """−log σ(x): BCE with target 1."""
    return math.log1p(math.exp(-x))


def values(total: float, aligned: float, reason: float) -> SegmentValues:
    t = torch.tensor
    return SegmentValues(t([total]), t([aligned]), t([total - aligned]), t([reason]))


A = values(total=2.0, aligned=1.5, reason=3.0)  # R⊥_A = 0.5, Ratio_A = 0.75
B = values(total=0.7, aligned=0.5, reason=1.0)  # R⊥_B = 0.2, Ratio_B = 5/7
RATIO = 0.1 * ((0.75 - 0.4) + (0.5 / 0.7 - 0.4))
BY_HAND = {
    "bt": sp(1.3),
    "rfp": sp(2.0) + 0.5 * sp(1.3),
    "recouple-ec": sp(1.0) + 0.3**2 + RATIO,
    "recouple-ic": sp(1.0) + sp(1.0 - 0.3) + sp(1.3) + RATIO,
    "recouple-ic-released": sp(1.0 - 0.3) + sp(1.3) + RATIO,
    "no-consistency": sp(1.0) + RATIO,
    "no-consistency-no-ratio": sp(1.0),
}


@pytest.mark.parametrize("name", sorted(LOSSES))
def test_loss_matches_hand_computation(name: str) -> None:
    out = LOSSES[name]()(A, B, torch.tensor([1.0]), torch.tensor([True]))
    assert out.loss.item() == pytest.approx(BY_HAND[name], rel=1e-5)


@pytest.mark.parametrize("name", sorted(LOSSES))
def test_label_zero_mirrors_swapped_segments(name: str) -> None:
    loss = LOSSES[name]()
    mask = torch.tensor([True])
    swapped = loss(B, A, torch.tensor([0.0]), mask).loss
    assert swapped.item() == pytest.approx(BY_HAND[name], rel=1e-5)


def test_tie_is_a_soft_target_in_every_bce() -> None:
    out = LOSSES["recouple-ic"]()(A, B, torch.tensor([0.5]), torch.tensor([True]))

    def half(x: float) -> float:
        return 0.5 * sp(x) + 0.5 * sp(-x)

    expected = half(1.0) + half(0.7) + half(1.3) + RATIO
    assert out.loss.item() == pytest.approx(expected, rel=1e-5)


def test_pairs_without_rationale_take_bt_and_the_mean_is_over_all_pairs() -> None:
    cat = lambda x, y: SegmentValues(*(torch.cat([u, v]) for u, v in zip(x, y, strict=True)))  # noqa: E731
    a, b = cat(A, A), cat(B, B)
    out = LOSSES["recouple-ec"]()(a, b, torch.tensor([1.0, 1.0]), torch.tensor([True, False]))
    assert out.loss.item() == pytest.approx((BY_HAND["recouple-ec"] + sp(1.3)) / 2, rel=1e-5)


def test_weights_change_the_terms() -> None:
    w = LossWeights(alpha=0.2, lambda_ratio=0.5, lambda_eq=2.0, lambda_ineq=1.0)
    out = LOSSES["recouple-ec"](w)(A, B, torch.tensor([1.0]), torch.tensor([True]))
    ratio = 0.5 * ((0.75 - 0.2) + (0.5 / 0.7 - 0.2))
    assert out.loss.item() == pytest.approx(sp(1.0) + 2.0 * 0.09 + ratio, rel=1e-5)


def test_bce_is_elementwise() -> None:
    got = bce(torch.tensor([0.0, 2.0]), torch.tensor([1.0, 0.0]))
    torch.testing.assert_close(got, torch.tensor([sp(0.0), sp(-2.0)]))


def test_invalid_weights_are_rejected() -> None:
    with pytest.raises(ValueError, match="alpha"):
        LossWeights(alpha=1.5)
    with pytest.raises(ValueError, match="lambda_eq"):
        LossWeights(lambda_eq=-1)
