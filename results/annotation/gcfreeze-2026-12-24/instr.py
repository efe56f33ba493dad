"""Instrumented app: loop-lag monitor and slow-request log (stderr)."""

import asyncio
import gc
import sys
import time

import server.main

_gc = {}


def _cb(phase, info):
    if phase == "start":
        _gc["t"] = time.perf_counter()
    else:
        d = time.perf_counter() - _gc.get("t", time.perf_counter())
        if d > 0.01:
            print(
                f"GC {time.time():.3f} gen{info['generation']} {d * 1000:.0f} ms"
                f" collected {info['collected']}",
                file=sys.stderr,
                flush=True,
            )


gc.callbacks.append(_cb)


def create_app():
    app = server.main.create_app()
    started = False

    async def monitor():
        while True:
            t = time.perf_counter()
            await asyncio.sleep(0.005)
            lag = time.perf_counter() - t - 0.005
            if lag > 0.03:
                print(f"LAG {time.time():.3f} {lag * 1000:.0f} ms", file=sys.stderr, flush=True)

    async def wrapped(scope, receive, send):
        nonlocal started
        if not started and scope["type"] == "http":
            started = True
            asyncio.get_running_loop().create_task(monitor())
        t0 = time.time()
        await app(scope, receive, send)
        if scope["type"] == "http":
            d = time.time() - t0
            if d > 0.1 or scope["path"].endswith("/queries"):
                print(
                    f"REQ {t0:.3f} {d * 1000:.0f} ms {scope['method']} {scope['path']}",
                    file=sys.stderr,
                    flush=True,
                )

    return wrapped
