"""Fit a named method on a dataset and evaluate it per task and split.

Multi-task methods train one language-conditioned model on all tasks. The single-task BT
baseline trains one scalar model per task on that task's pairs; evaluation then routes each
task's pairs to its own model.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from recouple_core.config import TrainConfig
from recouple_core.dataset import PreferenceData
from recouple_core.encoders.language import LanguageEncoder
from recouple_core.training.data import PairTensors
from recouple_core.training.evaluation import accuracy_by_task
from recouple_core.training.trainer import ProgressCallback, RewardTrainer, TrainResult


@dataclass
class FitResult:
    """Trained model(s) of one method.

    Attributes:
        config: The run configuration.
        models: ``{None: result}`` for a multi-task method, ``{task name: result}`` for BT.
    """

    config: TrainConfig
    models: dict[str | None, TrainResult] = field(default_factory=dict)


def task_subset(data: PreferenceData, name: str) -> PreferenceData:
    """The pairs of the task called ``name``, with a one-task table."""
    return data.select_tasks([name])


def fit(
    train: PreferenceData,
    val: Mapping[str, PreferenceData],
    config: TrainConfig,
    encoder: LanguageEncoder,
    *,
    progress: bool = True,
    callback: ProgressCallback | None = None,
) -> FitResult:
    """Train ``config.method`` on ``train``; the first ``val`` split drives selection.

    Args:
        train: Training pairs (one or several tasks).
        val: Validation splits by name (may be empty).
        config: Run configuration.
        encoder: Frozen language encoder.
        progress: Show progress bars.
        callback: Called after every validation pass.
    """
    trainer = RewardTrainer(config, encoder.dim, progress=progress, callback=callback)
    out = FitResult(config)
    if not config.spec.per_task:
        tensors = {k: PairTensors(v, encoder, config.device) for k, v in val.items()}
        out.models[None] = trainer.train(PairTensors(train, encoder, config.device), tensors)
        return out
    for name in train.task_names:
        task_val = {
            k: PairTensors(task_subset(v, name), encoder, config.device)
            for k, v in val.items()
            if name in v.task_names
        }
        sub = PairTensors(task_subset(train, name), encoder, config.device)
        out.models[name] = trainer.train(sub, task_val)
    return out


def evaluate(
    result: FitResult, splits: Mapping[str, PreferenceData], encoder: LanguageEncoder
) -> dict[str, dict[str, float]]:
    """Reward accuracy ``{split: {task: accuracy}}`` of the fitted model(s)."""
    out: dict[str, dict[str, float]] = {}
    for split, data in splits.items():
        if None in result.models:
            pairs = PairTensors(data, encoder, result.config.device)
            out[split] = accuracy_by_task(result.models[None].model, pairs)
            continue
        out[split] = {}
        for name, res in result.models.items():
            assert name is not None
            if name in data.task_names:
                pairs = PairTensors(task_subset(data, name), encoder, result.config.device)
                out[split].update(accuracy_by_task(res.model, pairs))
    return out
