"""The benchmark report: CSV, Markdown (ours beside the paper's) and the PNG."""

from __future__ import annotations

import csv
from pathlib import Path

from experiments.report import write_report


def _rows() -> list[dict[str, object]]:
    rows: list[dict[str, object]] = []
    for seed, (a, b) in enumerate(((0.9, 0.7), (0.8, 0.5))):
        for setting, methods in (("original", ("bt", "ec")), ("diversified", ("ec",))):
            for method in methods:
                for task, acc in (("pick", a), ("place", b)):
                    rows.append(
                        {
                            "setting": setting,
                            "method": method,
                            "task": task,
                            "split": "ood",
                            "seed": seed,
                            "accuracy": acc,
                        }
                    )
    return rows


def test_report_means_stds_paper_numbers_and_missing_cells(tmp_path: Path) -> None:
    paper = {"ec": {("original", "ood", "pick"): 0.82}}
    paths = write_report(_rows(), tmp_path, title="T", notes=["a note"], paper=paper)
    text = paths["md"].read_text()
    # Mean over tasks per seed: 0.8 and 0.65 -> 0.725 ± 0.075.
    assert "| bt | 0.725 ± 0.075 | – |" in text
    assert "| ec | 0.725 ± 0.075 | 0.725 ± 0.075 |" in text
    assert "0.850 ± 0.050 (0.820)" in text  # ec, original ood pick, beside the paper's
    assert "nan" not in text and "a note" in text
    assert "| method | original ood | diversified ood |" in text  # the rows' order, not sorted
    with open(paths["csv"], newline="") as fh:
        assert len(list(csv.DictReader(fh))) == len(_rows())
    assert paths["png"].stat().st_size > 1000
