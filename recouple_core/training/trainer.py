"""The reward-model trainer (docs/method.md §5): Adam, constant LR, shuffled epochs, seeded.

Budget, early stopping and which checkpoint is returned are explicit choices of
:class:`~recouple_core.config.TrainConfig` and are reported in :class:`TrainResult`.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from tqdm.auto import tqdm

from recouple_core.config import TrainConfig
from recouple_core.encoders.trajectory import ImageEncoder, StateEncoder
from recouple_core.reward.losses import LOSSES, RewardLoss
from recouple_core.reward.model import RewardModel
from recouple_core.seeding import seed_everything
from recouple_core.training.data import PairBatch, PairTensors
from recouple_core.training.evaluation import accuracy_by_task, mean_accuracy

# Called after every validation pass with (update, metrics); the worker reports progress here.
ProgressCallback = Callable[[int, dict[str, Any]], None]


@dataclass
class TrainResult:
    """What a run produced.

    Attributes:
        model: The selected weights (``config.select``: best or final).
        config: The run's configuration.
        history: One entry per validation pass: update, loss terms, per-split accuracies.
        best_update: Update whose validation accuracy was best (None without validation).
        final_update: Number of updates actually made.
        stopped_early: Whether patience ran out before the budget.
        selected: ``best`` or ``final``: which weights ``model`` holds.
        final_state: State dict of the last update (kept when ``best`` is selected).
    """

    model: RewardModel
    config: TrainConfig
    history: list[dict[str, Any]] = field(default_factory=list)
    best_update: int | None = None
    final_update: int = 0
    stopped_early: bool = False
    selected: str = "final"
    final_state: dict[str, torch.Tensor] | None = None

    def metrics(self) -> dict[str, Any]:
        """Summary for checkpoints: selection, budget, last and best validation accuracies."""
        last = self.history[-1] if self.history else {}
        best = next((h for h in self.history if h["update"] == self.best_update), last)
        return {
            "selected": self.selected,
            "best_update": self.best_update,
            "final_update": self.final_update,
            "stopped_early": self.stopped_early,
            "final": {k: v for k, v in last.items() if k.startswith("acc")},
            "best": {k: v for k, v in best.items() if k.startswith("acc")},
        }

    def curve_rows(self, splits: Iterable[str]) -> list[dict[str, Any]]:
        """The learning curve as flat rows: ``update, split, task, accuracy`` for every
        validation pass, split of ``splits`` and task (for CSV files and plots)."""
        return [
            {"update": entry["update"], "split": split, "task": task, "accuracy": acc}
            for entry in self.history
            for split in splits
            for task, acc in entry[f"acc_{split}"].items()
        ]


def build_model(config: TrainConfig, train: PairTensors, embed_dim: int) -> RewardModel:
    """A fresh model for ``config.method`` with input statistics from ``train``."""
    data = train.data
    conditioned = config.spec.conditioned
    width = embed_dim if conditioned else 1
    hidden = config.hidden if conditioned else config.scalar_hidden
    encoder: StateEncoder | ImageEncoder
    if data.is_image:
        encoder = ImageEncoder(data.obs_shape, data.act_dim, width, hidden)
    else:
        encoder = StateEncoder(data.obs_shape[0], data.act_dim, width, hidden)
        if config.normalize_obs:
            encoder.set_normalization(*train.observation_stats())
    encoder.set_precision(config.precision)
    return RewardModel(encoder, conditioned=conditioned, discount=config.discount).to(train.device)


def loss_step(model: RewardModel, loss_fn: RewardLoss, batch: PairBatch) -> Any:
    """Forward both segments in one pass and evaluate the loss."""
    n = batch.label.shape[0]
    values = model.segment_values(
        torch.cat([batch.obs_a, batch.obs_b]),
        torch.cat([batch.act_a, batch.act_b]),
        torch.cat([batch.theta, batch.theta]),
        torch.cat([batch.psi, batch.psi]),
        torch.cat([batch.has_reason, batch.has_reason]),
    )
    a = type(values)(*(v[:n] for v in values))
    b = type(values)(*(v[n:] for v in values))
    return loss_fn(a, b, batch.label, batch.has_reason)


class RewardTrainer:
    """Trains one reward model.

    Args:
        config: The run configuration.
        embed_dim: Language embedding width D.
        progress: Show a tqdm progress bar.
        callback: Called after each validation pass.
    """

    def __init__(
        self,
        config: TrainConfig,
        embed_dim: int,
        *,
        progress: bool = True,
        callback: ProgressCallback | None = None,
    ) -> None:
        self.config = config
        self.embed_dim = embed_dim
        self.progress = progress
        self.callback = callback

    def train(
        self, train: PairTensors, val: Mapping[str, PairTensors] | None = None
    ) -> TrainResult:
        """Run the budget (or until patience runs out) and return the selected model.

        Args:
            train: Training pairs.
            val: Validation splits by name. The first split drives selection and early
                stopping; the others are only reported.
        """
        cfg = self.config
        seed_everything(cfg.seed)
        generator = torch.Generator(device="cpu").manual_seed(cfg.seed)
        model = build_model(cfg, train, self.embed_dim)
        loss_fn = LOSSES[cfg.spec.loss](cfg.weights)
        optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        result = TrainResult(model=model, config=cfg, selected=cfg.select)
        best_acc, best_state, stale = -1.0, None, 0
        # The permutation is drawn on the CPU (the same numbers on every device) and moved
        # once per epoch, so that a batch's index needs no transfer.
        order = torch.randperm(len(train), generator=generator).to(train.device)
        cursor = 0
        bar = tqdm(total=cfg.max_updates, disable=not self.progress, desc=cfg.method, leave=False)
        for update in range(1, cfg.max_updates + 1):
            if cursor + cfg.batch_size > len(train) and cursor > 0:
                order = torch.randperm(len(train), generator=generator).to(train.device)
                cursor = 0
            index = order[cursor : cursor + cfg.batch_size]
            cursor += cfg.batch_size
            out = loss_step(model, loss_fn, train.batch(index))
            optimizer.zero_grad(set_to_none=True)
            out.loss.backward()
            optimizer.step()
            bar.update()
            if not val or (update % cfg.eval_every and update != cfg.max_updates):
                continue
            terms = {k: float(v) for k, v in out.terms.items()}
            entry = self._evaluate(model, val, update, float(out.loss.detach()), terms)
            result.history.append(entry)
            bar.set_postfix(loss=f"{entry['loss']:.3f}", acc=f"{entry['acc']:.3f}")
            if entry["acc"] > best_acc:
                best_acc, stale, result.best_update = entry["acc"], 0, update
                best_state = copy.deepcopy(model.state_dict())
            else:
                stale += 1
            if self.callback is not None:
                self.callback(update, entry)
            if cfg.patience is not None and stale >= cfg.patience:
                result.stopped_early = True
                break
        bar.close()
        result.final_update = update
        self._select(result, best_state)
        return result

    def _evaluate(
        self,
        model: RewardModel,
        val: Mapping[str, PairTensors],
        update: int,
        loss: float,
        terms: dict[str, float],
    ) -> dict[str, Any]:
        entry: dict[str, Any] = {"update": update, "loss": loss, "terms": terms}
        for i, (name, pairs) in enumerate(val.items()):
            per_task = accuracy_by_task(model, pairs)
            entry[f"acc_{name}"] = per_task
            if i == 0:
                entry["acc"] = mean_accuracy(per_task)
        return entry

    def _select(self, result: TrainResult, best_state: dict[str, torch.Tensor] | None) -> None:
        if result.selected == "best" and best_state is not None:
            result.final_state = copy.deepcopy(result.model.state_dict())
            result.model.load_state_dict(best_state)
        elif result.selected == "best":
            result.selected = "final"  # no validation data: nothing to select by
