"""Run a command; report CPU seconds used by postgres processes meanwhile (sampled per pid)."""

import os
import subprocess
import sys
import threading
import time

tick = os.sysconf("SC_CLK_TCK")


def pg_cpu():
    out = {}
    for p in os.listdir("/proc"):
        if not p.isdigit():
            continue
        try:
            with open(f"/proc/{p}/stat") as f:
                s = f.read()
        except OSError:
            continue
        name = s[s.index("(") + 1 : s.rindex(")")]
        if name.startswith("postgres"):
            fields = s[s.rindex(")") + 2 :].split()
            out[int(p)] = (int(fields[11]) + int(fields[12])) / tick
    return out


def busy():
    with open("/proc/stat") as f:
        v = list(map(int, f.readline().split()[1:]))
    return (sum(v) - v[3] - v[4]) / tick, sum(v) / tick


b0 = busy()
base = pg_cpu()
seen = dict(base)
stop = False


def sample():
    while not stop:
        for k, v in pg_cpu().items():
            seen[k] = max(v, seen.get(k, 0))
        time.sleep(1.0)


t = threading.Thread(target=sample)
t.start()
rc = subprocess.call(sys.argv[1:])
stop = True
t.join()
used = sum(v - base.get(k, 0) for k, v in seen.items())
b1 = busy()
print(f"machine busy {b1[0] - b0[0]:.2f} s of {b1[1] - b0[1]:.2f} s (all cores)")
print(f"postgres CPU during the run: {used:.2f} s")
sys.exit(rc)
