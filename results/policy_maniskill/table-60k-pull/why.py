"""What the relabelled play data looked like to each seed's policy, against its success.

Joins the 60k table's parts (success over the table's 20 evaluation episodes per seed) with
``../table-quick-pull/rewards.csv``: the same reward models (the 60k table keeps quick's
reward budget and data seed; the reward means agree with the parts' own record, checked
below), each seed's relabelled play data summarised per source. Nothing here reads an
evaluation episode beyond the success the parts recorded. Writes why.md next to this file.

    python results/policy_maniskill/table-60k-pull/why.py
"""

import csv
import json
from pathlib import Path

import numpy as np
from scipy.stats import pearsonr, spearmanr

HERE = Path(__file__).parent
REWARDS = HERE.parent / "table-quick-pull" / "rewards.csv"
METHODS = ["bt-multi", "rfp", "recouple-ec", "recouple-ic"]


def main() -> None:
    rows = {}
    with REWARDS.open() as f:
        for r in csv.DictReader(f):
            if r["method"] != "env":
                rows[(r["method"], int(r["seed"]))] = r
    table = []
    for (method, seed), r in sorted(
        rows.items(), key=lambda kv: (METHODS.index(kv[0][0]), kv[0][1])
    ):
        part = HERE / "parts" / f"seed-{seed}-iql-{method}.json"
        if not part.exists():
            continue
        (row,) = json.loads(part.read_text())["rows"]
        std = float(r["reward_std"])
        intended, random_ = float(r["mean_intended"]), float(r["mean_random"])
        other, noisy = float(r["mean_other-cube"]), float(r["mean_noisy"])
        table.append(
            {
                "method": method,
                "seed": seed,
                "success": row["success"],
                "ood_accuracy": row["ood_accuracy"],
                "mean_part": row["reward_mean"],
                "mean_csv": float(r["reward_mean"]),
                "mean_check": abs(row["reward_mean"] - float(r["reward_mean"])),
                "intended_minus_random": (intended - random_) / std,
                "intended_minus_noisy": (intended - noisy) / std,
                "intended_minus_other": (intended - other) / std,
                "intended_over_other": float(r["intended_over_other"]),
                "return_spearman_env": float(r["return_spearman_env"]),
            }
        )
    worst = max(t["mean_check"] for t in table)
    success = np.array([t["success"] for t in table])
    lines = [
        "# Why the learned rewards' policies differ: the relabelled play data, per seed",
        "",
        "Command: `python results/policy_maniskill/table-60k-pull/why.py`. Rows: the 60k table's",
        "parts (IQL, 60k updates, [256, 256]; success over the 20 evaluation episodes) joined with",
        "the same reward models' relabelled play data (`../table-quick-pull/rewards.csv`: per-step",
        "rewards min-max normalised per dataset, as IQL sees them). Gaps are in units of the",
        "relabelled reward's std. The reward means of the two records agree to within"
        f" {worst:.4f}.",
        "",
        "| method | seed | success | OOD accuracy | reward mean, part / rewards.csv"
        " | intended − random | intended − noisy | intended − other cube"
        " | intended > other (episodes) | return Spearman with env |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for t in table:
        lines.append(
            f"| {t['method']} | {t['seed']} | {t['success']:.2f} | {t['ood_accuracy']:.2f}"
            f" | {t['mean_part']:.3f} / {t['mean_csv']:.3f}"
            f" | {t['intended_minus_random']:+.2f} | {t['intended_minus_noisy']:+.2f}"
            f" | {t['intended_minus_other']:+.2f} | {t['intended_over_other']:.3f}"
            f" | {t['return_spearman_env']:.3f} |"
        )
    lines += [
        "",
        f"Correlation with success over these {len(table)} (method, seed) rows:",
        "",
        "| diagnostic | Pearson (p) | Spearman (p) |",
        "|---|---|---|",
    ]
    for key in (
        "ood_accuracy",
        "intended_minus_random",
        "intended_minus_noisy",
        "intended_minus_other",
        "intended_over_other",
        "return_spearman_env",
    ):
        x = np.array([t[key] for t in table])
        p, s = pearsonr(x, success), spearmanr(x, success)
        lines.append(
            f"| {key} | {p.statistic:+.3f} ({p.pvalue:.3f}) | {s.statistic:+.3f} ({s.pvalue:.3f}) |"
        )
    (HERE / "why.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
