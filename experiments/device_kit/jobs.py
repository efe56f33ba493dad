"""The kit's jobs, their priority order, and what a worker process does with one."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments.device_kit.pack import EMBEDDINGS, load_kit
from experiments.paper.tables import Experiment, run_experiment
from recouple_core.config import METHODS, resolve_method
from recouple_core.dataset import PreferenceData, load_preferences
from recouple_core.encoders.language import load_embeddings

METHOD_PRIORITY = ("recouple-ec", "bt-multi", "rfp", "recouple-ic", "bt")
"""Methods in the order the plan takes them within a table."""
CLAIMS = {
    "maniskill": ("recouple-ec", "bt-multi", "rfp"),
    "metaworld": ("recouple-ec", "recouple-ic", "bt-multi"),
}
"""The methods each of the paper's claims compares (ManiSkill: EC above BT-Multi and RFP OOD;
Meta-World: both ReCouPLe variants above BT-Multi on the novel task): within a seed, these
jobs come before every other."""


@dataclass(frozen=True)
class Job:
    """One model of one table: (table, experiment, method, seed) at ``max_updates``."""

    table: str
    experiment: int
    setting: str
    method: str
    seed: int
    max_updates: int
    kind: str
    """Jobs of one kind train at one rate (segment shape, batch, precision; per-task BT with
    its task count, since it trains one model per task)."""

    @property
    def name(self) -> str:
        """``table/setting/method/seed N``, as the reports name the job."""
        return f"{self.table}/{self.setting or 'all'}/{self.method}/seed {self.seed}"


def kit_jobs(
    kit: Mapping[str, Any], seeds: Sequence[int], max_updates: int | None = None
) -> list[Job]:
    """Every job of the kit in the plan's priority order (the package docstring).

    Args:
        kit: ``kit.json``'s content.
        seeds: Training seeds.
        max_updates: Override of the kit's budget (smoke tests; the reports say so).
    """
    rank = {m: i for i, m in enumerate(METHOD_PRIORITY)}
    order = {t: i for i, t in enumerate(kit["tables"])}
    jobs = []
    for table, entry in kit["tables"].items():
        for index, exp in enumerate(entry["experiments"]):
            for method in exp["methods"]:
                kind = exp["kind"]
                if METHODS[resolve_method(method)].per_task:
                    kind += f" per-task×{exp['n_tasks']}"
                for seed in seeds:
                    jobs.append(
                        Job(
                            table,
                            index,
                            exp["setting"],
                            method,
                            seed,
                            max_updates or exp["max_updates"],
                            kind,
                        )
                    )
    return sorted(
        jobs,
        key=lambda j: (
            j.seed,
            resolve_method(j.method) not in CLAIMS.get(j.table, ()),
            order[j.table],
            rank.get(resolve_method(j.method), len(rank)),
            j.experiment,
        ),
    )


_WORKER: dict[str, Any] = {}
"""The worker process's kit, embeddings, device and pair sets (set by :func:`init_worker`)."""


def init_worker(kit_dir: str, device: str, threads: int) -> None:
    """Load the kit once per worker process and start the device, before any job is timed.

    Args:
        kit_dir: The kit directory.
        device: Torch device of the worker's jobs.
        threads: Torch CPU threads of the worker.
    """
    import torch

    torch.set_num_threads(threads)
    _WORKER.update(kit_dir=Path(kit_dir), device=device, data={})
    _WORKER["kit"] = load_kit(Path(kit_dir))
    _WORKER["encoder"] = load_embeddings(Path(kit_dir) / EMBEDDINGS)
    if device.startswith("cuda"):
        torch.ones(1, device=device).sum().item()  # the CUDA context, before any timing


def _data(name: str) -> PreferenceData:
    cache: dict[str, PreferenceData] = _WORKER["data"]
    if name not in cache:
        cache[name] = load_preferences(_WORKER["kit_dir"] / name)
    return cache[name]


def experiment_of(kit: Mapping[str, Any], job: Job) -> Experiment:
    """The one-method :class:`Experiment` of ``job``, its pairs loaded once per worker.

    Args:
        kit: ``kit.json``'s content.
        job: One of :func:`kit_jobs`' jobs.
    """
    exp = kit["tables"][job.table]["experiments"][job.experiment]
    return Experiment(
        exp["setting"],
        _data(exp["train"]),
        {k: _data(v) for k, v in exp["splits"].items()},
        (job.method,),
        job.max_updates,
        overrides=exp["overrides"],
    )


def run_job(job: Job, estimate: float, deadline: float | None) -> dict[str, Any]:
    """Train and evaluate one job in a worker; skipped if it would end after ``deadline``.

    Args:
        job: The job.
        estimate: Its expected seconds.
        deadline: Epoch seconds by which it must end (None: no deadline).

    Returns:
        ``job``, ``status`` (done, failed: …, skipped: …), its result ``rows`` and, when done,
        its ``seconds``.
    """
    from tqdm.auto import tqdm

    if deadline is not None and time.time() + estimate > deadline:
        return {"job": job, "status": "skipped: would end after the deadline", "rows": []}
    start = time.perf_counter()
    exp = experiment_of(_WORKER["kit"], job)
    try:
        with tqdm(disable=True) as bar:
            rows = run_experiment(exp, [job.seed], _WORKER["encoder"], _WORKER["device"], bar)
    except Exception as exc:  # one failed job (out of memory, say) must not end the run
        return {"job": job, "status": f"failed: {exc!r}"[:300], "rows": []}
    return {
        "job": job,
        "status": "done",
        "rows": [{"table": job.table, **r} for r in rows],
        "seconds": time.perf_counter() - start,
    }
