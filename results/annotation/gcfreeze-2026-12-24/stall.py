"""api_latency --during-pairs, the creation from another process (or a thread), wall times.

Run with this folder on PYTHONPATH (the server imports instr.py from it)."""

import os
import subprocess
import sys
import time

sys.path.insert(0, __import__("os").path.dirname(os.path.abspath(__file__)))  # instr.py
import bench.api_latency as b

mode = sys.argv.pop(1)  # thread | process
if "--instr" in sys.argv:
    sys.argv.remove("--instr")
    b.start_server.__kwdefaults__["factory"] = "instr:create_app"
orig_create = b.create_pairs


def create_proc(base, project_id, admin, n, out):
    t0 = time.time()
    code = (
        "import httpx,sys,time;t=time.perf_counter();"
        "r=httpx.post(sys.argv[1],json={'n_pairs':int(sys.argv[3]),'seed':12345},"
        "headers={'Authorization':'Bearer '+sys.argv[2]},timeout=600);"
        "print(r.status_code, round(time.perf_counter()-t,1))"
    )
    r = subprocess.run(
        [sys.executable, "-c", code, f"{base}/api/v1/projects/{project_id}/queries", admin, str(n)],
        capture_output=True,
        text=True,
    )
    out.append(f"creation of {n} pairs (process): {r.stdout.strip()} s, {t0:.3f}-{time.time():.3f}")


def create_thread(base, project_id, admin, n, out):
    t0 = time.time()
    orig_create(base, project_id, admin, n, out)
    out[-1] += f", {t0:.3f}-{time.time():.3f}"


b.create_pairs = create_proc if mode == "process" else create_thread
orig_label = b.label


async def label(base, project_id, token, n, times, errors):
    # record absolute wall time of slow requests: wrap times lists
    class L(list):
        def __init__(self, name):
            super().__init__()
            self.name = name

        def append(self, v):
            super().append(v)
            if v[1] > 0.1:
                print(f"SLOW {self.name} {time.time() - v[1]:.3f} {v[1] * 1000:.0f} ms", flush=True)

    if not isinstance(times["next"], L):
        times["next"], times["submit"] = L("next"), L("submit")
    await orig_label(base, project_id, token, n, times, errors)


b.label = label
sys.exit(b.main())
