"""Policy checkpoints: ``policy.safetensors`` (the actor's weights) and ``config.json``.

The JSON holds the algorithm, the actor's shape, the training configuration, the data's
provenance and the logged metrics: enough to act with nothing else. Written to a temporary
directory beside the target and renamed into place.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file

from recouple_core.checkpoint import write_checkpoint_dir
from recouple_core.policy.networks import DeterministicActor

FORMAT_VERSION = 1
KIND = "recouple-policy"
WEIGHTS = "policy.safetensors"
CONFIG = "config.json"


@dataclass(frozen=True)
class Policy:
    """A loaded deterministic policy.

    Attributes:
        actor: The actor in eval mode (no dropout).
        config: The parsed ``config.json``.
    """

    actor: DeterministicActor
    config: dict[str, Any]

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions for states: (O,) → (A,) or (B, O) → (B, A), float32 in (-1, 1).

        Raises:
            ValueError: If the last axis is not the policy's observation width.
        """
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape[-1:] != (self.actor.obs_dim,) or obs.ndim not in (1, 2):
            raise ValueError(
                f"obs: expected (O,) or (B, O), O = {self.actor.obs_dim}, got {obs.shape}"
            )
        device = next(self.actor.parameters()).device
        action = self.actor(torch.as_tensor(obs, device=device).reshape(-1, obs.shape[-1]))
        return action.cpu().numpy().reshape(*obs.shape[:-1], self.actor.act_dim)


def save_policy(
    path: str | Path, actor: DeterministicActor, *, algorithm: str, extra: dict[str, Any]
) -> Path:
    """Write a policy checkpoint directory atomically and return its path.

    Args:
        path: Target directory (replaced if it exists).
        actor: The trained actor.
        algorithm: ``iql`` or ``bc``.
        extra: Further JSON-serialisable entries (training config, data, metrics).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    config = {
        "kind": KIND,
        "format_version": FORMAT_VERSION,
        "algorithm": algorithm,
        "actor": {
            "obs_dim": actor.obs_dim,
            "act_dim": actor.act_dim,
            "hidden": list(actor.hidden_dims),
            "dropout": actor.dropout,
        },
        **extra,
    }
    state = {k: v.detach().cpu().contiguous() for k, v in actor.state_dict().items()}
    return write_checkpoint_dir(path, state, config, weights=WEIGHTS)


def load_policy(path: str | Path, device: str = "cpu") -> Policy:
    """Load a directory written by :func:`save_policy`.

    Raises:
        ValueError: If the directory is not a policy checkpoint of a known format version.
    """
    path = Path(path)
    if not (path / WEIGHTS).is_file() or not (path / CONFIG).is_file():
        raise ValueError(f"{path}: not a policy checkpoint (needs {WEIGHTS} and {CONFIG})")
    config = json.loads((path / CONFIG).read_text())
    if config.get("kind") != KIND or config.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: not a policy checkpoint of format {FORMAT_VERSION}")
    shape = config["actor"]
    actor = DeterministicActor(
        shape["obs_dim"], shape["act_dim"], shape["hidden"], shape["dropout"]
    )
    actor.load_state_dict(load_file(str(path / WEIGHTS), device="cpu"))
    return Policy(actor.to(torch.device(device)).eval(), config)
