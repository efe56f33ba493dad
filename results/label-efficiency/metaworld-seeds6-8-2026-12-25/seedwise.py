"""Seed by seed, on suite means (the mean over the suite's tasks) of a label-efficiency
results.csv: uniform's accuracy at the last budget (its target), the first budget at which each
sampler's curve reaches it, and the cells (sampler, seed, budget after the first) above, equal to
or below the same seed's uniform (to 6 decimals, so that equal means count as equal).

    python seedwise.py RESULTS_CSV
"""

import csv
import sys
from collections import defaultdict

acc: dict[tuple[str, int, int], list[float]] = defaultdict(list)
with open(sys.argv[1]) as fh:
    for row in csv.DictReader(fh):
        acc[(row["sampler"], int(row["seed"]), int(row["labels"]))].append(float(row["accuracy"]))
mean = {k: sum(v) / len(v) for k, v in acc.items()}
samplers = list(dict.fromkeys(s for s, _, _ in mean))
seeds = sorted({seed for _, seed, _ in mean})
budgets = sorted({b for _, _, b in mean})
active = [s for s in samplers if s != "uniform"]

print("| seed | target | " + " | ".join(samplers) + " |")
print("|---" * (len(samplers) + 2) + "|")
for seed in seeds:
    target = mean[("uniform", seed, budgets[-1])]
    first = [  # compared exactly, as the report's seed-by-seed rule compares
        next((str(b) for b in budgets if mean[(s, seed, b)] >= target), "never") for s in samplers
    ]
    print(f"| {seed} | {target:.3f} | " + " | ".join(first) + " |")

print()
print("| sampler | above uniform | equal | below |")
print("|---|---|---|---|")
totals = [0, 0, 0]
for s in active:
    counts = [0, 0, 0]
    for seed in seeds:
        for b in budgets[1:]:
            x, u = round(mean[(s, seed, b)], 6), round(mean[("uniform", seed, b)], 6)
            counts[0 if x > u else 1 if x == u else 2] += 1
    totals = [t + c for t, c in zip(totals, counts, strict=True)]
    print(f"| {s} | {counts[0]} | {counts[1]} | {counts[2]} |")
print(f"| all | {totals[0]} | {totals[1]} | {totals[2]} |")
