"""``recouple bench confound``: every method on the fast confound suite, several seeds.

Budget (fixed, no selection on validation data): ``max_updates`` updates of batch 256 with the
final weights kept; the multi-task encoder's MLP is [256, 256] here (docs/method.md's [512, 512] is
the paper profile) so that 3 seeds of 5 methods run in under three minutes on one CPU core.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from experiments.report import split_means, write_report
from recouple_core.config import TrainConfig
from recouple_core.encoders.language import LanguageEncoder
from recouple_core.synthetic.confound import make_confound_suite
from recouple_core.training.fit import evaluate, fit

METHODS = ("bt", "bt-multi", "rfp", "recouple-ec", "recouple-ic")


def run_confound(
    seeds: Sequence[int],
    encoder: LanguageEncoder,
    *,
    methods: Sequence[str] = METHODS,
    n_train: int = 1000,
    n_val: int = 100,
    max_updates: int = 200,
    hidden: tuple[int, ...] = (256, 256),
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Train and evaluate ``methods`` for each seed; returns the result rows.

    Args:
        seeds: Seeds; each seeds both the data and the training.
        encoder: Language encoder for task texts and the rationale.
        methods: Method names.
        n_train: Training pairs per task.
        n_val: Validation pairs per task and split.
        max_updates: Updates per model.
        hidden: MLP widths of the multi-task encoder.
        progress: Show a progress bar.
    """
    rows: list[dict[str, Any]] = []
    bar = tqdm(total=len(seeds) * len(methods), desc="confound", disable=not progress)
    for seed in seeds:
        suite = make_confound_suite(seed, n_train=n_train, n_val=n_val)
        for method in methods:
            config = TrainConfig(
                method=method,
                max_updates=max_updates,
                seed=seed,
                eval_every=max_updates,
                select="final",
                hidden=hidden,
            )
            result = fit(suite.train, {"id": suite.val_id}, config, encoder, progress=False)
            accs = evaluate(result, {"id": suite.val_id, "ood": suite.val_ood}, encoder)
            for split, per_task in accs.items():
                rows += [
                    {"method": method, "task": t, "split": split, "seed": seed, "accuracy": a}
                    for t, a in per_task.items()
                ]
            bar.update()
    bar.close()
    return rows


def ec_margin(rows: Sequence[dict[str, Any]]) -> list[float]:
    """Per seed: ReCouPLe-EC's mean OOD accuracy minus BT-Multi's."""
    means = split_means(rows)
    ec, bt = means["recouple-ec"][("", "ood")], means["bt-multi"][("", "ood")]
    return [float(a - b) for a, b in zip(ec, bt, strict=True)]


def write_confound_report(
    rows: Sequence[dict[str, Any]], out_dir: Path, *, seconds: float, max_updates: int
) -> dict[str, Path]:
    """results.csv / .md / .png with the suite's description and the EC − BT-Multi margins."""
    notes = [
        "Synthetic two-object scenes (recouple_core/synthetic/confound.py): size is causal,",
        "colour is perfectly correlated with it in training (task-dependent) and swapped in OOD.",
        f"Budget: {max_updates} updates × 256 pairs, final weights, 1000 train / 100 val pairs",
        f"per task and split, 4 tasks. Wall time: {seconds:.0f} s.",
    ]
    if {"recouple-ec", "bt-multi"} <= {r["method"] for r in rows}:
        margins = ec_margin(rows)
        notes.append(
            "ReCouPLe-EC − BT-Multi, mean OOD accuracy per seed: "
            + ", ".join(f"{m:+.3f}" for m in margins)
            + f" (min {np.min(margins):+.3f})."
        )
    return write_report(rows, out_dir, title="Confound suite", notes=notes)


def timed_run(seeds: Sequence[int], encoder: LanguageEncoder, **kwargs: Any) -> tuple[list, float]:
    """:func:`run_confound` and its wall time in seconds."""
    start = time.perf_counter()
    rows = run_confound(seeds, encoder, **kwargs)
    return rows, time.perf_counter() - start
