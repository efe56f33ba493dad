"""Preference data as device tensors, with the language embeddings looked up once.

Task and rationale texts are replaced by indices into two embedding tables computed in a single
encoder call (each distinct string once); a batch is a handful of ``index_select`` calls, with
no per-item Python work (the authors' release fetched items one by one through a DataLoader).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from recouple_core.dataset import PreferenceData
from recouple_core.encoders.language import LanguageEncoder


@dataclass(frozen=True)
class PairBatch:
    """One batch of B pairs.

    Attributes:
        obs_a: (B, T, O) or (B, T, H, W, 3); same for obs_b.
        act_a: (B, T, A); same for act_b.
        label: (B,) float in {0, 0.5, 1}.
        theta: (B, D) task embeddings.
        psi: (B, D) rationale embeddings (zero rows where there is none).
        has_reason: (B,) bool.
        task_idx: (B,) task indices into the dataset's task table.
    """

    obs_a: torch.Tensor
    act_a: torch.Tensor
    obs_b: torch.Tensor
    act_b: torch.Tensor
    label: torch.Tensor
    theta: torch.Tensor
    psi: torch.Tensor
    has_reason: torch.Tensor
    task_idx: torch.Tensor


class PairTensors:
    """A :class:`PreferenceData` held as tensors on ``device``.

    Args:
        data: The pairs.
        encoder: Frozen language encoder for task texts and rationales.
        device: Where the tensors live.
    """

    def __init__(self, data: PreferenceData, encoder: LanguageEncoder, device: str = "cpu") -> None:
        self.data = data
        self.device = torch.device(device)
        texts, reason_idx = np.unique(data.rationale, return_inverse=True)
        reason_texts = [str(t) for t in texts]
        table = encoder.encode([*data.task_texts, *[t for t in reason_texts if t]])
        n_tasks = len(data.task_texts)
        theta = torch.as_tensor(table[:n_tasks])
        psi = torch.as_tensor(table[n_tasks:])
        if reason_texts and reason_texts[0] == "":
            # np.unique sorts "" first: row 0 of the reason table is the zero vector.
            psi = torch.cat([torch.zeros(1, encoder.dim), psi])
        self.theta_table = theta.to(self.device)  # (K, D)
        self.psi_table = psi.reshape(-1, encoder.dim).to(self.device)  # (M, D)
        self.reason_idx = torch.as_tensor(reason_idx.reshape(-1), device=self.device)
        self.task_idx = torch.as_tensor(data.task_id, device=self.device)
        self.has_reason = torch.as_tensor(data.has_rationale, device=self.device)
        self.label = torch.as_tensor(data.label, device=self.device)
        self.obs_a = torch.as_tensor(data.obs_a, device=self.device)
        self.obs_b = torch.as_tensor(data.obs_b, device=self.device)
        self.act_a = torch.as_tensor(data.act_a, device=self.device)
        self.act_b = torch.as_tensor(data.act_b, device=self.device)

    def __len__(self) -> int:
        return int(self.label.shape[0])

    def batch(self, index: torch.Tensor) -> PairBatch:
        """The pairs at ``index`` (a (B,) long tensor on the same device)."""
        task = self.task_idx[index]
        return PairBatch(
            obs_a=self.obs_a[index],
            act_a=self.act_a[index],
            obs_b=self.obs_b[index],
            act_b=self.act_b[index],
            label=self.label[index],
            theta=self.theta_table[task],
            psi=self.psi_table[self.reason_idx[index]],
            has_reason=self.has_reason[index],
            task_idx=task,
        )

    def observation_stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-feature mean and std of the state observations of both segments, (O,) each."""
        flat = torch.cat([self.obs_a, self.obs_b]).reshape(-1, self.obs_a.shape[-1]).double()
        return flat.mean(0).float(), flat.std(0).float()
