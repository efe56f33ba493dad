"""How much ``recouple simulate`` does: ``--size`` presets and their command-line overrides."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace


@dataclass(frozen=True)
class Size:
    """How much a simulation collects, labels and trains (``--size``).

    Args:
        train: Training trajectories per task (expert, random, other-init, sibling, max steps).
        val: Validation trajectories per task (same fields).
        pairs: Pairs labelled per loop and per batch run.
        val_pairs: Validation pairs of the task.
        max_updates: Training updates per model.
        hidden: Hidden layer sizes of the reward MLP.
        loops: HTTP loops (seeds ``seed``, ``seed + 1``, ...).
        batch_seeds: Batch runs (seeds ``seed``, ``seed + 1``, ...).
    """

    train: tuple[int, int, int, int, int]
    val: tuple[int, int, int, int, int]
    pairs: int
    val_pairs: int
    max_updates: int
    hidden: tuple[int, ...]
    loops: int
    batch_seeds: int


SIZES = {
    "tiny": Size((4, 1, 1, 1, 150), (4, 1, 1, 1, 150), 200, 60, 200, (64, 64), 1, 5),
    "small": Size((8, 2, 2, 2, 150), (4, 1, 1, 1, 150), 200, 100, 300, (256, 256), 2, 5),
    # The batch benchmark's quick profile (the paper's trajectory counts) and budget
    # (results/metaworld): GPU or patience.
    "benchmark": Size(
        (400, 100, 100, 100, 500), (100, 25, 25, 25, 500), 2000, 100, 300, (512, 512), 3, 5
    ),
}


@dataclass(frozen=True)
class Plan:
    """The size with the command line's overrides applied."""

    size: Size
    seeds: tuple[int, ...]
    batch_seeds: tuple[int, ...]


def make_plan(args: argparse.Namespace) -> Plan:
    """Resolve ``--size`` and its overrides.

    Raises:
        ValueError: Naming the option whose value is unusable.
    """
    base = SIZES[args.size]
    hidden = base.hidden if args.hidden is None else parse_hidden(args.hidden)
    size = replace(
        base,
        **{
            k: v
            for k, v in {
                "pairs": args.pairs,
                "val_pairs": args.val_pairs,
                "max_updates": args.max_updates,
                "loops": args.loops,
                "batch_seeds": args.batch_seeds,
            }.items()
            if v is not None
        },
        hidden=hidden,
    )
    for flag, value, low in (
        ("--pairs", size.pairs, 1),
        ("--val-pairs", size.val_pairs, 1),
        ("--max-updates", size.max_updates, 1),
        ("--loops", size.loops, 1),
        ("--batch-seeds", size.batch_seeds, 2),
        ("--annotators", args.annotators, 1),
    ):
        if value < low:
            raise ValueError(f"{flag}: must be at least {low}, got {value}")
    seeds = tuple(range(args.seed, args.seed + size.loops))
    return Plan(size, seeds, tuple(range(args.seed, args.seed + size.batch_seeds)))


def parse_hidden(text: str, flag: str = "--hidden") -> tuple[int, ...]:
    """Hidden widths from ``256,256``; a ValueError naming ``flag`` otherwise."""
    try:
        sizes = tuple(int(h) for h in text.split(","))
    except ValueError:
        sizes = ()
    if not sizes or min(sizes) < 1:
        raise ValueError(f"{flag}: expected positive widths like 256,256, got {text!r}")
    return sizes
