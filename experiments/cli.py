"""The experiments' sub-commands of ``recouple``: ``bench confound|paper|device`` and ``simulate``.

Registered by :mod:`recouple.cli` beside the library's own commands, so that the library
(:mod:`recouple_core`) never imports the experiments.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from recouple_core.cli import add_encoder_args, at_least_one, fail
from recouple_core.encoders.language import load_language_encoder


def register(subparsers: Any) -> None:
    """Add ``bench`` and ``simulate`` to the ``recouple`` parser."""
    bench = subparsers.add_parser("bench", help="run a benchmark").add_subparsers(
        dest="bench", required=True, metavar="BENCHMARK"
    )
    confound = bench.add_parser("confound", help="all methods on the fast synthetic confound suite")
    confound.add_argument("--seeds", type=at_least_one, default=3, help="number of seeds (0..N-1)")
    confound.add_argument("--out", type=Path, required=True, help="output directory")
    confound.add_argument("--max-updates", type=int, default=200, help="updates per model")
    confound.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    confound.add_argument("--n-train", type=int, default=1000, help="training pairs per task")
    confound.add_argument("--n-val", type=int, default=100, help="validation pairs per split")
    add_encoder_args(confound)
    confound.set_defaults(handler=run_bench_confound)
    _add_bench_paper(bench)
    from experiments.active.cli import add_parser as add_label_efficiency
    from experiments.device_kit import add_parsers
    from experiments.simulation.http_loop import add_parser as add_simulate

    add_parsers(bench)
    add_label_efficiency(bench)
    add_simulate(subparsers)


def _add_bench_paper(bench: Any) -> None:
    from experiments.paper.policy import POLICY_BUDGETS
    from experiments.paper.policy_table import POLICY_TABLES
    from experiments.paper.tables import BUDGETS, TABLES

    p = bench.add_parser(
        "paper",
        help="reproduce one of the paper's tables (simulated annotators, real simulators)",
        description="Builds or reuses the table's data (ManiSkill / Meta-World), trains each "
        "method per seed and writes OUT/results.csv, results.md (ours beside the paper's "
        "numbers) and results.png. Profiles: " + "; ".join(b.description for b in BUDGETS.values()),
    )
    p.add_argument("--table", required=True, choices=[*TABLES, *POLICY_TABLES])
    p.add_argument("--profile", default="quick", choices=list(BUDGETS))
    p.add_argument("--seeds", type=at_least_one, default=3, help="training seeds 0..N-1")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument(
        "--data-dir",
        type=Path,
        default=Path(".recouple/benchmarks"),
        help="where simulator trajectories are cached",
    )
    p.add_argument("--max-updates", type=int, help="override the profile's budget")
    p.add_argument(
        "--data-profile",
        help="build the suites' data of this profile instead of the profile's own, keeping its "
        "budget: episodes-100 (alias fifth: ManiSkill states from 100/25 episodes per cube and "
        "task) or half-trajectories (alias half: Meta-World with half the trajectories), as "
        "some committed reports were made",
    )
    p.add_argument(
        "--policy-observation",
        choices=["goal-visible", "goal-hidden"],
        default="goal-visible",
        help="policy tables: what the policy observes (the reward models always see the goal "
        "hidden; docs/offline_rl.md)",
    )
    p.add_argument(
        "--only-seed",
        type=int,
        help="policy tables: run this training seed alone, as one part written to OUT/parts/ "
        "(several parts can run side by side; then --merge)",
    )
    p.add_argument(
        "--methods",
        help="policy tables: only these rows, comma-separated (bc, iql-env, iql-bt-multi, "
        "iql-rfp, iql-recouple-ec, iql-recouple-ic), as one part written to OUT/parts/",
    )
    p.add_argument(
        "--tasks",
        help="policy-maniskill: only these swapped tasks, comma-separated (pick, pull; "
        "default both)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=2,
        help="policy tables: processes for the evaluation rollouts (1 where parts run side by "
        "side on 2 cores)",
    )
    p.add_argument(
        "--policy-steps",
        type=at_least_one,
        help="policy tables: IQL/BC updates instead of the profile's (the reward models keep "
        "the profile's budget)",
    )
    p.add_argument(
        "--policy-hidden",
        help="policy tables: the policies' hidden widths instead of the profile's, e.g. 256,256",
    )
    p.add_argument(
        "--merge",
        action="store_true",
        help="policy tables: only write the report of OUT/parts/*.json into OUT",
    )
    p.add_argument("--device", default="cpu")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_encoder_args(p)
    p.set_defaults(handler=run_bench_paper)
    p.epilog = (
        "Policy tables ("
        + ", ".join(POLICY_TABLES)
        + "): "
        + "; ".join(b.description for b in POLICY_BUDGETS.values())
    )


def run_bench_confound(args: argparse.Namespace) -> int:
    """``recouple bench confound``."""
    import torch

    from experiments.confound_table import ec_margin, timed_run, write_confound_report

    torch.set_num_threads(args.threads)
    encoder = load_language_encoder(args.encoder, cache_dir=args.cache_dir)
    rows, seconds = timed_run(
        range(args.seeds),
        encoder,
        max_updates=args.max_updates,
        n_train=args.n_train,
        n_val=args.n_val,
    )
    paths = write_confound_report(rows, args.out, seconds=seconds, max_updates=args.max_updates)
    print(paths["md"].read_text())
    margins = ec_margin(rows)
    print(f"wall time {seconds:.0f} s; EC - BT-Multi OOD margin per seed: {margins}")
    return 0


def run_bench_paper(args: argparse.Namespace) -> int:
    """``recouple bench paper``."""
    from experiments.paper.policy_table import (
        METHODS,
        POLICY_TABLES,
        merge_policy_parts,
        run_policy_table,
    )
    from experiments.paper.tables import check_data_profile, run_table

    command = "recouple " + " ".join(sys.argv[1:]) if sys.argv[1:2] == ["bench"] else ""
    split = args.only_seed is not None or args.methods is not None
    overrides = args.policy_steps is not None or args.policy_hidden is not None
    hidden = None
    if args.policy_hidden is not None:
        from experiments.simulation.plan import parse_hidden

        try:
            hidden = parse_hidden(args.policy_hidden, "--policy-hidden")
        except ValueError as exc:
            return fail(str(exc))
    if overrides and args.table not in POLICY_TABLES:
        return fail("--policy-steps and --policy-hidden apply to the policy tables only")
    if overrides and args.merge:
        return fail("--merge takes the parts' own budget: no --policy-steps or --policy-hidden")
    if args.table in POLICY_TABLES:
        if args.max_updates is not None or args.data_profile is not None:
            return fail(f"--max-updates and --data-profile do not apply to {args.table}")
        if args.merge:
            if split:
                return fail("--merge takes no --only-seed or --methods")
            try:
                paths = merge_policy_parts(args.out, command=command)
            except (FileNotFoundError, ValueError) as exc:
                return fail(str(exc))
            print(paths["md"].read_text())
            return 0
        methods = None if args.methods is None else args.methods.split(",")
        if methods is not None and (unknown := sorted(set(methods) - set(METHODS))):
            return fail(f"--methods: unknown {', '.join(unknown)}; known: {', '.join(METHODS)}")
        if args.only_seed is not None and args.only_seed < 0:
            return fail("--only-seed must be >= 0")
        tasks = None if args.tasks is None else args.tasks.split(",")
        if tasks is not None:
            from recouple_core.simulators.maniskill.play import POLICY_TASKS

            if args.table != "policy-maniskill":
                return fail("--tasks applies to --table policy-maniskill only")
            if not tasks or set(tasks) - set(POLICY_TASKS):
                return fail(f"--tasks: expected some of {', '.join(POLICY_TASKS)}")
    elif split or args.merge or args.tasks is not None:
        return fail("--only-seed, --methods, --tasks and --merge apply to the policy tables only")
    else:
        try:
            check_data_profile(args.table, args.data_profile)
        except ValueError as exc:
            return fail(str(exc))
    seeds = [args.only_seed] if args.only_seed is not None else range(args.seeds)
    common = {
        "profile": args.profile,
        "seeds": seeds,
        "out_dir": args.out,
        "cache_dir": args.data_dir,
        "encoder": load_language_encoder(args.encoder, cache_dir=args.cache_dir),
        "device": args.device,
        "progress": not args.quiet,
        "command": command,
    }
    if args.table in POLICY_TABLES:
        paths = run_policy_table(
            args.table,
            observation=args.policy_observation,
            methods=methods,
            tasks=tasks,
            part=split,
            workers=args.workers,
            policy_steps=args.policy_steps,
            policy_hidden=hidden,
            **common,
        )
        if split:
            print(f"part written to {paths['part']}; then --merge")
            return 0
    else:
        paths = run_table(
            args.table, max_updates=args.max_updates, data_profile=args.data_profile, **common
        )
    print(paths["md"].read_text())
    return 0
