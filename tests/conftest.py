"""Shared fixtures: a seeded rng, single-threaded torch, offline model loading."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
torch.set_num_threads(1)


@pytest.fixture
def rng() -> np.random.Generator:
    """A numpy Generator seeded with 0."""
    return np.random.default_rng(0)
