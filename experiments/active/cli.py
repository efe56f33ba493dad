"""``recouple bench label-efficiency``: active query selection against uniform, through the
service, with simulated annotators (the issue-16 experiment; docs/benchmarks.md §6).

For each seed, suite, sampler and task of the suite, :func:`experiments.active.loop.run_project`
runs a project's rounds up to the profile's label budgets; every point is appended to
``OUT/results.csv`` as it comes (a stopped run keeps what finished, and ``--report-only``
rebuilds results.md and results.png from it).
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from experiments.active.loop import Point, Training, run_project
from experiments.active.report import read_points, write_points, write_report
from experiments.active.suites import SUITE_TASKS, SUITES, DataSize, load_task_data, summary

SAMPLERS = ("uniform", "disagreement", "information-gain", "reason-gap")
OPTIONAL_SAMPLERS = (
    "kcenter-disagreement",
    "kcenter-information-gain",
    "tie-aware-disagreement",
    "tie-aware-reason-gap",
    "tie-margin-disagreement",
    "tie-margin-reason-gap",
)


@dataclass(frozen=True)
class Profile:
    """Budgets, seeds, training and data of a run."""

    description: str
    budgets: tuple[int, ...]
    seeds: int
    training: Training
    data: DataSize


PROFILES = {
    # The setting: budgets 100..1000, 3 seeds; the benchmark's MLP and batch.
    "full": Profile(
        "the issue's setting: 100, 200, ..., 1000 labels per task, 3 seeds; K = 5 members; "
        "300 updates, MLP 512-512, batch 256; Meta-World 40/10/10/10 trajectories of 500 "
        "steps per task, ManiSkill 100 oracle episodes per task and cube",
        tuple(range(100, 1001, 100)),
        3,
        Training(max_updates=300, hidden=(512, 512), batch_size=256, ensemble_size=5),
        DataSize((40, 10, 10, 10, 500), (8, 2, 2, 2, 500), 100, 100, 25, 50),
    ),
    # What fits a shared 2-core CPU in about an hour (results/label-efficiency/results.md).
    "quick": Profile(
        "100, 200, 300, 400 labels per task, 3 seeds; K = 3 members; 150 updates, MLP 128-128, "
        "batch 64; Meta-World 8/2/2/2 trajectories of 150 steps per task, ManiSkill 25 oracle "
        "episodes per task and cube",
        tuple(range(100, 401, 100)),
        3,
        Training(max_updates=150, hidden=(128, 128), batch_size=64, ensemble_size=3),
        DataSize((8, 2, 2, 2, 150), (4, 1, 1, 1, 150), 100, 25, 25, 50),
    ),
    # For the tests: a toy run in seconds.
    "toy": Profile(
        "toy: 20 and 40 labels, 1 seed, K = 2, 20 updates, MLP 16-16 (tests only)",
        (20, 40),
        1,
        Training(max_updates=20, hidden=(16, 16), batch_size=16, ensemble_size=2),
        DataSize((2, 1, 1, 1, 60), (2, 1, 1, 1, 60), 20, 4, 4, 10),
    ),
}

# The budgets, seeds and K on the full profile's data, with quick's small training:
# what fits our 2-core CPU for one suite in about an hour (a full round took 1.5-7.5 minutes).
PROFILES["long"] = replace(
    PROFILES["full"],
    description="the issue's budgets and members (100, 200, ..., 1000 labels per task, 3 seeds, "
    "K = 5) and the full profile's data, with the quick profile's training: 150 updates, MLP "
    "128-128, batch 64",
    training=replace(PROFILES["quick"].training, ensemble_size=5),
)


def add_parser(bench: Any) -> None:
    """Add ``label-efficiency`` to ``recouple bench``."""
    p = bench.add_parser(
        "label-efficiency",
        help="active samplers against uniform through the service (simulated annotators)",
        description="Projects per (suite, task, sampler, seed) label in rounds up to the "
        "profile's budgets through the service; writes OUT/results.csv, results.md, results.png. "
        "Profiles: " + "; ".join(f"{k}: {v.description}" for k, v in PROFILES.items()),
    )
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--profile", choices=list(PROFILES), default="quick")
    p.add_argument("--suites", nargs="+", choices=SUITES, default=list(SUITES))
    p.add_argument(
        "--samplers",
        nargs="+",
        choices=[*SAMPLERS, *OPTIONAL_SAMPLERS],
        default=list(SAMPLERS),
    )
    p.add_argument("--seeds", type=int, help="N seeds (default: the profile's)")
    p.add_argument(
        "--seed-start",
        type=int,
        default=0,
        help="the first seed: seeds START..START+N-1 (to run seeds in parallel processes, "
        "each with its own --out; --report-only on their concatenated results.csv)",
    )
    p.add_argument("--data-seed", type=int, default=0)
    p.add_argument("--url", help="target a running service (default: start a local one)")
    p.add_argument("--admin-token", default=os.environ.get("RECOUPLE_ADMIN_TOKEN"))
    p.add_argument("--cache-dir", type=Path, default=Path(".recouple/benchmarks"))
    p.add_argument("--workers", type=int, default=2, help="trajectory collection processes")
    p.add_argument("--timeout", type=float, default=1800, help="seconds to wait for a run")
    p.add_argument(
        "--report-only",
        action="store_true",
        help="rebuild the report from OUT/results.csv (of a run stopped or still going: marked "
        "partial when rounds are missing)",
    )
    p.add_argument("--run-command", help="with --report-only: the command that wrote the CSV")
    p.add_argument("--wall-minutes", type=float, help="with --report-only: the run's wall time")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=run_label_efficiency)


def _tasks(suites: list[str]) -> dict[str, tuple[str, ...]]:
    return {s: SUITE_TASKS[s] for s in suites}


def _header(
    args: argparse.Namespace, profile: Profile, seconds: float, notes: list[str]
) -> list[str]:
    command = "recouple " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["bench"] else ""
    if args.report_only:
        command = args.run_command or "(not recorded)"
    t = profile.training
    return [
        "# Label efficiency of active query selection, through the service",
        "",
        f"Command: `{command or 'recouple bench label-efficiency ...'}`",
        f"Wall time: {seconds / 60:.1f} min on {platform.machine()} ({os.cpu_count()} cores, "
        "shared with other jobs).",
        f"Profile `{args.profile}`: {profile.description}.",
        f"Full profile (`--profile full`): {PROFILES['full'].description}.",
        f"Training per round: the server's default method (recouple-ec: the labels carry "
        f"reasons), encoder {t.encoder}, final weights after {t.max_updates} updates, nothing "
        f"held out; active samplers' versions also train K = {t.ensemble_size} bootstrap "
        "members. Round 1 is uniform for every sampler; the pool of an active round is 10× the "
        "round's pairs. Validation pairs are never uploaded, selected or tuned on.",
        *notes,
    ]


def run_label_efficiency(args: argparse.Namespace) -> int:
    """``recouple bench label-efficiency``."""
    profile = PROFILES[args.profile]
    count = args.seeds if args.seeds is not None else profile.seeds
    seeds = range(args.seed_start, args.seed_start + count)
    tasks = _tasks(args.suites)
    csv_path = args.out / "results.csv"
    args.out.mkdir(parents=True, exist_ok=True)
    jobs = [
        (seed, suite, sampler, task)
        for seed in seeds
        for suite in args.suites
        for sampler in args.samplers
        for task in tasks[suite]
    ]
    started = time.monotonic()
    data = {
        (s, t): load_task_data(s, t, profile.data, args.cache_dir, args.data_seed, args.workers)
        for s in args.suites
        for t in tasks[s]
    }
    notes = [
        f"Data (data seed {args.data_seed}): "
        + "; ".join(f"{s}/{t}: {summary(d)}" for (s, t), d in data.items())
    ]
    if args.report_only:
        stored = read_points(csv_path)
        expected = len(jobs) * len(profile.budgets)
        if len(stored) < expected:
            notes.insert(0, _partial(stored, expected))
        minutes = args.wall_minutes or sum(p.round_seconds for p in stored) / 60
        header = _header(args, profile, minutes * 60, notes)
        print(write_report(stored, profile.budgets, tasks, args.out, header)["md"].read_text())
        return 0
    points: list[Point] = []

    def record(point: Point) -> None:
        points.append(point)
        write_points(points, csv_path)

    from tqdm import tqdm

    bar = tqdm(total=len(jobs) * len(profile.budgets), disable=args.quiet, desc="rounds")

    def on_point(point: Point) -> None:
        record(point)
        bar.set_postfix_str(f"{point.suite}/{point.task}/{point.sampler}/{point.seed}")
        bar.update()

    with _service(args) as (api, where):
        for seed, suite, sampler, task in jobs:
            run_project(
                api,
                data[(suite, task)],
                sampler,
                seed,
                profile.budgets,
                profile.training,
                args.timeout,
                on_point,
            )
    bar.close()
    notes.append(f"Service: {where}.")
    header = _header(args, profile, time.monotonic() - started, notes)
    paths = write_report(points, profile.budgets, tasks, args.out, header)
    print(paths["md"].read_text())
    return 0


def _partial(points: list[Point], expected: int) -> str:
    """The note of a report made before the run finished."""
    done = sorted({p.seed for p in points})
    return (
        f"**PARTIAL**: {len(points)} of the {expected} rounds finished (seeds with points: "
        f"{done}); a seed counts at a budget only where both of a suite's tasks have it."
    )


@contextmanager
def _service(args: argparse.Namespace) -> Iterator[tuple[Any, str]]:
    """The API client of ``--url``, or of a local service started for the run, and a note."""
    from experiments.active.service import local_service
    from experiments.simulation.http_loop import Api

    if args.url:
        if not args.admin_token:
            raise SystemExit("recouple: error: --url needs --admin-token")
        yield Api(args.url, args.admin_token), f"the running service at {args.url}"
        return
    log = Path(tempfile.gettempdir()) / f"recouple-label-efficiency-{os.getpid()}.log"
    with local_service(log) as service:
        where = f"a local `recouple serve --worker` on SQLite (its log: {log})"
        yield Api(service.url, service.admin_token), where
