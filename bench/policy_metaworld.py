"""Offline RL on Meta-World play data: IQL with the environment reward vs BC (the issue's check).

The issue's first check (docs/offline_rl.md): with the ground-truth reward, IQL must clearly
beat BC on the same play data, or comparing reward models through IQL means nothing.

Stages:

1. ``data``: the Meta-World suite's trajectories (the paper's counts, suite seed 0, cached
   under ``--data-dir`` and shared with ``recouple bench paper --table metaworld`` and
   ``--table policy-metaworld``) and the task's 4000 play segments of T = 32 as the suite draws
   them, with the environment reward min-max normalised to [0, 1]; the policy observes the goal
   hidden (as the play data is stored) or visible (``--observation``).
2. ``train``: IQL on that reward and BC, per seed, at the budget given on the command line; the
   final policy is evaluated on ``--episodes`` seeded episodes of 500 steps (success: any success
   within the episode). ``--eval-every N`` also records a learning curve (the same episodes every
   N updates; nothing is selected on it) and draws it in OUT/curve.png.
3. ``--experts``: the noiseless scripted expert on the same episodes, told the goal (sighted) or
   only the goal range's centre (blind): the ceilings of the two observations.

    python bench/policy_metaworld.py --out results/policy_metaworld/visible \
        --observation goal-visible --steps 10000 --hidden 256,256 --eval-every 2000
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from experiments.paper.policy import (
    EVAL_SEED,
    PolicyBudget,
    expert_success,
    play_transitions,
    task_episodes,
    train_policy,
)
from recouple_core.simulators.metaworld.goals import OBSERVATIONS
from recouple_core.simulators.metaworld.tasks import NOVEL_TASK, TASKS

LABELS = {"iql": "IQL, environment reward", "bc": "BC"}


def load_data(args: argparse.Namespace) -> Any:
    """The task's play transitions (its training episodes are collected once and cached)."""
    cache = args.data_dir / "policy-metaworld"
    episodes = task_episodes(cache, args.task, args.suite_seed)
    return play_transitions(
        episodes, args.task, segments=4000, suite_seed=args.suite_seed, observation=args.observation
    )


def run_experts(args: argparse.Namespace) -> dict[str, Any]:
    """Sighted and blind expert success on the evaluation episodes of each seed."""
    out: dict[str, Any] = {"task": args.task, "episodes": args.episodes}
    for sighted in (True, False):
        name = "sighted" if sighted else "blind"
        rates = [
            expert_success(args.task, args.episodes, EVAL_SEED + s, sighted=sighted)
            for s in range(args.seeds)
        ]
        out[name] = {"per_seed": rates, "mean": float(np.mean(rates))}
    return out


def summary_lines(rows: list[dict[str, Any]]) -> list[str]:
    """The Markdown table: success mean ± std over seeds, per seed, and the wall times."""
    lines = [
        "| method | success (mean ± std) | per seed | train s | eval s |",
        "|---|---|---|---|---|",
    ]
    for algo, label in LABELS.items():
        runs = [r for r in rows if r["algo"] == algo]
        if not runs:
            continue
        rates = [float(r["success"]) for r in runs]
        lines.append(
            f"| {label} | {np.mean(rates):.3f} ± {np.std(rates):.3f} | "
            + ", ".join(f"{r:.2f}" for r in rates)
            + f" | {sum(r['train_s'] for r in runs):.0f} | {sum(r['eval_s'] for r in runs):.0f} |"
        )
    return lines


def plot_curves(rows: list[dict[str, Any]], path: Path, title: str) -> None:
    """Success against updates, one line per run (final policy = last point)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    colours = {"iql": "tab:blue", "bc": "tab:orange"}
    for r in rows:
        if r["curve"]:
            steps = [p["step"] for p in r["curve"]]
            rates = [p["success_rate"] for p in r["curve"]]
            label = f"{r['algo']} seed {r['seed']}"
            ax.plot(
                steps,
                rates,
                marker="o",
                color=colours[r["algo"]],
                alpha=0.4 + 0.2 * r["seed"],
                label=label,
            )
    ax.set_xlabel("updates")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(
    rows: list[dict[str, Any]],
    data_meta: dict[str, Any],
    args: argparse.Namespace,
    wall_s: float,
    timing: str = "wall time so far",
) -> None:
    """OUT/results.{json,csv,md} and, with curves, OUT/curve.png."""
    out: Path = args.out
    (out / "results.json").write_text(json.dumps({"data": data_meta, "runs": rows}, indent=1))
    with (out / "results.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["algo", "seed", "success", "mean_return", "train_s", "eval_s"])
        for r in rows:
            writer.writerow(
                [
                    r["algo"],
                    r["seed"],
                    r["success"],
                    f"{r['mean_return']:.2f}",
                    r["train_s"],
                    r["eval_s"],
                ]
            )
    header = (
        f"Meta-World {args.task}, play data: 4000 segments of T = 32, policy observation "
        f"{args.observation}; {args.steps} updates, hidden {args.hidden}, {args.episodes} "
        f"evaluation episodes per policy (seeds {EVAL_SEED} + training seed), final policy.\n\n"
        f"Command: `python {' '.join(sys.argv)}`; {timing} {wall_s / 60:.1f} min.\n\n"
    )
    lines = summary_lines(rows)
    if any(r["curve"] for r in rows):
        plot_curves(
            rows,
            out / "curve.png",
            f"{args.task}, {args.observation}: success every {args.eval_every} updates",
        )
        lines += [
            "",
            "Learning curve (success every "
            + f"{args.eval_every} updates; nothing selected on it): curve.png",
        ]
    (out / "results.md").write_text(header + "\n".join(lines) + "\n")
    print(header + "\n".join(lines), flush=True)


def merge_seeds(out: Path) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The runs of OUT/seed-*/results.json (``--only-seed`` runs), in seed order."""
    parts = [json.loads(p.read_text()) for p in sorted(out.glob("seed-*/results.json"))]
    if not parts:
        raise SystemExit(f"no {out}/seed-*/results.json to merge")
    rows = sorted(
        (r for p in parts for r in p["runs"]), key=lambda r: (r["seed"], r["algo"] != "iql")
    )
    return rows, parts[0]["data"]


def main() -> None:
    """Parse the arguments and run the stages."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--task", default=NOVEL_TASK, choices=list(TASKS))
    parser.add_argument("--observation", default="goal-hidden", choices=OBSERVATIONS)
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--hidden", default="256,256")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument(
        "--only-seed",
        type=int,
        help="run this training seed alone, into OUT/seed-N (OUT/seed-N-ALGOS with --algos other "
        "than iql,bc; several can run side by side)",
    )
    parser.add_argument(
        "--merge", action="store_true", help="only merge OUT/seed-*/results.json into OUT"
    )
    parser.add_argument("--algos", default="iql,bc")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--eval-every", type=int, default=0, help="curve points (0: final only)")
    parser.add_argument("--suite-seed", type=int, default=0)
    parser.add_argument("--data-dir", type=Path, default=Path(".recouple/benchmarks"))
    parser.add_argument(
        "--policy-dir",
        type=Path,
        help="where the policy checkpoints go (default .recouple/policies/OUT's name; not OUT, "
        "which is committed)",
    )
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--data-only", action="store_true", help="stop after the play data")
    parser.add_argument("--experts", action="store_true", help="only the experts' success")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(args.threads)
    start = time.time()
    if args.experts:
        result = run_experts(args)
        result["wall_s"] = round(time.time() - start, 1)
        (args.out / "experts.json").write_text(json.dumps(result, indent=1))
        print(json.dumps(result))
        return
    if args.merge:
        merged, meta = merge_seeds(args.out)
        seconds = sum(r["train_s"] + r["eval_s"] for r in merged)
        write_report(
            merged,
            meta,
            args,
            seconds,
            "merged runs (seeds side by side); their train + evaluation time summed",
        )
        return
    policies = args.policy_dir or Path(".recouple/policies") / args.out.name
    if args.only_seed is not None:
        algos = "" if args.algos == "iql,bc" else "-" + args.algos.replace(",", "-")
        args.out = args.out / f"seed-{args.only_seed}{algos}"
        args.out.mkdir(parents=True, exist_ok=True)
    data = load_data(args)
    meta = {
        **dict(data.meta),
        "n_transitions": data.n_transitions,
        "data_s": round(time.time() - start, 1),
    }
    print(json.dumps(meta, indent=1), flush=True)
    if args.data_only:
        return
    hidden = tuple(int(h) for h in args.hidden.split(","))
    budget = PolicyBudget(args.steps, hidden, args.episodes, args.eval_every, 500, "command line")
    rows: list[dict[str, Any]] = []
    seeds = range(args.seeds) if args.only_seed is None else [args.only_seed]
    for seed in seeds:
        for algo in args.algos.split(","):
            run = train_policy(
                data,
                algo,
                seed,
                budget,
                policies / f"{algo}-seed{seed}",
                task=args.task,
                progress=True,
            )
            rows.append(run)
            write_report(rows, meta, args, time.time() - start)  # after every run


if __name__ == "__main__":
    main()
