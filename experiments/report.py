"""Benchmark results as files a person can read: CSV, Markdown and a PNG bar chart.

Rows have the columns ``method, task, split, seed, accuracy`` and optionally ``setting``. The
Markdown table shows, per method and (setting, split, task) cell, our mean ± std over seeds and,
when given, the paper's number beside it.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

Cell = tuple[str, str, str]  # (setting, split, task)
PaperNumbers = Mapping[str, Mapping[Cell, float]]  # method -> cell -> accuracy


def write_csv(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Write rows with a ``setting`` column only when some row has one."""
    columns = ["method", "task", "split", "seed", "accuracy"]
    if any(r.get("setting") for r in rows):
        columns.insert(0, "setting")
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({**row, "accuracy": f"{row['accuracy']:.4f}"})


def aggregate(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[Cell, tuple[float, float]]]:
    """``{method: {cell: (mean, std over seeds)}}``."""
    acc: dict[str, dict[Cell, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        acc[r["method"]][(r.get("setting", ""), r["split"], r["task"])].append(r["accuracy"])
    return {
        m: {c: (float(np.mean(v)), float(np.std(v))) for c, v in cells.items()}
        for m, cells in acc.items()
    }


def split_means(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[tuple[str, str], list[float]]]:
    """Per method and (setting, split): the per-seed means over tasks."""
    per_seed: dict[tuple[str, str, str, int], list[float]] = defaultdict(list)
    for r in rows:
        per_seed[(r["method"], r.get("setting", ""), r["split"], r["seed"])].append(r["accuracy"])
    out: dict[str, dict[tuple[str, str], list[float]]] = defaultdict(lambda: defaultdict(list))
    for (method, setting, split, _), values in sorted(per_seed.items()):
        out[method][(setting, split)].append(float(np.mean(values)))
    return out


def markdown_table(rows: Sequence[Mapping[str, Any]], paper: PaperNumbers | None = None) -> str:
    """One row per method, one column per cell: ``ours ± std (paper)``."""
    stats = aggregate(rows)
    cells = sorted({c for m in stats.values() for c in m}, key=_cell_order(rows))
    header = ["method", *[" ".join(p for p in c if p) for c in cells]]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for method, by_cell in stats.items():
        out = [method]
        for cell in cells:
            text = "–"
            if cell in by_cell:
                mean, std = by_cell[cell]
                text = f"{mean:.3f} ± {std:.3f}"
            ref = (paper or {}).get(method, {}).get(cell)
            out.append(text + (f" ({ref:.3f})" if ref is not None else ""))
        lines.append("| " + " | ".join(out) + " |")
    return "\n".join(lines)


def _cell_order(rows: Sequence[Mapping[str, Any]]) -> Any:
    first_seen: dict[Cell, int] = {}
    for r in rows:
        first_seen.setdefault((r.get("setting", ""), r["split"], r["task"]), len(first_seen))
    return lambda c: first_seen.get(c, len(first_seen))


def plot(rows: Sequence[Mapping[str, Any]], path: Path, paper: PaperNumbers | None = None) -> None:
    """Grouped bar chart of mean accuracy per cell and method, paper numbers as markers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stats = aggregate(rows)
    methods = list(stats)
    cells = sorted({c for m in stats.values() for c in m}, key=_cell_order(rows))
    width = 0.8 / max(len(methods), 1)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(cells) * max(1, len(methods)) / 3), 4))
    x = np.arange(len(cells))
    for i, method in enumerate(methods):
        means = [stats[method].get(c, (np.nan, 0.0))[0] for c in cells]
        stds = [stats[method].get(c, (0.0, 0.0))[1] for c in cells]
        pos = x - 0.4 + width * (i + 0.5)
        ax.bar(pos, means, width, yerr=stds, label=method, capsize=2)
        refs = [(paper or {}).get(method, {}).get(c, np.nan) for c in cells]
        if not np.all(np.isnan(refs)):
            ax.scatter(pos, refs, marker="_", s=120, color="black", zorder=3)
    ax.set_xticks(x, ["\n".join(p for p in c if p) for c in cells], fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("reward accuracy")
    title = "ours (bars, ±std over seeds)"
    ax.set_title(title + (" vs paper (black ticks)" if paper else ""))
    ax.legend(fontsize=7, ncol=min(len(methods), 5), loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(
    rows: Sequence[Mapping[str, Any]],
    out_dir: Path,
    *,
    title: str,
    notes: Sequence[str] = (),
    paper: PaperNumbers | None = None,
) -> dict[str, Path]:
    """Write results.csv, results.md and results.png into ``out_dir``; return their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {k: out_dir / f"results.{k}" for k in ("csv", "md", "png")}
    write_csv(rows, paths["csv"])
    means = split_means(rows)
    keys = _keys(rows)
    summary = ["| method | " + " | ".join(" ".join(p for p in k if p) for k in keys) + " |"]
    summary.append("|" + "---|" * (len(keys) + 1))
    for method, by_key in means.items():
        cells = [
            f"{np.mean(v):.3f} ± {np.std(v):.3f}" if v else "–"
            for v in (by_key.get(k, []) for k in keys)
        ]
        summary.append(f"| {method} | " + " | ".join(cells) + " |")
    text = [f"# {title}", "", *notes, "", "## Mean over tasks (± std over seeds)", "", *summary]
    text += ["", "## Per task" + (" (paper's number in brackets)" if paper else ""), ""]
    text.append(markdown_table(rows, paper))
    paths["md"].write_text("\n".join(text) + "\n")
    plot(rows, paths["png"], paper)
    return paths


def _keys(rows: Sequence[Mapping[str, Any]]) -> list[tuple[str, str]]:
    """(setting, split) columns in the order the rows first name them (the table's order)."""
    seen: dict[tuple[str, str], None] = {}
    for r in rows:
        seen.setdefault((r.get("setting", ""), r["split"]), None)
    return list(seen)
