"""The library's sub-commands of ``recouple``: train, eval and score.

The experiments' commands (``recouple bench ...``, ``recouple simulate``) are in
:mod:`experiments.cli`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from recouple_core.checkpoint import load_checkpoint, save_checkpoint
from recouple_core.config import ALIASES, METHODS, PRECISIONS, TrainConfig
from recouple_core.dataset import DatasetError, PreferenceData, concat_preferences, load_preferences
from recouple_core.encoders.language import load_language_encoder
from recouple_core.inference import RewardScorer
from recouple_core.reward.losses import LossWeights
from recouple_core.training.data import PairTensors
from recouple_core.training.evaluation import accuracy_by_task
from recouple_core.training.fit import FitResult, fit, task_subset

TASKS_INDEX = "tasks.json"  # written by per-task (BT) runs: task text -> sub-directory


def at_least_one(text: str) -> int:
    """argparse type: an integer ≥ 1 (``--seeds 0`` would train nothing)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def register(subparsers: Any) -> None:
    """Add ``train``, ``eval`` and ``score`` to the ``recouple`` parser."""
    _add_train(subparsers)
    _add_eval(subparsers)
    _add_score(subparsers)


def add_encoder_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--encoder", default="minilm", help="minilm (default), hf:PATH or hashing:D")
    p.add_argument("--cache-dir", type=Path, help="on-disk embedding cache directory")


def _add_train(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "train",
        help="train a reward model on preference files",
        description="Train a reward model. Writes the selected checkpoint to OUT (and OUT/final "
        "when --select best), with history.json. The single-task 'bt' method trains one model "
        "per task into OUT/<task>/.",
    )
    p.add_argument("data", nargs="+", type=Path, help="preference .npz file(s)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--method", default="recouple-ic", choices=[*METHODS, *ALIASES])
    p.add_argument("--val", nargs="*", type=Path, default=[], help="validation file(s)")
    p.add_argument(
        "--val-fraction", type=float, default=0.1, help="held out from the data if no --val"
    )
    defaults = TrainConfig()
    p.add_argument("--max-updates", type=int, default=defaults.max_updates)
    p.add_argument("--batch-size", type=int, default=defaults.batch_size)
    p.add_argument("--lr", type=float, default=defaults.lr)
    p.add_argument("--seed", type=int, default=defaults.seed)
    p.add_argument("--eval-every", type=int, default=defaults.eval_every)
    p.add_argument("--patience", type=int, help="early stopping: validation passes")
    p.add_argument("--select", choices=["best", "final"], default=defaults.select)
    p.add_argument("--hidden", default="512,512", help="MLP hidden widths, comma-separated")
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--precision",
        choices=PRECISIONS,
        default=defaults.precision,
        help="bf16: bfloat16 autocast in the encoder's hidden layers while training (faster on "
        "CPUs with AVX-512 BF16 and on GPUs; numbers differ slightly from fp32)",
    )
    w = LossWeights()
    p.add_argument("--alpha", type=float, default=w.alpha)
    p.add_argument("--lambda-ratio", type=float, default=w.lambda_ratio)
    p.add_argument("--lambda-eq", type=float, default=w.lambda_eq)
    p.add_argument("--lambda-ineq", type=float, default=w.lambda_ineq)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_encoder_args(p)
    p.set_defaults(handler=run_train)


def _add_eval(subparsers: Any) -> None:
    p = subparsers.add_parser("eval", help="reward accuracy of a checkpoint on preference files")
    p.add_argument("checkpoint", type=Path)
    p.add_argument("data", nargs="+", type=Path)
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--cache-dir", type=Path)
    p.set_defaults(handler=run_eval)


def _add_score(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "score",
        help="per-step rewards of trajectories, as JSON",
        description="TRAJECTORY is an .npz or .json file with 'obs' ((T, O) or (N, T, O)) and "
        "'act' ((T, A) or (N, T, A)).",
    )
    p.add_argument("checkpoint", type=Path)
    p.add_argument("trajectory", type=Path)
    p.add_argument("--task", required=True, help="task text")
    p.add_argument("--rationale", help="also report the parts along and orthogonal to it")
    p.add_argument("--cache-dir", type=Path)
    p.set_defaults(handler=run_score)


def fail(message: str) -> int:
    """Print ``message`` as the command's error and return the usage-error status (2)."""
    print(f"recouple: error: {message}", file=sys.stderr)
    return 2


def _load_all(paths: list[Path]) -> PreferenceData:
    return concat_preferences([load_preferences(p) for p in paths])


def _split(data: PreferenceData, fraction: float, seed: int) -> tuple[PreferenceData, ...]:
    rng = np.random.default_rng(seed)
    order = rng.permutation(data.n_pairs)
    n_val = max(1, round(fraction * data.n_pairs))
    return data.subset(np.sort(order[n_val:])), data.subset(np.sort(order[:n_val]))


def _config(args: argparse.Namespace) -> TrainConfig:
    return TrainConfig(
        method=args.method,
        max_updates=args.max_updates,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        eval_every=args.eval_every,
        patience=args.patience,
        select=args.select,
        hidden=tuple(int(h) for h in args.hidden.split(",")),
        device=args.device,
        precision=args.precision,
        weights=LossWeights(args.alpha, args.lambda_ratio, args.lambda_eq, args.lambda_ineq),
    )


def run_train(args: argparse.Namespace) -> int:
    """``recouple train``."""
    try:
        config = _config(args)
        data = _load_all(args.data)
        if args.val:
            train, val = data, _load_all(args.val)
        else:
            train, val = _split(data, args.val_fraction, config.seed)
        encoder = load_language_encoder(args.encoder, cache_dir=args.cache_dir)
    except (DatasetError, ValueError) as exc:
        return fail(str(exc))
    result = fit(train, {"val": val}, config, encoder, progress=not args.quiet)
    _save_fit(result, args.out, encoder.spec, encoder.dim, train)
    for name, res in result.models.items():
        label = name or config.method
        print(f"{label}: {json.dumps(res.metrics())}")
    print(f"saved to {args.out}")
    return 0


def _save_fit(result: FitResult, out: Path, spec: str, dim: int, train: PreferenceData) -> None:
    index = {}
    for name, res in result.models.items():
        target = out if name is None else out / name
        data = train if name is None else task_subset(train, name)
        extra = {
            "method": result.config.method,
            "train": result.config.to_dict(),
            "task_texts": list(data.task_texts),
            "task_names": list(data.task_names),
            "data": {"n_pairs": data.n_pairs, "segment_length": data.segment_length},
            "metrics": res.metrics(),
        }
        save_checkpoint(target, res.model, encoder_spec=spec, encoder_dim=dim, extra=extra)
        if res.final_state is not None:
            res.model.load_state_dict(res.final_state)
            save_checkpoint(
                target / "final",
                res.model,
                encoder_spec=spec,
                encoder_dim=dim,
                extra={**extra, "selected": "final"},
            )
        (target / "history.json").write_text(json.dumps(res.history, indent=1))
        if name is not None:
            index[data.task_texts[0]] = name
    if index:
        (out / TASKS_INDEX).write_text(json.dumps(index, indent=1))


def run_eval(args: argparse.Namespace) -> int:
    """``recouple eval``."""
    try:
        data = _load_all(args.data)
        per_task = _evaluate_checkpoint(args.checkpoint, data, args.cache_dir)
    except (DatasetError, ValueError) as exc:
        return fail(str(exc))
    if args.json:
        print(json.dumps(per_task, indent=1))
        return 0
    print("| task | accuracy |\n|---|---|")
    for task, acc in per_task.items():
        print(f"| {task} | {acc:.3f} |")
    if per_task:
        print(f"| mean | {sum(per_task.values()) / len(per_task):.3f} |")
    return 0


def _evaluate_checkpoint(path: Path, data: PreferenceData, cache: Path | None) -> dict[str, float]:
    index_file = path / TASKS_INDEX
    if index_file.is_file():
        index: dict[str, str] = json.loads(index_file.read_text())
        out: dict[str, float] = {}
        for k, text in enumerate(data.task_texts):
            if text not in index:
                raise ValueError(f"task {text!r} has no single-task model in {path}")
            out.update(
                _evaluate_checkpoint(
                    path / index[text], task_subset(data, data.task_names[k]), cache
                )
            )
        return out
    ckpt = load_checkpoint(path)
    encoder = load_language_encoder(ckpt.encoder_spec, cache_dir=cache)
    return accuracy_by_task(ckpt.model, PairTensors(data, encoder))


def _read_trajectory(path: Path) -> tuple[np.ndarray, np.ndarray]:
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    if path.suffix == ".json":
        try:
            raw = json.loads(path.read_text())
            return np.asarray(raw["obs"], np.float32), np.asarray(raw["act"], np.float32)
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: expected JSON with numeric 'obs' and 'act' ({exc})") from exc
    try:
        with np.load(path, allow_pickle=False) as npz:
            return npz["obs"], npz["act"].astype(np.float32)
    except (OSError, KeyError, ValueError) as exc:
        raise ValueError(f"{path}: expected an .npz with 'obs' and 'act' ({exc})") from exc


def run_score(args: argparse.Namespace) -> int:
    """``recouple score``."""
    try:
        path = args.checkpoint
        if (path / TASKS_INDEX).is_file():
            index = json.loads((path / TASKS_INDEX).read_text())
            if args.task not in index:
                raise ValueError(f"task {args.task!r} has no single-task model in {path}")
            path = path / index[args.task]
        ckpt = load_checkpoint(path)
        encoder = load_language_encoder(ckpt.encoder_spec, cache_dir=args.cache_dir)
        obs, act = _read_trajectory(args.trajectory)
        result = RewardScorer(ckpt.model, encoder).score(obs, act, args.task, args.rationale)
    except ValueError as exc:
        return fail(str(exc))
    out: dict[str, Any] = {
        "step_rewards": result.step_rewards.tolist(),
        "returns": result.returns.tolist(),
    }
    if result.aligned is not None and result.orthogonal is not None:
        out["aligned"], out["orthogonal"] = result.aligned.tolist(), result.orthogonal.tolist()
    print(json.dumps(out))
    return 0
