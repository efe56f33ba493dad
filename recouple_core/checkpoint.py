"""Checkpoints: ``model.safetensors`` (weights, including input statistics) and ``config.json``.

The JSON records everything needed to score with nothing else: the encoder spec and width, the
network shape, the input normalisation statistics, the method and its hyper-parameters, the task
texts seen in training, a data summary and the metrics. No pickled objects.

A checkpoint is written to a temporary directory beside the target and renamed into place, so a
crash never leaves a half-written checkpoint under the final name.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from recouple_core.encoders.trajectory import StateEncoder
from recouple_core.reward.model import RewardModel

FORMAT_VERSION = 1
WEIGHTS = "model.safetensors"
CONFIG = "config.json"


@dataclass(frozen=True)
class Checkpoint:
    """A loaded checkpoint.

    Attributes:
        model: The reward model in eval mode.
        config: The parsed ``config.json``.
    """

    model: RewardModel
    config: dict[str, Any]

    @property
    def encoder_spec(self) -> str:
        """Spec string of the language encoder the model was trained with."""
        return str(self.config["encoder"]["spec"])


def save_checkpoint(
    path: str | Path,
    model: RewardModel,
    *,
    encoder_spec: str,
    encoder_dim: int,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write a checkpoint directory atomically and return its path.

    Args:
        path: Target directory (replaced if it exists).
        model: The trained model.
        encoder_spec: Language encoder spec (``minilm``, ``hf:PATH``, ...).
        encoder_dim: Its width D.
        extra: Further JSON-serialisable entries (method, train config, data, metrics, ...).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    encoder = model.encoder
    stats = {}
    if isinstance(encoder, StateEncoder):
        stats = {"obs_mean": encoder.obs_mean.tolist(), "obs_std": encoder.obs_std.tolist()}
    config = {
        "format_version": FORMAT_VERSION,
        "encoder": {"spec": encoder_spec, "dim": encoder_dim},
        "model": model.config(),
        "normalization": stats,
        **(extra or {}),
    }
    return write_checkpoint_dir(path, state, config)


def write_checkpoint_dir(
    path: Path, state: dict[str, torch.Tensor], config: dict[str, Any], weights: str = WEIGHTS
) -> Path:
    """Write ``state`` (safetensors, as ``weights``) and ``config`` (JSON, ``config.json``) as
    directory ``path``, atomically.

    The files go to a temporary directory beside ``path``, renamed into place (replacing an
    existing ``path``), so a reader never sees half a checkpoint.
    """
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        save_file(state, str(tmp / weights))
        (tmp / CONFIG).write_text(json.dumps(config, indent=2, default=str))
        if path.exists():
            shutil.rmtree(path)
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def load_checkpoint(path: str | Path, device: str = "cpu") -> Checkpoint:
    """Load a checkpoint directory written by :func:`save_checkpoint`.

    Raises:
        ValueError: If the directory lacks a file or has an unknown format version.
    """
    path = Path(path)
    for name in (WEIGHTS, CONFIG):
        if not (path / name).is_file():
            raise ValueError(f"{path}: not a checkpoint (missing {name})")
    config = json.loads((path / CONFIG).read_text())
    if config.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: unsupported format_version {config.get('format_version')}")
    model = RewardModel.from_config(config["model"])
    model.load_state_dict(load_file(str(path / WEIGHTS), device="cpu"))
    return Checkpoint(model=model.to(torch.device(device)).eval(), config=config)
