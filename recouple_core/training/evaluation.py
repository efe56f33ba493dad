"""Reward accuracy (docs/method.md §5): the share of held-out pairs whose preferred segment gets the
higher total return R. Ties in the label are excluded; a tied prediction counts as wrong."""

from __future__ import annotations

import torch

from recouple_core.reward.model import RewardModel
from recouple_core.training.data import PairTensors


@torch.no_grad()
def pair_returns(
    model: RewardModel, pairs: PairTensors, chunk: int | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Total returns (R_A, R_B), each (N,), computed in chunks without gradients.

    ``chunk`` pairs at a time; by default 2048 state pairs, or image pairs of 4096 frames per
    side (512 at T = 8, 64 whole 64-step episodes), which bounds the encoder's activations.
    """
    if chunk is None:
        chunk = max(1, 4096 // pairs.data.segment_length) if pairs.data.is_image else 2048
    was_training = model.training
    model.eval()
    out_a, out_b = [], []
    for start in range(0, len(pairs), chunk):
        idx = torch.arange(start, min(start + chunk, len(pairs)), device=pairs.device)
        batch = pairs.batch(idx)
        out_a.append(model.segment_values(batch.obs_a, batch.act_a, batch.theta).total)
        out_b.append(model.segment_values(batch.obs_b, batch.act_b, batch.theta).total)
    model.train(was_training)
    return torch.cat(out_a), torch.cat(out_b)


def correct_mask(
    ret_a: torch.Tensor, ret_b: torch.Tensor, label: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """(correct, counted): bool (N,) masks; tie labels are not counted, tied returns are wrong."""
    counted = label != 0.5
    correct = torch.where(label == 1.0, ret_a > ret_b, ret_b > ret_a) & counted
    return correct, counted


def accuracy_by_task(model: RewardModel, pairs: PairTensors) -> dict[str, float]:
    """Reward accuracy per task name (tasks with no counted pair are left out)."""
    ret_a, ret_b = pair_returns(model, pairs)
    correct, counted = correct_mask(ret_a, ret_b, pairs.label)
    names = pairs.data.task_names
    out = {}
    for k, name in enumerate(names):
        in_task = counted & (pairs.task_idx == k)
        n = int(in_task.sum())
        if n:
            out[name] = float((correct & in_task).sum()) / n
    return out


def mean_accuracy(per_task: dict[str, float]) -> float:
    """Unweighted mean over tasks (0.0 when empty)."""
    return sum(per_task.values()) / len(per_task) if per_task else 0.0
