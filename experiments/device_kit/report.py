"""The run's outputs: ``jobs.csv``, ``rows.csv``, each table's report and ``summary.md``."""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from experiments.device_kit.jobs import Job
from experiments.paper.tables import write_table_report


def device_name(device: str) -> str:
    """The GPU's name, or the CPU's, with the torch version, for the reports.

    Args:
        device: A torch device.
    """
    import platform

    import torch

    if device.startswith("cuda") and torch.cuda.is_available():
        return f"{torch.cuda.get_device_name(device)} (torch {torch.__version__})"
    return f"{platform.processor() or platform.machine()} CPU (torch {torch.__version__})"


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """Write ``rows`` to ``path``, their columns in the order they first appear.

    Args:
        path: The CSV file.
        rows: Rows as column → value.
    """
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


class Reports:
    """The run's outputs, rewritten as jobs end.

    Args:
        kit: ``kit.json``'s content (its budget as the run's reports give it).
        out_dir: The report directory (created).
        header: Lines every table report starts with.
    """

    def __init__(self, kit: Mapping[str, Any], out_dir: Path, header: list[str]) -> None:
        self.kit = kit
        self.out_dir = out_dir
        self.header = header
        self.rows: list[dict[str, Any]] = []
        self.jobs: list[dict[str, Any]] = []
        out_dir.mkdir(parents=True, exist_ok=True)

    def add(self, result: Mapping[str, Any], estimate: float) -> None:
        """Record one ended job; rewrite ``jobs.csv`` and, if it gave rows, its table's reports.

        Args:
            result: What :func:`~experiments.device_kit.jobs.run_job` returned.
            estimate: The plan's estimate of the job's seconds.
        """
        job: Job = result["job"]
        self.rows += result["rows"]
        seconds = result.get("seconds")
        self.jobs.append(
            {
                "job": job.name,
                "kind": job.kind,
                "updates": job.max_updates,
                "status": result["status"],
                "estimated_s": round(estimate, 1),
                "seconds": round(seconds, 1) if seconds is not None else "",
            }
        )
        write_csv(self.out_dir / "jobs.csv", self.jobs)
        if result["rows"]:
            write_csv(self.out_dir / "rows.csv", self.rows)
            self.table(job.table)

    def plan(self, planned: Sequence[tuple[Job, float]], left_out: Sequence[Job]) -> None:
        """Write ``plan.csv``: the planned jobs with their estimates, then those left out.

        Args:
            planned: The planned jobs and their estimated seconds.
            left_out: The jobs that would have ended after the deadline.
        """
        write_csv(
            self.out_dir / "plan.csv",
            [{"job": j.name, "kind": j.kind, "estimated_s": round(e, 1)} for j, e in planned]
            + [{"job": j.name, "kind": j.kind, "estimated_s": "left out"} for j in left_out],
        )

    def table(self, name: str) -> None:
        """Rewrite table ``name``'s ``results.{csv,md,png}`` from the rows so far.

        Args:
            name: A table of the kit.
        """
        entry = self.kit["tables"][name]
        rows = [
            {k: v for k, v in r.items() if k != "table"} for r in self.rows if r["table"] == name
        ]
        done = sorted({(r["method"], r["seed"], r["setting"]) for r in rows})
        models = ", ".join(f"{m} seed {s}{' ' + st if st else ''}" for m, s, st in done)
        notes = [
            *self.header,
            f"Profile: {self.kit['budget']} (data packed {self.kit['created']}, data seed 0). "
            "Final weights at the fixed budget; no selection on validation data.",
            f"Models trained: {len(done)}: {models}.",
            entry["pairs"] + ".",
            *(n for e in entry["experiments"] for n in e["notes"]),
        ]
        write_table_report(name, rows, self.out_dir / name, notes)


def write_summary(
    path: Path,
    summary: Mapping[str, Any],
    jobs: Sequence[Mapping[str, Any]],
    left_out: Sequence[Job],
    budget: str,
    command: str,
) -> None:
    """Write ``summary.md``: the device, the probes, the checks, the jobs and those left out.

    Args:
        path: The file.
        summary: The run's summary (:func:`~experiments.device_kit.run.run_kit`'s return).
        jobs: The ended jobs' rows, as in ``jobs.csv``.
        left_out: The jobs the plan left out.
        budget: The budget's description.
        command: The command line ("" for none).
    """
    lines = [
        "# Device run",
        "",
        f"Command: `{command}`" if command else "",
        f"Device: {summary['device']}; {summary['workers']} workers; deadline "
        f"{summary['deadline_s'] / 60:.1f} min; wall time {summary['seconds'] / 60:.1f} min.",
        f"Budget: {budget}.",
        f"Jobs: {summary['jobs']} in the kit, {summary['planned']} planned, "
        f"{summary['done']} done, {len(left_out)} left out (would have ended after the deadline).",
        "",
        "## Probes (every worker busy)",
        "",
        "| kind | updates | seconds | updates/s per worker | all workers | overhead s |",
        "|---|---|---|---|---|---|",
    ]
    for p in summary["probes"]:
        lines.append(
            f"| {p['kind']} | {p['updates'][0]}, {p['updates'][1]} | "
            f"{p['seconds'][0]:.1f}, {p['seconds'][1]:.1f} | {p['rate']:.0f} | "
            f"{p['rate'] * p['workers']:.0f} | {p['overhead']:.1f} |"
        )
    if summary["checks"]:
        lines += ["", "## Device checks", "", "| check | result | detail |", "|---|---|---|"]
        lines += [
            f"| {c['check']} | {c['result']} | {c.get('detail', '')} |" for c in summary["checks"]
        ]
    lines += ["", "## Jobs", "", "| job | status | estimated s | seconds |", "|---|---|---|---|"]
    lines += [f"| {j['job']} | {j['status']} | {j['estimated_s']} | {j['seconds']} |" for j in jobs]
    lines += [f"| {j.name} | left out | | |" for j in left_out]
    path.write_text("\n".join(lines) + "\n")
