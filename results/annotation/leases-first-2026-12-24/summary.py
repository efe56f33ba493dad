"""Summarise ab.sh outputs: per setting and endpoint, the p99 range, the p99 without each
client's first request, the median p50 and the mean labels/s (python summary.py FILE...)."""

import re
import statistics as st
import sys

for name in sys.argv[1:]:
    rows: dict[tuple[str, str, str], list[list[float]]] = {}
    setting = ""
    with open(name) as f:
        lines = f.read().splitlines()
    for line in lines:
        m = re.match(r"## round \d+: (.*) \(", line)
        if m:
            setting = m.group(1)
            continue
        p = line.split()
        if len(p) == 8 and p[1] in ("next", "submit"):
            rows.setdefault((setting, p[0], p[1]), []).append([float(x) for x in p[3:]])
    print(name)
    print(
        "| setting | clients | endpoint | p50 (median) | p99 | p99, 1st left out"
        " | labels/s, mean (runs) |"
    )
    print("|---|---|---|---|---|---|---|")
    for (setting, clients, endpoint), v in rows.items():
        col = list(zip(*v, strict=True))
        print(
            f"| {setting} | {clients} | {endpoint} | {st.median(col[0]):.1f} "
            f"| {min(col[1]):.1f}-{max(col[1]):.1f} | {min(col[4]):.1f}-{max(col[4]):.1f} "
            f"| {st.mean(col[2]):.1f} ({', '.join(f'{x:.0f}' for x in col[2])}) |"
        )
