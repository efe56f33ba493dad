"""Trainable per-step encoders e(s_t, a_t) ∈ R^D and the trajectory embedding φ(τ) = Σ_t e_t.

Both encoders end in a linear layer, so the sum over time can be taken on the last hidden layer
before that layer (Σ_t W h_t + b = W Σ_t h_t + T b): :meth:`segment_embedding` uses this exact
identity and saves the last matmul at every step but one (docs/method.md §1).

``set_precision("bf16")`` (training only, opt-in through ``TrainConfig.precision``) runs the
hidden layers and convolutions under bfloat16 autocast in training mode and returns their output
as float32, so the sum over time, the head and everything downstream stay float32; in eval mode
(validation, scoring) the encoder computes in float32 whatever the setting.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import nn


def _orthogonal_init(module: nn.Module) -> None:
    if isinstance(module, nn.Linear | nn.Conv2d):
        nn.init.orthogonal_(module.weight, gain=1.0)
        if module.bias is not None:
            nn.init.zeros_(module.bias)


def _autocast(precision: str, like: torch.Tensor) -> Any:
    """bfloat16 autocast on ``like``'s device for ``bf16``; a no-op context for ``fp32``."""
    return torch.autocast(like.device.type, dtype=torch.bfloat16, enabled=precision == "bf16")


def bf16_is_native(device: str | torch.device) -> bool:
    """Whether bfloat16 autocast runs on native kernels on ``device``.

    True on a CUDA device with bf16 and on a CPU whose oneDNN build has bf16 kernels (AVX-512
    BF16 or AMX). Elsewhere the kernels are emulated and slower than float32: on an AVX2-only
    CPU, forward and backward of the image encoder on one side of a batch of 32 pairs (256
    frames of 128×128) took 6.7 s in bf16 against 0.95 s in fp32. A whole training update (both
    sides) costs 2.0 s in fp32 there, and 0.57 s in bf16 on a CPU with AVX-512 BF16.
    """
    kind = torch.device(device).type
    if kind == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    if kind == "cpu":
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    return False


def _time_weights(steps: int, discount: float, like: torch.Tensor) -> torch.Tensor:
    """(T,) weights γ^t for the discounted sum; all ones when γ = 1."""
    return discount ** torch.arange(steps, dtype=like.dtype, device=like.device)


class StateEncoder(nn.Module):
    """MLP on concat(s, a): Linear(in, H) → ReLU → Linear(H, H) → ReLU → Linear(H, D).

    Orthogonal init (gain 1), zero biases, no output activation. Observations are z-scored with
    stored statistics (identity until :meth:`set_normalization` is called).

    Args:
        obs_dim: Observation width O.
        act_dim: Action width A.
        embed_dim: Output width D (the language encoder's width, or 1 for a scalar reward).
        hidden: Hidden layer widths (docs/method.md: [512, 512]; the BT baseline [256, 256]).
    """

    obs_mean: torch.Tensor
    obs_std: torch.Tensor

    def __init__(
        self, obs_dim: int, act_dim: int, embed_dim: int, hidden: Sequence[int] = (512, 512)
    ) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.embed_dim = obs_dim, act_dim, embed_dim
        self.hidden_dims = tuple(int(h) for h in hidden)
        layers: list[nn.Module] = []
        width = obs_dim + act_dim
        for h in self.hidden_dims:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        self.trunk = nn.Sequential(*layers)
        self.head = nn.Linear(width, embed_dim)
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))
        self.precision = "fp32"
        self.apply(_orthogonal_init)

    def set_precision(self, precision: str) -> None:
        """``fp32`` or ``bf16`` (autocast) for the hidden layers; not part of the checkpoint."""
        self.precision = precision

    def set_normalization(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Store z-scoring statistics, each of shape (O,).

        A feature that was constant in training (std below 1e-6) is centred but not scaled:
        clamping its std at 1e-6 multiplied any later change of it by a million (a goal slot
        zeroed in training and filled at inference then decided the reward alone). In
        training such a feature is at its mean either way, so training is unchanged.
        """
        self.obs_mean.copy_(mean)
        self.obs_std.copy_(torch.where(std < 1e-6, torch.ones_like(std), std))

    def hidden(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Last hidden layer, (B, T, H), from obs (B, T, O) and act (B, T, A)."""
        obs = (obs - self.obs_mean) / self.obs_std
        x = torch.cat([obs, act], dim=-1)
        if self.precision == "fp32" or not self.training:
            return self.trunk(x)
        with _autocast(self.precision, x):
            return self.trunk(x).float()

    def step_embeddings(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Per-step embeddings e_t, (B, T, D)."""
        return self.head(self.hidden(obs, act))

    def segment_embedding(
        self, obs: torch.Tensor, act: torch.Tensor, discount: float = 1.0
    ) -> torch.Tensor:
        """φ = Σ_t γ^t e_t, (B, D), summing the hidden layer before the linear head (exact)."""
        h = self.hidden(obs, act)  # (B, T, H)
        if discount == 1.0:
            pooled, weight = h.sum(1), float(h.shape[1])
        else:
            w = _time_weights(h.shape[1], discount, h)
            pooled, weight = torch.einsum("bth,t->bh", h, w), float(w.sum())
        return pooled @ self.head.weight.T + weight * self.head.bias

    def config(self) -> dict[str, Any]:
        """Constructor arguments, for checkpoints."""
        return {
            "kind": "state",
            "obs_shape": [self.obs_dim],
            "act_dim": self.act_dim,
            "embed_dim": self.embed_dim,
            "hidden": list(self.hidden_dims),
        }


class ImageEncoder(nn.Module):
    """DrQ-v2-style encoder on RGB frames, then the state MLP on concat(feature, action).

    x/255 − 0.5 → Conv(3→32, 3×3, s2) → ReLU → Conv(32→32, s2) → ReLU → Conv(32→32, s1) → ReLU
    → Conv(32→32, s1) → ReLU → flatten → Linear(·, 100) → LayerNorm → Tanh → concat(a) → MLP.

    Args:
        image_shape: (H, W, 3) of the uint8 frames.
        act_dim: Action width A.
        embed_dim: Output width D.
        hidden: Hidden widths of the MLP.
        feature_dim: Width of the image feature (100 in DrQ-v2).
    """

    def __init__(
        self,
        image_shape: Sequence[int],
        act_dim: int,
        embed_dim: int,
        hidden: Sequence[int] = (512, 512),
        feature_dim: int = 100,
    ) -> None:
        super().__init__()
        height, width, channels = (int(s) for s in image_shape)
        if channels != 3:
            raise ValueError(f"ImageEncoder: expected (H, W, 3) frames, got {tuple(image_shape)}")
        self.image_shape = (height, width, channels)
        self.act_dim, self.embed_dim, self.feature_dim = act_dim, embed_dim, feature_dim
        self.conv = nn.Sequential(
            nn.Conv2d(3, 32, 3, stride=2),
            nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=2),
            nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=1),
            nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        side_h, side_w = height, width
        for stride in (2, 2, 1, 1):
            side_h, side_w = (side_h - 3) // stride + 1, (side_w - 3) // stride + 1
        self.project = nn.Sequential(
            nn.Linear(32 * side_h * side_w, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh()
        )
        self.mlp = StateEncoder(feature_dim, act_dim, embed_dim, hidden)
        self.precision = "fp32"
        self.apply(_orthogonal_init)

    def set_precision(self, precision: str) -> None:
        """``fp32`` or ``bf16`` (autocast) for the convolutions and the MLP's hidden layers."""
        self.precision = precision
        self.mlp.set_precision(precision)

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        """Image features (B, T, F) from uint8 frames (B, T, H, W, 3)."""
        b, t = obs.shape[:2]
        x = obs.reshape(b * t, *self.image_shape).permute(0, 3, 1, 2).float() / 255.0 - 0.5
        with _autocast(self.precision if self.training else "fp32", x):
            maps = self.conv(x)
        return self.project(maps.float()).reshape(b, t, self.feature_dim)

    def hidden(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Last hidden layer of the MLP, (B, T, H)."""
        return self.mlp.hidden(self.features(obs), act)

    @property
    def head(self) -> nn.Linear:
        """The final linear layer."""
        return self.mlp.head

    def step_embeddings(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Per-step embeddings e_t, (B, T, D)."""
        return self.mlp.head(self.hidden(obs, act))

    def segment_embedding(
        self, obs: torch.Tensor, act: torch.Tensor, discount: float = 1.0
    ) -> torch.Tensor:
        """φ = Σ_t γ^t e_t, (B, D)."""
        return self.mlp.segment_embedding(self.features(obs), act, discount)

    def config(self) -> dict[str, Any]:
        """Constructor arguments, for checkpoints."""
        return {
            "kind": "image",
            "obs_shape": list(self.image_shape),
            "act_dim": self.act_dim,
            "embed_dim": self.embed_dim,
            "hidden": list(self.mlp.hidden_dims),
            "feature_dim": self.feature_dim,
        }


TrajectoryEncoder = StateEncoder | ImageEncoder


def build_trajectory_encoder(config: dict[str, Any]) -> TrajectoryEncoder:
    """Rebuild an encoder from its :meth:`config` dict."""
    kind = config["kind"]
    if kind == "state":
        return StateEncoder(
            int(math.prod(config["obs_shape"])),
            config["act_dim"],
            config["embed_dim"],
            config["hidden"],
        )
    if kind == "image":
        return ImageEncoder(
            config["obs_shape"],
            config["act_dim"],
            config["embed_dim"],
            config["hidden"],
            config.get("feature_dim", 100),
        )
    raise ValueError(f"unknown trajectory encoder kind {kind!r}")
