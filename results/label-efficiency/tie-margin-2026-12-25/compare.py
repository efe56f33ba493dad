"""Cell-by-cell comparison of samplers in a label-efficiency results.csv: for each (task, seed,
budget) after the first budget, is sampler X above, equal to or below sampler Y?

    python compare.py RESULTS_CSV X:Y [X:Y ...]
"""

import csv
import sys
from collections import defaultdict

path, pairs = sys.argv[1], [p.split(":") for p in sys.argv[2:]]
acc: dict[str, dict[tuple[str, str, int], float]] = defaultdict(dict)
with open(path) as fh:
    for row in csv.DictReader(fh):
        cell = (row["task"], row["seed"], int(row["labels"]))
        acc[row["sampler"]][cell] = float(row["accuracy"])
first = min(budget for cells in acc.values() for _, _, budget in cells)
print("| sampler | against | above | equal | below |")
print("|---|---|---|---|---|")
for x, y in pairs:
    cells = [c for c in acc[x] if c in acc[y] and c[2] != first]
    above = sum(acc[x][c] > acc[y][c] for c in cells)
    below = sum(acc[x][c] < acc[y][c] for c in cells)
    print(f"| {x} | {y} | {above} | {len(cells) - above - below} | {below} |")
