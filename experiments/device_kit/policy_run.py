"""``policy-run`` (there): the policy kit's jobs before a deadline; ``policy-eval`` (here): the
returned actors evaluated in the simulator and the table's report."""

from __future__ import annotations

import csv
import functools
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from experiments.device_kit.policy_jobs import (
    init_worker,
    policy_dir,
    policy_jobs,
    run_policy_job,
)
from experiments.device_kit.policy_pack import load_policy_kit, policy_budget
from experiments.device_kit.pool import WorkerPool
from experiments.device_kit.report import Reports, device_name
from experiments.device_kit.run import _header, _Run, execute
from experiments.paper.policy import EVAL_SEED
from experiments.paper.policy_table import METHODS, _notes, play_line, write_policy_report

RUN_FILE = "policy-run.json"
"""The run's record: the kit's description (its budget as the run trained it) and the run's
settings, all that ``policy-eval`` reads besides ``jobs.csv`` and the checkpoints."""


def run_policy_kit(
    kit_dir: Path,
    out_dir: Path,
    *,
    seeds: Sequence[int] | None = None,
    device: str = "cuda",
    workers: int = 8,
    threads: int = 1,
    deadline_s: float = 420.0,
    probe_updates: int = 500,
    max_updates: int | None = None,
    command: str = "",
    log: Any = None,
) -> dict[str, Any]:
    """Train the policy kit's jobs that fit before the deadline, each actor saved in the run.

    The reward kit's machinery (:func:`~experiments.device_kit.run.run_kit`): a probe of each
    kind of job (IQL, BC) with every worker busy, the plan in priority order
    (:func:`~experiments.device_kit.policy_jobs.policy_jobs`), ``summary.md``, ``plan.csv`` and
    ``jobs.csv``; no device checks (they test the reward models' image path). Each done job's
    actor is in ``out_dir/policies/TASK-METHOD-seedS`` (about 1.2 MB at [512, 512]).

    Args:
        kit_dir: A directory written by
            :func:`~experiments.device_kit.policy_pack.pack_policy_kit`.
        out_dir: The run directory: the reports, ``policy-run.json`` and ``policies/``.
        seeds: Training seeds (default the kit's).
        device: Torch device of every worker.
        workers: Training processes sharing the device.
        threads: Torch CPU threads per worker.
        deadline_s: Seconds from the start by which every job must have ended (probes count).
        probe_updates: Updates of the shorter probe run (the longer runs three times as many).
        max_updates: Override of the kit's budget (smoke tests; the reports say so).
        command: The command line, for the reports.
        log: File for progress lines (default stderr).

    Returns:
        The summary: probes, plan counts, jobs done, seconds.
    """
    start = time.time()
    kit = load_policy_kit(kit_dir)
    jobs = policy_jobs(kit, seeds, max_updates)
    if max_updates:
        kit["budget"] = f"{kit['budget']}; overridden: {max_updates} updates"
    out_dir.mkdir(parents=True, exist_ok=True)
    record = {
        "kit": kit,
        "seeds": sorted({j.seed for j in jobs}),
        "max_updates": max_updates,
        "device": device_name(device),
        "workers": workers,
        "deadline_s": deadline_s,
        "command": command,
    }
    (out_dir / RUN_FILE).write_text(json.dumps(record, indent=1))
    reports = Reports(kit, out_dir, _header(command, device, workers, deadline_s))
    run = _Run(
        kit,
        jobs,
        reports,
        device,
        workers,
        deadline_s,
        command,
        log or sys.stderr,
        start,
        job_fn=run_policy_job,
        probe_fn=functools.partial(run_policy_job, save=False),
    )
    with WorkerPool(workers, str(kit_dir), device, threads, init_worker, (str(out_dir),)) as pool:
        return execute(run, pool, probe_updates)


def _done_jobs(run_dir: Path) -> dict[str, dict[str, str]]:
    """``jobs.csv``'s done rows by job name (none if no job ended)."""
    path = run_dir / "jobs.csv"
    if not path.is_file():
        return {}
    with path.open() as fh:
        return {r["job"]: r for r in csv.DictReader(fh) if r["status"] == "done"}


def evaluate_policy_run(
    run_dir: Path,
    out_dir: Path,
    *,
    workers: int = 2,
    episodes: int | None = None,
    max_steps: int | None = None,
    command: str = "",
) -> dict[str, Path]:
    """Evaluate a returned run's actors in the swapped ManiSkill tasks; write the table's report.

    Each done job's final actor is evaluated by
    :func:`~recouple_core.simulators.maniskill.play.evaluate_policy` on the table's episodes
    (seeded ``EVAL_SEED`` + seed, the same for every method) and the rows go to the table's
    own report (:func:`~experiments.paper.policy_table.write_policy_report`: results.csv,
    results.md, results.png, scatter.png), with the kit's OOD reward accuracies and reward
    diagnostics and a note that the policies were trained on the device. Jobs the run did not
    finish are named in a partial note.

    Args:
        run_dir: A run directory of :func:`run_policy_kit` (``policies/`` in it).
        out_dir: The report directory (created).
        workers: Processes running evaluation episodes.
        episodes: Evaluation episodes per policy (default the kit budget's).
        max_steps: Step limit of an episode (default the kit budget's).
        command: The command line, for the report.

    Returns:
        The report's paths (``csv``, ``md``, ``png``, ``scatter``).

    Raises:
        ValueError: ``run_dir`` holds no ``policy-run.json``, or no job of it was done.
    """
    from recouple_core.simulators.maniskill.play import evaluate_policy

    path = run_dir / RUN_FILE
    if not path.is_file():
        raise ValueError(f"{run_dir}: not a policy run (no {RUN_FILE})")
    record = json.loads(path.read_text())
    kit = record["kit"]
    budget = policy_budget(kit)
    episodes, max_steps = episodes or budget.episodes, max_steps or budget.max_steps
    tasks = list(kit["play"])
    jobs = sorted(
        policy_jobs(kit, record["seeds"], record["max_updates"]),
        key=lambda j: (j.seed, tasks.index(j.setting), METHODS.index(j.method)),
    )
    done = _done_jobs(run_dir)
    rows: list[dict[str, Any]] = []
    missing = []
    start = time.perf_counter()
    for job in jobs:
        checkpoint = run_dir / policy_dir(job)
        if job.name not in done or not checkpoint.is_dir():
            missing.append(job.name)
            continue
        result = evaluate_policy(
            checkpoint,
            job.setting,
            episodes=episodes,
            seed=EVAL_SEED + job.seed,
            workers=workers,
            max_steps=max_steps,
        )
        entry = kit["jobs"][job.experiment]
        rows.append(
            {
                "task": job.setting,
                "method": job.method,
                "seed": job.seed,
                "success": result.success_rate,
                "mean_return": float(result.returns.mean()),
                "ood_accuracy": entry.get("ood_accuracy"),
                "train_s": float(done[job.name]["seconds"]),
                "eval_s": round(result.wall_s, 1),
                "curve": [],
                **entry.get("diagnostics", {}),
            }
        )
    if not rows:
        raise ValueError(f"{run_dir}: no job of the run was done")
    eval_s = time.perf_counter() - start
    steps = record["max_updates"] or budget.steps
    notes = _notes(
        setting_line=play_line(kit["table"], kit["play_meta"], "state"),
        budget=replace(budget, description=kit["budget"]),
        reward_description=kit["reward_budget"],
        seeds=record["seeds"],
        command=command,
        timing=(
            f"Device job seconds (training and saving): {sum(r['train_s'] for r in rows):.0f} "
            f"in all; evaluation here: {eval_s / 60:.1f} min."
        ),
        partial=f"Partial: not trained on the device: {', '.join(missing)}." if missing else "",
    )
    notes.insert(
        1 if missing else 0,
        f"Policies trained on the device ({record['device']}, {record['workers']} workers"
        + (f", `{record['command']}`" if record["command"] else "")
        + f"): the final actor after {steps} updates, no learning curve (the device has no "
        f"simulator); evaluated here on {episodes} episodes of at most {max_steps} steps; "
        f"reward models and relabelling packed here (kit of {kit['created']}, "
        f"encoder {kit['encoder']}).",
    )
    return write_policy_report(rows, out_dir, notes, kit["table"])
