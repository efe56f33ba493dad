"""What IQL and BC share: the dataset as tensors, minibatch sampling and the update loop."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import torch
from tqdm.auto import tqdm

from recouple_core.offline.transitions import TransitionData
from recouple_core.policy.networks import DeterministicActor

LOG_POINTS = 100  # metrics are recorded at about this many updates of a run


class Batch(NamedTuple):
    """A minibatch of B transitions.

    Attributes:
        obs: (B, O) states.
        actions: (B, A) actions.
        rewards: (B,) rewards.
        next_obs: (B, O) next states.
    """

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_obs: torch.Tensor


class TransitionTensors:
    """A :class:`TransitionData` moved to ``device`` once, sampled uniformly with replacement.

    Args:
        data: The transitions.
        device: Torch device.
    """

    def __init__(self, data: TransitionData, device: str | torch.device = "cpu") -> None:
        def tensor(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(a, dtype=torch.float32, device=device)

        self.all = Batch(
            tensor(data.obs), tensor(data.actions), tensor(data.rewards), tensor(data.next_obs)
        )
        self.device = torch.device(device)

    def __len__(self) -> int:
        return int(self.all.rewards.shape[0])

    def sample(self, rng: np.random.Generator, batch_size: int) -> Batch:
        """``batch_size`` transitions drawn uniformly with replacement by ``rng``."""
        index = torch.as_tensor(rng.integers(len(self), size=batch_size), device=self.device)
        return Batch(*(t[index] for t in self.all))


@dataclass
class PeriodicEvaluation:
    """Evaluate the actor every ``every`` updates and after the last one (the release: 20
    episodes every 2000 steps).

    The records are a learning curve only: training selects nothing on them, and the policy a
    run returns is the final one. An evaluation leaves torch's global generator as it found it,
    so a run's updates are the same with and without evaluations.

    Attributes:
        every: Updates between evaluations (≥ 1).
        evaluate: Maps the actor (in eval mode, no dropout) to metrics, e.g. a success rate.
        records: ``{"step": ..., **metrics}`` of each evaluation so far.
        echo: Also print each record as it comes (beside a progress bar).
    """

    every: int
    evaluate: Callable[[DeterministicActor], dict[str, float]]
    records: list[dict[str, float]] = field(default_factory=list)
    echo: bool = False

    def __post_init__(self) -> None:
        if self.every < 1:
            raise ValueError(f"every must be at least 1, got {self.every}")

    def after_update(self, step: int, steps: int, actor: DeterministicActor) -> None:
        """Evaluate ``actor`` if ``step`` (1-based) is a multiple of ``every`` or the last."""
        if step % self.every and step != steps:
            return
        was_training = actor.training
        actor.eval()
        try:
            # The evaluation may draw from torch's global generator (an in-process rollout
            # loads a checkpoint, whose network is initialised first); training's dropout
            # draws from it too, so the evaluation runs on a copy of its state.
            with torch.random.fork_rng(devices=[]):
                metrics = self.evaluate(actor)
            self.records.append({"step": float(step), **metrics})
            if self.echo:
                line = ", ".join(f"{k} {v:.4g}" for k, v in metrics.items())
                tqdm.write(f"step {step}: {line}")
        finally:
            actor.train(was_training)


def run_updates(
    update: Callable[[Batch, bool], dict[str, float]],
    data: TransitionTensors,
    *,
    steps: int,
    batch_size: int,
    rng: np.random.Generator,
    progress: bool,
    desc: str,
    after_update: Callable[[int], None] | None = None,
) -> list[dict[str, float]]:
    """Call ``update`` on ``steps`` sampled minibatches, with a progress bar.

    Args:
        update: One update on a batch; its second argument asks for the metrics (only on the
            logged steps, so the others read no tensor back).
        after_update: Called with the 1-based step after each update (periodic evaluation);
            it must not draw from ``rng``, so the minibatches do not depend on it.

    Returns:
        The metrics of every ``steps // LOG_POINTS``-th update (and the last), each with its
        ``step`` (1-based).
    """
    every = max(1, steps // LOG_POINTS)
    history: list[dict[str, float]] = []
    with tqdm(range(1, steps + 1), desc=desc, disable=not progress, mininterval=1.0) as bar:
        for step in bar:
            log = step % every == 0 or step == steps
            metrics = update(data.sample(rng, batch_size), log)
            if log:
                history.append({"step": float(step), **metrics})
                bar.set_postfix({k: f"{v:.3g}" for k, v in metrics.items()}, refresh=False)
            if after_update is not None:
                after_update(step)
    return history
