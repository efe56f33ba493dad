"""The label-efficiency report: results.csv, results.md (curves, labels to reach uniform's
final accuracy, the verdict) and results.png (curves with their seed spread).

A suite's accuracy at a budget is, per seed, the mean over the suite's task projects of their
validation accuracy (each project labelled that many pairs); the table gives its mean ± std
over seeds. "Labels to reach uniform's final accuracy" reads the mean curve: the smallest
budget where a sampler's mean accuracy is at least uniform's mean accuracy at the largest
budget (">" when it never gets there), over the seeds both have there, and its saving
against the labels uniform itself needs to get there (the first budget where uniform's mean
curve reaches its own final value: the last budget, or an earlier one when uniform's curve is
flat or falls at the end; round 1 is uniform for every sampler, so no sampler can save labels
against a uniform that is already there at the first budget); beside it, on how many of those
seeds the sampler reached the same seed's uniform final accuracy with at least 30% fewer labels
than that seed's uniform needed. The goal of issue 16 is a saving of at least 30% on at least
one suite.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from experiments.active.loop import Point

GOAL = 0.30  # the goal: at least 30% fewer labels
SAMPLER_ORDER = (
    "uniform",
    "disagreement",
    "information-gain",
    "reason-gap",
    "kcenter-disagreement",
    "kcenter-information-gain",
    "tie-aware-disagreement",
    "tie-aware-reason-gap",
    "tie-margin-disagreement",
    "tie-margin-reason-gap",
)


def write_points(points: Sequence[Point], path: Path) -> None:
    """All points as CSV (one row per project and budget)."""
    names = [f.name for f in fields(Point)]
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=names)
        writer.writeheader()
        for p in points:
            writer.writerow(asdict(p))


def read_points(path: Path) -> list[Point]:
    """Points written by :func:`write_points`."""
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    return [
        Point(
            r["suite"],
            r["task"],
            r["sampler"],
            int(r["seed"]),
            int(r["labels"]),
            float(r["accuracy"]),
            float(r["round_seconds"]),
            r["served_sampler"],
            float(r["mean_acquisition"]) if r["mean_acquisition"] else None,
            *(
                float(r.get(k) or 0.0)
                for k in ("propose_seconds", "label_seconds", "train_seconds")
            ),
            *(
                float(r[k]) if r.get(k) else None
                for k in ("equal_share", "return_gap", "wrong_share")
            ),
        )
        for r in rows
    ]


def budget_of(points: Sequence[Point], labels: int, budgets: Sequence[int]) -> int:
    """The budget a point's label count belongs to (a round can fall a few pairs short when
    the pool holds fewer distinct pairs than asked)."""
    return min(budgets, key=lambda b: abs(b - labels))


@dataclass(frozen=True)
class Curve:
    """A suite's and sampler's accuracy per budget: per-seed values (means over tasks).

    ``by_seed`` holds the same values by seed: budget -> seed -> accuracy.
    """

    suite: str
    sampler: str
    by_budget: dict[int, list[float]]
    by_seed: dict[int, dict[int, float]] | None = None

    def mean(self, budget: int) -> float:
        """Mean over seeds."""
        return float(np.mean(self.by_budget[budget]))

    def std(self, budget: int) -> float:
        """Std over seeds (ddof 0)."""
        return float(np.std(self.by_budget[budget]))


def curves(
    points: Sequence[Point], budgets: Sequence[int], tasks: Mapping[str, Sequence[str]]
) -> list[Curve]:
    """Per (suite, sampler): per budget, each seed's mean over the suite's tasks.

    A seed counts at a budget only when every task of the suite has its point (partial runs
    leave incomplete seeds out rather than averaging over fewer tasks).
    """
    cells: dict[tuple[str, str, int, int], dict[str, float]] = defaultdict(dict)
    for p in points:
        cells[(p.suite, p.sampler, p.seed, budget_of(points, p.labels, budgets))][p.task] = (
            p.accuracy
        )
    grouped: dict[tuple[str, str], dict[int, dict[int, float]]] = defaultdict(
        lambda: defaultdict(dict)
    )
    for (suite, sampler, seed, budget), by_task in sorted(cells.items()):
        if set(by_task) >= set(tasks[suite]):
            grouped[(suite, sampler)][budget][seed] = float(np.mean(list(by_task.values())))
    order = {s: i for i, s in enumerate(SAMPLER_ORDER)}
    keys = sorted(grouped, key=lambda k: (k[0], order.get(k[1], 99), k[1]))
    out = []
    for s, m in keys:
        by_seed = dict(sorted(grouped[(s, m)].items()))
        out.append(Curve(s, m, {b: list(v.values()) for b, v in by_seed.items()}, by_seed))
    return out


@dataclass(frozen=True)
class Reach:
    """Labels a sampler needs to reach uniform's final mean accuracy on a suite."""

    suite: str
    sampler: str
    target: float
    final_budget: int
    labels: int | None  # None: not reached within the budgets
    seed_wins: int = 0  # seeds on which the sampler reached that seed's uniform final accuracy
    seeds: int = 0  # with at least GOAL fewer labels, of the seeds both curves have
    uniform_labels: int | None = None  # labels uniform needs to reach the target (None: final)

    @property
    def saving(self) -> float | None:
        """1 - labels / the labels uniform needs to reach the target."""
        if self.labels is None:
            return None
        return 1.0 - self.labels / (self.uniform_labels or self.final_budget)


def reaches(all_curves: Sequence[Curve]) -> list[Reach]:
    """For each suite with a uniform curve, every sampler's :class:`Reach`.

    Paired by seed: the target is uniform's mean final accuracy over the seeds that both
    uniform and the sampler have at the final budget, and the sampler's curve is its mean over
    those seeds (a run stopped early compares like with like).
    """
    out = []
    for uniform in (c for c in all_curves if c.sampler == "uniform"):
        final = max(uniform.by_budget)
        for c in (c for c in all_curves if c.suite == uniform.suite):
            seeds = _common_seeds(uniform, c, final)
            if not seeds:
                continue
            target = float(np.mean([_at(uniform, final, s) for s in seeds]))
            hit, own = _first_reach(c, seeds, target), _first_reach(uniform, seeds, target)
            wins, _ = _seed_wins(uniform, c, final)
            out.append(Reach(c.suite, c.sampler, target, final, hit, wins, len(seeds), own))
    return out


def _first_reach(curve: Curve, seeds: Sequence[int], target: float) -> int | None:
    """The first budget where ``curve``'s mean over ``seeds`` (all present) is >= target."""
    hit = [
        b
        for b in sorted(curve.by_budget)
        if all(s in _seeds_at(curve, b) for s in seeds)
        and np.mean([_at(curve, b, s) for s in seeds]) >= target
    ]
    return hit[0] if hit else None


def _seeds_at(curve: Curve, budget: int) -> set[int]:
    return set((curve.by_seed or {}).get(budget, {}))


def _at(curve: Curve, budget: int, seed: int) -> float:
    assert curve.by_seed is not None
    return curve.by_seed[budget][seed]


def _common_seeds(uniform: Curve, curve: Curve, final: int) -> list[int]:
    return sorted(_seeds_at(uniform, final) & _seeds_at(curve, final))


def _seed_wins(uniform: Curve, curve: Curve, final: int) -> tuple[int, int]:
    """Seeds on which ``curve`` reaches uniform's final accuracy of the same seed with at
    least :data:`GOAL` fewer labels than that seed's uniform needed, and the seeds both have at
    the final budget."""
    if uniform.by_seed is None or curve.by_seed is None:
        return 0, 0
    seeds = _common_seeds(uniform, curve, final)
    wins = 0
    for seed in seeds:
        target = uniform.by_seed[final][seed]
        hit = [b for b, v in sorted(curve.by_seed.items()) if seed in v and v[seed] >= target]
        own = [b for b, v in sorted(uniform.by_seed.items()) if seed in v and v[seed] >= target]
        wins += bool(hit) and 1.0 - hit[0] / own[0] >= GOAL
    return wins, len(seeds)


def noise_floor(all_curves: Sequence[Curve]) -> dict[str, float]:
    """Per suite, the range over samplers of the mean accuracy at the first budget.

    Round 1 is uniform for every sampler, so these differ only by chance (the projects' pair
    draws, the annotator's draws, training): a difference between samplers' curves smaller
    than this is not evidence.
    """
    out = {}
    for suite in sorted({c.suite for c in all_curves}):
        firsts = [c.mean(min(c.by_budget)) for c in all_curves if c.suite == suite]
        if len(firsts) > 1:
            out[suite] = float(max(firsts) - min(firsts))
    return out


MIN_SEEDS = 2
"""A saving counts only on at least this many seeds (one seed is an anecdote)."""


def verdict(found: Sequence[Reach]) -> str:
    """Whether some non-uniform sampler saved at least :data:`GOAL` of the labels somewhere.

    A win needs the saving on the mean curves and, seed by seed against the same seed's
    uniform, on a majority of at least :data:`MIN_SEEDS` seeds; a mean-curve saving without
    that is reported as such, not as the goal met.
    """
    if not found:
        return "no verdict: no suite has a complete uniform curve"
    on_mean = [
        r for r in found if r.sampler != "uniform" and r.saving is not None and r.saving >= GOAL
    ]
    wins = [r for r in on_mean if r.seeds >= MIN_SEEDS and 2 * r.seed_wins > r.seeds]
    if wins:
        named = ", ".join(
            f"{r.sampler} on {r.suite} ({r.saving:.0%} fewer; {r.seed_wins} of {r.seeds} seeds)"
            for r in wins
            if r.saving is not None
        )
        return f"goal met: {named}"
    if on_mean:
        named = ", ".join(
            f"{r.sampler} on {r.suite} ({r.seed_wins} of {r.seeds} seeds)" for r in on_mean
        )
        return (
            f"goal NOT shown: {GOAL:.0%} fewer labels on the mean curves only, not on a majority"
            f" of at least {MIN_SEEDS} seeds: {named}"
        )
    return (
        f"goal NOT met: no sampler reached uniform's final accuracy with {GOAL:.0%} fewer "
        "labels on any suite"
    )


def markdown(
    points: Sequence[Point],
    budgets: Sequence[int],
    tasks: Mapping[str, Sequence[str]],
    header: Sequence[str],
) -> str:
    """The whole results.md."""
    all_curves = curves(points, budgets, tasks)
    lines = [*header, "", "## Accuracy against labels per task (mean ± std over seeds)", ""]
    present = sorted({b for c in all_curves for b in c.by_budget})
    lines.append("| suite | sampler | seeds | " + " | ".join(str(b) for b in present) + " |")
    lines.append("|---|---|---|" + "---|" * len(present))
    for c in all_curves:
        seeds = max(len(v) for v in c.by_budget.values())
        cells = [f"{c.mean(b):.3f} ± {c.std(b):.3f}" if b in c.by_budget else "-" for b in present]
        lines.append(f"| {c.suite} | {c.sampler} | {seeds} | " + " | ".join(cells) + " |")
    found = reaches(all_curves)
    lines += ["", "## Labels per task to reach uniform's final accuracy", ""]
    lines.append(
        "| suite | sampler | target (uniform at its last budget) | labels | uniform's labels "
        f"| saving | seeds saving ≥ {GOAL:.0%} (each against its own uniform) |"
    )
    lines.append("|---|---|---|---|---|---|---|")
    for r in found:
        labels = str(r.labels) if r.labels is not None else f"> {r.final_budget}"
        saving = f"{r.saving:.0%}" if r.saving is not None else "-"
        own = r.uniform_labels or r.final_budget
        lines.append(
            f"| {r.suite} | {r.sampler} | {r.target:.3f} | {labels} | {own} | {saving} "
            f"| {r.seed_wins} of {r.seeds} |"
        )
    floors = noise_floor(all_curves)
    lines += [
        "",
        "Noise floor: round 1 is uniform for every sampler, so the samplers' mean accuracies at "
        "the first budget differ only by chance; their range is "
        + (", ".join(f"{s} {v:.3f}" for s, v in floors.items()) or "n/a (one sampler)")
        + ". Differences between curves of that size are not evidence.",
        "",
        f"**Verdict:** {verdict(found)}.",
        "",
    ]
    lines += _per_task(points, budgets)
    return "\n".join(lines) + "\n"


def _per_task(points: Sequence[Point], budgets: Sequence[int]) -> list[str]:
    cells: dict[tuple[str, str, str], dict[int, list[float]]] = defaultdict(
        lambda: defaultdict(list)
    )
    seconds: list[float] = []
    for p in points:
        cells[(p.suite, p.task, p.sampler)][budget_of(points, p.labels, budgets)].append(p.accuracy)
        seconds.append(p.round_seconds)
    present = sorted({b for v in cells.values() for b in v})
    lines = ["## Per task (mean ± std over seeds)", ""]
    lines.append("| suite | task | sampler | " + " | ".join(str(b) for b in present) + " |")
    lines.append("|---|---|---|" + "---|" * len(present))
    order = {s: i for i, s in enumerate(SAMPLER_ORDER)}
    for key in sorted(cells, key=lambda k: (k[0], k[1], order.get(k[2], 99))):
        by = cells[key]
        row = [f"{np.mean(by[b]):.3f} ± {np.std(by[b]):.3f}" if b in by else "-" for b in present]
        lines.append(f"| {' | '.join(key)} | " + " | ".join(row) + " |")
    if seconds:
        lines += ["", f"Rounds: {len(seconds)}, {np.mean(seconds):.1f} s each on average."]
    return lines + _costs(points) + _served(points)


def _later_rounds(points: Sequence[Point]) -> list[tuple[tuple[str, str], list[Point]]]:
    """(suite, sampler) and its rounds after the first (the first: uniform for every sampler,
    and the one that also uploads), in the report's order."""
    groups: dict[tuple[str, str], list[Point]] = defaultdict(list)
    for p in points:
        groups[(p.suite, p.sampler)].append(p)
    order = {s: i for i, s in enumerate(SAMPLER_ORDER)}
    out = []
    for key in sorted(groups, key=lambda k: (k[0], order.get(k[1], 99))):
        low = min(p.labels for p in groups[key])
        out.append((key, [p for p in groups[key] if p.labels > low] or groups[key]))
    return out


def _costs(points: Sequence[Point]) -> list[str]:
    """Mean seconds of a round's parts per suite and sampler (rounds after the first)."""
    lines = [
        "",
        "## Cost of a round (mean seconds; first rounds, which also upload, left out)",
        "",
        "| suite | sampler | rounds | propose | label | train + promote | whole round |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, later in _later_rounds(points):
        parts = [np.mean([getattr(p, f) for p in later]) for f in _COST_FIELDS]
        lines.append(
            f"| {key[0]} | {key[1]} | {len(later)} | "
            + " | ".join(f"{v:.1f}" for v in parts)
            + " |"
        )
    return lines


_COST_FIELDS = ("propose_seconds", "label_seconds", "train_seconds", "round_seconds")


def _served(points: Sequence[Point]) -> list[str]:
    """The pairs each sampler had labelled (rounds after the first), where the CSV has them:
    what an acquisition function changes, beside the accuracy."""
    rows = []
    for key, later in _later_rounds(points):
        measured = [p for p in later if p.return_gap is not None]
        if not measured:
            continue
        values = [
            np.mean([v for p in measured if (v := getattr(p, f)) is not None] or [np.nan])
            for f in ("equal_share", "return_gap", "wrong_share")
        ]
        rows.append(
            f"| {key[0]} | {key[1]} | {len(measured)} | {values[0]:.3f} | {values[1]:.2f} | "
            f"{values[2]:.3f} |"
        )
    if not rows:
        return []
    return [
        "",
        "## The pairs labelled (rounds after the first, means of the rounds)",
        "",
        "Equal: the share of labels that are 'equal'. Return gap: the mean |difference| of the "
        "two segments' ground-truth returns. Wrong: the share of left/right labels against "
        "the ground-truth returns.",
        "",
        "| suite | sampler | rounds | equal | return gap | wrong |",
        "|---|---|---|---|---|---|",
        *rows,
    ]


def plot(
    points: Sequence[Point], budgets: Sequence[int], tasks: Mapping[str, Sequence[str]], path: Path
) -> None:
    """Mean curves per suite, the seeds' min-max as a band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    all_curves = curves(points, budgets, tasks)
    suites = sorted({c.suite for c in all_curves}) or ["(none)"]
    fig, axes = plt.subplots(1, len(suites), figsize=(5.5 * len(suites), 4), squeeze=False)
    for ax, suite in zip(axes[0], suites, strict=True):
        for c in (c for c in all_curves if c.suite == suite):
            xs = sorted(c.by_budget)
            mean = [c.mean(b) for b in xs]
            ax.plot(xs, mean, marker="o", label=c.sampler)
            low = [min(c.by_budget[b]) for b in xs]
            high = [max(c.by_budget[b]) for b in xs]
            ax.fill_between(xs, low, high, alpha=0.15)
        split = "OOD accuracy" if suite == "maniskill" else "validation accuracy"
        ax.set(title=suite, xlabel="labels per task", ylabel=split)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    # On one line beside two suites, on two beside one (it was cut off at the figure's edges).
    sep = " " if len(suites) > 1 else "\n"
    fig.suptitle(f"Label efficiency through the service{sep}(mean over seeds; band: min-max)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(
    points: Sequence[Point],
    budgets: Sequence[int],
    tasks: Mapping[str, Sequence[str]],
    out: Path,
    header: Sequence[str],
) -> dict[str, Path]:
    """results.csv, results.md and results.png under ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {"csv": out / "results.csv", "md": out / "results.md", "png": out / "results.png"}
    write_points(points, paths["csv"])
    paths["md"].write_text(markdown(points, budgets, tasks, header))
    plot(points, budgets, tasks, paths["png"])
    return paths


def summary_line(points: Sequence[Point]) -> dict[str, Any]:
    """Counts of what finished (for the partial-run note)."""
    projects = {(p.suite, p.task, p.sampler, p.seed) for p in points}
    return {"points": len(points), "projects": len(projects)}
