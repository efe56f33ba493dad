"""The policy kit's jobs, their priority order, and what a worker process does with one.

A policy job is a :class:`~experiments.device_kit.jobs.Job` of the ``policy-maniskill`` table
whose ``setting`` is the policy task and ``method`` the table's row (``bc``, ``iql-env``,
``iql-METHOD``); ``experiment`` is the job's index in ``policy-kit.json``.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from experiments.device_kit.jobs import Job
from experiments.device_kit.policy_pack import (
    load_play,
    load_policy_kit,
    load_rewards,
    policy_budget,
)
from experiments.paper.policy import fit_policy
from recouple_core.offline.relabel import minmax_normalise
from recouple_core.offline.transitions import TransitionData
from recouple_core.policy.config import BCConfig, IQLConfig

POLICY_PRIORITY = (
    "iql-recouple-ec",
    "iql-bt-multi",
    "iql-rfp",
    "bc",
    "iql-env",
    "iql-recouple-ic",
)
"""Rows in the order the plan takes them within a seed."""
POLICY_CLAIMS = POLICY_PRIORITY[:5]
"""The rows the paper's ManiSkill policy claim compares (ReCouPLe-EC's policies against
BT-Multi's and RFP's, with BC and IQL on the environment reward beside): within a seed, these
jobs come before the rest."""
POLICIES = "policies"
"""The run's sub-directory of actor checkpoints, one folder per job (:func:`policy_dir`)."""


def algo_of(method: str) -> str:
    """``bc`` for the ``bc`` row, ``iql`` for every other.

    Args:
        method: A row of the table.
    """
    return "bc" if method == "bc" else "iql"


def policy_kind(method: str, hidden: Sequence[int]) -> str:
    """Jobs of one kind train at one rate: the learner, its networks and batch size.

    Args:
        method: A row of the table.
        hidden: Hidden widths of every network.
    """
    algo = algo_of(method)
    batch = (BCConfig if algo == "bc" else IQLConfig).batch_size
    return f"{algo} hidden={'×'.join(str(h) for h in hidden)} batch={batch}"


def policy_dir(job: Job) -> str:
    """The run-relative checkpoint folder of ``job`` (the table's policy names)."""
    return f"{POLICIES}/{job.setting}-{job.method}-seed{job.seed}"


def policy_jobs(
    kit: Mapping[str, Any], seeds: Sequence[int] | None = None, max_updates: int | None = None
) -> list[Job]:
    """The kit's jobs of ``seeds`` (default the kit's) in the plan's priority order.

    Seed 0 before seed 1; within a seed the claims' rows (:data:`POLICY_CLAIMS`) first, in
    :data:`POLICY_PRIORITY`, each row's tasks in the table's order.

    Args:
        kit: ``policy-kit.json``'s content.
        seeds: Training seeds (each must be one the kit was packed for).
        max_updates: Override of the kit's budget (smoke tests; the reports say so).

    Raises:
        ValueError: A seed the kit has no rewards for.
    """
    chosen = list(kit["seeds"] if seeds is None else seeds)
    missing = sorted(set(chosen) - set(kit["seeds"]))
    if missing:
        raise ValueError(f"seeds {missing}: the kit was packed for seeds {kit['seeds']}")
    budget = policy_budget(kit)
    tasks = list(kit["play"])
    rank = {m: i for i, m in enumerate(POLICY_PRIORITY)}
    jobs = [
        Job(
            kit["table"],
            index,
            entry["task"],
            entry["method"],
            entry["seed"],
            max_updates or budget.steps,
            policy_kind(entry["method"], budget.hidden),
        )
        for index, entry in enumerate(kit["jobs"])
        if entry["seed"] in chosen
    ]
    return sorted(
        jobs,
        key=lambda j: (
            j.seed,
            j.method not in POLICY_CLAIMS,
            rank.get(j.method, len(rank)),
            tasks.index(j.setting),
        ),
    )


_WORKER: dict[str, Any] = {}
"""The worker process's kit, device, output directory and play data (:func:`init_worker`)."""


def init_worker(kit_dir: str, device: str, threads: int, out_dir: str) -> None:
    """Load the kit once per worker process and start the device, before any job is timed.

    Args:
        kit_dir: The policy kit directory.
        device: Torch device of the worker's jobs.
        threads: Torch CPU threads of the worker.
        out_dir: The run's directory (checkpoints go to its :data:`POLICIES`).
    """
    import torch

    torch.set_num_threads(threads)
    kit = load_policy_kit(Path(kit_dir))
    _WORKER.update(kit_dir=Path(kit_dir), kit=kit, device=device, out_dir=Path(out_dir))
    _WORKER["play"] = {}
    if device.startswith("cuda"):
        torch.ones(1, device=device).sum().item()  # the CUDA context, before any timing


def job_data(kit_dir: Path, kit: Mapping[str, Any], job: Job, cache: dict[str, Any]) -> Any:
    """The transitions ``job`` trains on: the task's play data, its rewards the job's.

    ``bc`` and ``iql-env`` get the environment reward min-max normalised (BC reads none), each
    ``iql-METHOD`` its reward model's relabelled rewards, as the table's policies do.

    Args:
        kit_dir: The policy kit directory.
        kit: ``policy-kit.json``'s content.
        job: One of :func:`policy_jobs`' jobs.
        cache: Task → its loaded play data (filled on a task's first use).
    """
    entry = kit["jobs"][job.experiment]
    if job.setting not in cache:
        cache[job.setting] = load_play(kit_dir / kit["play"][job.setting]["file"])
    play: TransitionData = cache[job.setting]
    if entry["rewards"] is None:
        return play.with_rewards(minmax_normalise(play.env_rewards), reward="environment, min-max")
    rewards, meta = load_rewards(kit_dir / entry["rewards"])
    return play.with_rewards(rewards, **meta)


def run_policy_job(
    job: Job, estimate: float, deadline: float | None, save: bool = True
) -> dict[str, Any]:
    """Train one policy in a worker and save its actor; skipped if it would end too late.

    Args:
        job: The job.
        estimate: Its expected seconds.
        deadline: Epoch seconds by which it must end (None: no deadline).
        save: Keep the checkpoint in the run's :data:`POLICIES` (False: a probe, whose
            checkpoint goes to a scratch folder that is removed).

    Returns:
        ``job``, ``status`` (done, failed: …, skipped: …), ``rows`` (none: the policies are
        evaluated where the simulator is) and, when done, ``seconds`` and ``checkpoint`` (the
        run-relative folder).
    """
    if deadline is not None and time.time() + estimate > deadline:
        return {"job": job, "status": "skipped: would end after the deadline", "rows": []}
    start = time.perf_counter()
    kit = _WORKER["kit"]
    scratch = None if save else Path(tempfile.mkdtemp(prefix="policy-probe-"))
    out = _WORKER["out_dir"] / policy_dir(job) if scratch is None else scratch / "policy"
    try:
        data = job_data(_WORKER["kit_dir"], kit, job, _WORKER["play"])
        budget = replace(policy_budget(kit), steps=job.max_updates)
        fit_policy(data, algo_of(job.method), job.seed, budget, out, device=_WORKER["device"])
    except Exception as exc:  # one failed job (out of memory, say) must not end the run
        return {"job": job, "status": f"failed: {exc!r}"[:300], "rows": []}
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
    return {
        "job": job,
        "status": "done",
        "rows": [],
        "seconds": time.perf_counter() - start,
        "checkpoint": policy_dir(job),
    }
