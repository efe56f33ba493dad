"""Runs ``recouple bench paper`` as a user would (a subprocess) and reads its results.csv."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path


def run_paper_table(table: str, out: Path, data_dir: Path, *, timeout: int = 900) -> list[dict]:
    """One seed of ``table`` at the tiny profile with a hashing encoder; the CSV's rows.

    Fails the calling test with the command's stderr when it does not exit 0.
    """
    args = f"bench paper --table {table} --profile tiny --seeds 1 --encoder hashing:32 --quiet"
    paths = ["--out", str(out), "--data-dir", str(data_dir)]
    done = subprocess.run(
        [sys.executable, "-m", "recouple.cli", *args.split(), *paths],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert done.returncode == 0, done.stderr
    with (out / "results.csv").open() as fh:
        return list(csv.DictReader(fh))
