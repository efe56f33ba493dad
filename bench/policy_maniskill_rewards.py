"""What each reward model of the ManiSkill policy table makes of the swapped play data.

The policy table (``recouple bench paper --table policy-maniskill``) trains each reward method
per seed on the 4-task suite and relabels the swapped tasks' play data with it. This script
trains the same models (the table's own code: same data, budget and seeds, so the same
weights) and reports, per task, method and seed, on the play data it relabels:

- the min-max normalised per-step reward's mean and std, and its mean per play source
  (intended, other-cube, noisy, random: docs/offline_rl.md);
- ``intended > other``: the share of (intended, other-cube) episode pairs whose relabelled
  return ranks the intended episode higher, the play-data version of the OOD reward accuracy
  (the validation pairs also pit the larger cube's oracle against the smaller's);
- the Spearman correlation of episode returns with the environment's.

Nothing here touches an evaluation episode. Writes OUT/rewards.csv and OUT/rewards.md.

    python bench/policy_maniskill_rewards.py --tasks pull --seeds 3 --data-dir /work/data \\
        --out results/policy_maniskill/table-quick-pull
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.stats import spearmanr

from experiments.paper.policy_table import policy_setting, reward_models
from experiments.paper.tables import BUDGETS, MULTI_TASK_METHODS, TableContext
from recouple_core.encoders.language import load_language_encoder
from recouple_core.offline.relabel import relabel
from recouple_core.simulators.maniskill.play import SOURCES


def source_stats(data: Any) -> dict[str, float]:
    """Reward statistics of relabelled play data by source (episodes in SOURCES order)."""
    per = data.meta["composition"]
    bounds = data.episode_bounds()
    returns = np.array([data.rewards[a:b].sum() for a, b in bounds])
    env = np.array([data.env_rewards[a:b].sum() for a, b in bounds])
    sources = np.repeat(np.array(list(per)), list(per.values()))
    out = {"reward_mean": float(data.rewards.mean()), "reward_std": float(data.rewards.std())}
    steps = np.repeat(sources, [b - a for a, b in bounds])
    for source in SOURCES:
        out[f"mean_{source}"] = float(data.rewards[steps == source].mean())
    intended, other = returns[sources == "intended"], returns[sources == "other-cube"]
    out["intended_over_other"] = float((intended[:, None] > other[None, :]).mean())
    out["return_spearman_env"] = float(spearmanr(returns, env).statistic)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--tasks", default="pick,pull")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--profile", default="quick", choices=list(BUDGETS))
    parser.add_argument("--data-dir", type=Path, default=Path(".recouple/benchmarks"))
    parser.add_argument("--encoder", default="minilm")
    args = parser.parse_args()
    torch.set_num_threads(1)
    ctx = TableContext(args.data_dir, args.profile, BUDGETS[args.profile], False)
    setting = policy_setting(
        "policy-maniskill", ctx, observation="state", workers=2, tasks=args.tasks.split(",")
    )
    encoder = load_language_encoder(args.encoder)
    env_rows = [
        {"task": t, "method": "env", "seed": "", **source_stats(d)}
        for t, d in setting.plays.items()
    ]
    rows = []
    for seed in range(args.seeds):
        for method in MULTI_TASK_METHODS:
            scorer, accuracy = reward_models(setting, method, seed, encoder, "cpu")
            for task, play in setting.plays.items():
                scored = relabel(scorer, play, source=f"{method} seed {seed}")
                stats = source_stats(scored)
                rows.append(
                    {
                        "task": task,
                        "method": method,
                        "seed": seed,
                        "ood_accuracy": accuracy[task],
                        **stats,
                    }
                )
                print(
                    f"{task} {method} seed {seed}: OOD accuracy {accuracy[task]:.3f}, "
                    f"intended > other {stats['intended_over_other']:.3f}",
                    flush=True,
                )
    args.out.mkdir(parents=True, exist_ok=True)
    columns = ["task", "method", "seed", "ood_accuracy", "reward_mean", "reward_std"]
    columns += [f"mean_{s}" for s in SOURCES] + ["intended_over_other", "return_spearman_env"]
    with (args.out / "rewards.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(env_rows + rows)
    lines = [
        "# Relabelled play data per reward model (mean over seeds)",
        "",
        f"Command: `python {' '.join(sys.argv)}`. The table's reward models (profile "
        f"{args.profile}, seeds 0..{args.seeds - 1}), retrained by its own code; per-step "
        "rewards min-max normalised per dataset, as the table's IQL sees them.",
        "",
        "| task | method | OOD accuracy | reward mean ± std | "
        + " | ".join(f"mean, {s}" for s in SOURCES)
        + " | intended > other (episodes) | return Spearman with env |",
        "|---|---|---|---|" + "---|" * len(SOURCES) + "---|---|",
    ]
    for task in setting.plays:
        for method in ("env", *MULTI_TASK_METHODS):
            runs = [r for r in env_rows + rows if r["task"] == task and r["method"] == method]
            mean = {k: float(np.mean([r[k] for r in runs])) for k in columns[4:]}
            acc = "–" if method == "env" else f"{np.mean([r['ood_accuracy'] for r in runs]):.3f}"
            lines.append(
                f"| {task} | {method} | {acc} | "
                + f"{mean['reward_mean']:.3f} ± {mean['reward_std']:.3f} | "
                + " | ".join(f"{mean[f'mean_{s}']:.3f}" for s in SOURCES)
                + f" | {mean['intended_over_other']:.3f} | {mean['return_spearman_env']:.3f} |"
            )
    (args.out / "rewards.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
