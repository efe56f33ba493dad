"""Preference data as device tensors, with the language embeddings looked up once.

Task and rationale texts are replaced by indices into two embedding tables computed in a single
encoder call (each distinct string once); a batch is a handful of ``index_select`` calls, with
no per-item Python work (the authors' release fetched items one by one through a DataLoader).
Observations stored as segments of shared frames (``recouple_core.segments.SegmentArray``) stay
that way on the device: the frames are moved there once (on the CPU, shared with the numpy
arrays, no copy) and a batch gathers its T-step windows from them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from recouple_core.dataset import PreferenceData
from recouple_core.encoders.language import LanguageEncoder
from recouple_core.segments import SegmentArray, source_key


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
        frames: dict[tuple[Any, ...], torch.Tensor] = {}
        self.obs_a = _observations(data.obs_a, frames, self.device)
        self.obs_b = _observations(data.obs_b, frames, self.device)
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
        everything = torch.arange(len(self), device=self.device)
        obs = [self.obs_a[everything], self.obs_b[everything]]
        flat = torch.cat(obs).reshape(-1, obs[0].shape[-1]).double()
        return flat.mean(0).float(), flat.std(0).float()


class StoredSegments:
    """A :class:`SegmentArray` for the trainer: batches of dense frames on ``device``.

    On the CPU a batch is :meth:`SegmentArray.gather` (numpy copies of each segment's block,
    no copy of the sources; faster there than torch's indexing of uint8 frames). On another
    device the sources are moved there once, as one flat tensor, and a batch is one indexing
    of it by ``start[index] + arange(T)``: no per-batch transfer and no wait for the device.

    Args:
        segments: The segments.
        frames: Flat sources already on ``device``, by their :func:`source_key` tuple (filled
            in, so that both sides, which share frames, share the tensor too).
        device: Where the batches live.
        flat: Use the flat-tensor path (default: on every device but the CPU; tests run it on
            the CPU).
    """

    def __init__(
        self,
        segments: SegmentArray,
        frames: dict[tuple[Any, ...], torch.Tensor],
        device: torch.device,
        *,
        flat: bool | None = None,
    ) -> None:
        self.segments = segments
        self.device = device
        self.flat: torch.Tensor | None = None
        if flat if flat is not None else device.type != "cpu":
            key = tuple(source_key(src) for src in segments.sources)
            if key not in frames:
                sources = [torch.as_tensor(src) for src in segments.sources]
                frames[key] = torch.cat(sources).to(device)
            self.flat = frames[key]
            first = np.cumsum([0, *(len(src) for src in segments.sources[:-1])])
            start = first[segments.source] + segments.offset  # (N,) flat row of step 0
            self.start = torch.as_tensor(start, device=device)
            self.steps = torch.arange(segments.length, device=device)

    def __getitem__(self, index: torch.Tensor) -> torch.Tensor:
        return self.gather(index)

    def gather(self, index: torch.Tensor) -> torch.Tensor:
        """Dense (len(index), T, *item) frames of the segments at ``index``."""
        if self.flat is None:
            return torch.from_numpy(self.segments.gather(index.cpu().numpy()))
        rows = self.start[index].unsqueeze(1) + self.steps  # (B, T)
        return self.flat[rows]


def _observations(
    obs: np.ndarray | SegmentArray,
    frames: dict[tuple[Any, ...], torch.Tensor],
    device: torch.device,
) -> torch.Tensor | StoredSegments:
    if isinstance(obs, SegmentArray):
        return StoredSegments(obs, frames, device)
    return torch.as_tensor(obs, device=device)
