"""Throughput of the scoring endpoint on loopback, and its HTTP overhead against in-process.

Starts the service in its own process (uvicorn on 127.0.0.1, SQLite in a temporary folder
unless --database-url is given) with one registered, active model of the production shape
(state MLP 512-512, MiniLM task embedding of width 384; weights as initialised: scoring costs
the same for any weights), then:

1. N keep-alive connections (1, 8, 32; a raw asyncio HTTP/1.1 client, cheap beside the
   server) each POST one 64-step Meta-World push trajectory in a loop for ``--seconds``:
   requests per second, p50/p99 latency and the server's CPU time a request, for our endpoint
   with a JSON body and with a raw float32 body (both answered by the fast path,
   server/scoring/fast_path.py), for our FastAPI route alone (a query string bypasses the fast
   path) and for the thinnest endpoint (``thin_app``: pydantic parses the same JSON, the same
   scorer runs; no auth, no database), started beside it and measured in alternating slices
   at each level (the same load drift for all); every row carries its ratios to the thin
   endpoint. Our answers are checked equal to the thin endpoint's first;
2. batch scoring of ``--batch`` such trajectories as one .npz request, against the same call
   to ``RewardScorer.score`` in this process: trajectories per second, and their ratio.

    .venv/bin/python bench/scoring.py [--clients 1 8 32] [--seconds 5] [--batch 256] [--workers 1]
"""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import os
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import torch
from fastapi import FastAPI
from pydantic import BaseModel
from sqlalchemy.orm import Session

from bench.api_latency import cpu_seconds, free_port, start_server
from bench.rawhttp import Connection
from recouple_core.checkpoint import load_checkpoint, save_checkpoint
from recouple_core.encoders.language import load_language_encoder
from recouple_core.encoders.trajectory import StateEncoder
from recouple_core.inference import RewardScorer
from recouple_core.reward.model import RewardModel
from server.config import Settings
from server.db.models import ObservationKind, Project
from server.db.session import make_engine, make_sessionmaker
from server.db.training_models import (
    ModelPromotion,
    ModelVersion,
    PromotionReason,
    ScoringKey,
    TrainingRunStatus,
    TrainingTrigger,
    new_run,
)
from server.migrate import upgrade_database
from server.scoring.decoding import FLOAT32_TYPE, SHAPE_HEADER
from server.security import hash_token, new_token

TASK = "push the puck to the goal"


def meta_world_trajectory(steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(obs, actions) of a noisy-expert Meta-World push rollout of ``steps`` steps."""
    from recouple_core.simulators.metaworld import collect_episode

    ep = collect_episode("push", noise=0.1, seed=0, max_steps=steps)
    if len(ep) < steps:
        raise RuntimeError(f"the episode ended after {len(ep)} steps")
    return ep.obs.astype(np.float32), ep.actions.astype(np.float32)


def _project(session: Session) -> Project:
    project = Project(
        name=f"bench-{uuid.uuid4().hex[:6]}",
        task_text=TASK,
        rationale_prompt="why?",
        observation_kind=ObservationKind.STATE,
        observation_shape=[39],
        action_dim=4,
        segment_length=64,
    )
    session.add(project)
    session.flush()
    return project


def register_model(settings: Settings, encoder_spec: str) -> tuple[str, str, Path]:
    """A project with one active model version and a scoring key: (project id, key, ckpt)."""
    upgrade_database(settings.resolved_database_url)
    encoder = load_language_encoder(encoder_spec)
    model = RewardModel(StateEncoder(39, 4, encoder.dim, (512, 512)))
    factory = make_sessionmaker(make_engine(settings.resolved_database_url))
    key = new_token()
    with factory.begin() as session:
        project = _project(session)
        run = new_run(project.id, TrainingTrigger.MANUAL, {"encoder": encoder_spec})
        run.status = TrainingRunStatus.SUCCEEDED
        session.add(run)
        session.flush()
        relative = f"models/{project.id}/{run.id}"
        path = settings.data_dir / relative
        save_checkpoint(path, model, encoder_spec=encoder.spec, encoder_dim=encoder.dim)
        version = ModelVersion(
            project_id=project.id, run_id=run.id, version=1, checkpoint=relative,
            encoder=encoder.spec, method="bt-multi", holdout_accuracy=None, metrics={},
            config={}, label_snapshot={},
        )  # fmt: skip
        session.add(version)
        session.flush()
        reason = PromotionReason.MANUAL
        session.add(ModelPromotion(project_id=project.id, version_id=version.id, reason=reason))
        session.add(ScoringKey(project_id=project.id, name="bench", token_hash=hash_token(key)))
        return str(project.id), key, path


class ThinBody(BaseModel):
    """The thin endpoint's body: the same JSON as ours, as pydantic lists of floats."""

    obs: list[list[float]]
    actions: list[list[float]]


def thin_app() -> FastAPI:
    """The thinnest scoring endpoint: parse, score with the same scorer, answer (no auth, no DB).

    Reads the checkpoint named by ``BENCH_THIN_CHECKPOINT``; ``uvicorn --factory``.
    """
    torch.set_num_threads(1)  # as the server's scorer cache does
    ckpt = load_checkpoint(Path(os.environ["BENCH_THIN_CHECKPOINT"]))
    scorer = RewardScorer(ckpt.model, load_language_encoder(ckpt.encoder_spec))
    app = FastAPI()

    @app.get("/api/v1/health")
    def health() -> dict[str, str]:
        return {"status": "ok"}

    @app.post("/score")
    def score(body: ThinBody) -> dict[str, object]:
        obs = np.asarray(body.obs, np.float32)[None]
        act = np.asarray(body.actions, np.float32)[None]
        result = scorer.score(obs, act, TASK)
        return {"step_rewards": result.step_rewards[0].tolist(), "total": float(result.returns[0])}

    return app


@dataclass(frozen=True)
class Target:
    """One endpoint and body to load: its URL, headers and content."""

    name: str
    url: str
    headers: dict[str, str]
    content: bytes
    server_pid: int


async def connection_loop(
    target: Target, until: float, out: list[float], errors: list[int]
) -> None:
    """One keep-alive connection POSTing the target's body until ``until`` (latencies in s),
    with the raw client of bench/rawhttp.py (cheap beside the server)."""
    url = httpx.URL(target.url)
    async with Connection(f"{url.scheme}://{url.host}:{url.port}") as conn:
        request = conn.request(url.raw_path.decode(), target.content, target.headers)
        while time.perf_counter() < until:
            t0 = time.perf_counter()
            status, _ = await conn.send(request)
            out.append(time.perf_counter() - t0)
            if status != 200:
                errors.append(status)


def run_level(target: Target, clients: int, seconds: float) -> tuple[list[float], float, int]:
    """``clients`` connections on one target for ``seconds``: (latencies in s, wall, errors)."""
    latencies: list[list[float]] = [[] for _ in range(clients)]
    errors: list[int] = []

    async def level() -> None:
        until = time.perf_counter() + seconds
        await asyncio.gather(
            *(connection_loop(target, until, latencies[i], errors) for i in range(clients))
        )

    start = time.perf_counter()
    asyncio.run(level())
    return [x for xs in latencies for x in xs], time.perf_counter() - start, len(errors)


def interleaved(
    all_targets: tuple[Target, ...], clients: int, seconds: float, rounds: int
) -> list[tuple[float, float, float, int, float]]:
    """Each target's (req/s, p50 ms, p99 ms, errors, server CPU ms a request) over ``rounds``
    alternating slices.

    On a shared machine the load drifts; slices taken in turn give every target the same mix.
    The server's CPU time a request moves far less with the load than req/s does: where the
    machine is shared, it is the steadier measure of what a request costs.
    """
    times: list[list[float]] = [[] for _ in all_targets]
    walls, errors = [0.0] * len(all_targets), [0] * len(all_targets)
    cpu = [0.0] * len(all_targets)
    for r in range(rounds):
        for i in np.roll(np.arange(len(all_targets)), r):
            before = cpu_seconds(all_targets[i].server_pid)
            lat, wall, err = run_level(all_targets[i], clients, seconds / rounds)
            cpu[i] += cpu_seconds(all_targets[i].server_pid) - before
            times[i] += lat
            walls[i] += wall
            errors[i] += err
    out = []
    for lat, wall, err, used in zip(times, walls, errors, cpu, strict=True):
        p50, p99 = np.percentile(np.array(lat) * 1000, [50, 99])
        out.append((len(lat) / wall, float(p50), float(p99), err, used / len(lat) * 1000))
    return out


def targets(
    ours: tuple[str, int], thin: tuple[str, int], key: str, obs: np.ndarray, act: np.ndarray
) -> tuple[Target, ...]:
    """Our endpoint with JSON and with raw float32, our FastAPI route alone with JSON, and the
    thin endpoint with the same JSON (last: the ratios are to it); each (URL, server pid)."""
    body = json.dumps({"obs": obs.tolist(), "actions": act.tolist()}).encode()
    as_json = {"content-type": "application/json"}
    raw = {"content-type": FLOAT32_TYPE, SHAPE_HEADER: str(len(obs))}
    bearer = {"Authorization": f"Bearer {key}"}
    content = obs.astype("<f4").tobytes() + act.astype("<f4").tobytes()
    (url, pid), (thin_url, thin_pid) = ours, thin
    # Any query string sends a request past the fast path (server/scoring/fast_path.py).
    route = f"{url}?ensemble_std=false"
    return (
        Target("ours, JSON", url, {**bearer, **as_json}, body, pid),
        Target("ours, float32", url, {**bearer, **raw}, content, pid),
        Target("ours, JSON, FastAPI route", route, {**bearer, **as_json}, body, pid),
        Target("thin, JSON", thin_url, as_json, body, thin_pid),
    )


def same_numbers(ours: Target, thin: Target) -> bool:
    """Whether both endpoints answer the same step rewards for the same trajectory."""
    with httpx.Client(timeout=60) as http:
        a = http.post(ours.url, content=ours.content, headers=ours.headers).json()["items"][0]
        b = http.post(thin.url, content=thin.content, headers=thin.headers).json()
    return bool(a["step_rewards"] == b["step_rewards"] and a["total"] == b["total"])


def print_levels(
    all_targets: tuple[Target, ...], levels: list[int], seconds: float, rounds: int
) -> None:
    """A table: each level runs every target in alternating slices; ratios are to the thin one."""
    print(
        "| clients | endpoint | req/s | p50 ms | p99 ms | errors | server CPU ms/req "
        "| req/s vs thin | thin's CPU/req over ours |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for clients in levels:
        stats = interleaved(all_targets, clients, seconds, rounds)
        thin_rate, thin_cpu = stats[-1][0], stats[-1][4]
        for target, (rate, p50, p99, errors, cpu) in zip(all_targets, stats, strict=True):
            print(
                f"| {clients} | {target.name} | {rate:.1f} | {p50:.1f} | {p99:.1f} | {errors} "
                f"| {cpu:.2f} | {rate / thin_rate:.2f} | {thin_cpu / cpu:.2f} |",
                flush=True,
            )


def batch_rates(
    url: str, key: str, ckpt: Path, obs: np.ndarray, act: np.ndarray, batch: int, repeats: int
) -> tuple[float, float]:
    """Trajectories per second of one ``batch``-sized request, over HTTP and in process."""
    obs_b, act_b = np.repeat(obs[None], batch, 0), np.repeat(act[None], batch, 0)
    buf = io.BytesIO()
    np.savez(buf, obs=obs_b, act=act_b)
    headers = {"Authorization": f"Bearer {key}", "content-type": "application/x-npz"}
    with httpx.Client(timeout=120) as http:
        http.post(url, content=buf.getvalue(), headers=headers).raise_for_status()  # warm-up
        t0 = time.perf_counter()
        for _ in range(repeats):
            http.post(url, content=buf.getvalue(), headers=headers).raise_for_status()
        http_rate = batch * repeats / (time.perf_counter() - t0)
    torch.set_num_threads(1)  # as the server's scorer cache does: the ratio is HTTP's cost only
    loaded = load_checkpoint(ckpt)
    scorer = RewardScorer(loaded.model, load_language_encoder(loaded.encoder_spec))
    scorer.score(obs_b, act_b, TASK)
    t0 = time.perf_counter()
    for _ in range(repeats):
        scorer.score(obs_b, act_b, TASK)
    return http_rate, batch * repeats / (time.perf_counter() - t0)


def main() -> None:
    """Parse arguments, start both services, run the levels and the batch comparison."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clients", type=int, nargs="+", default=[1, 8, 32])
    parser.add_argument("--seconds", type=float, default=5.0, help="per endpoint and level")
    parser.add_argument("--steps", type=int, default=64)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--encoder", default="minilm")
    parser.add_argument("--database-url", default="")
    parser.add_argument("--workers", type=int, default=1, help="our server's processes")
    parser.add_argument("--rounds", type=int, default=5, help="alternating slices per level")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(
            database_url=args.database_url or f"sqlite:///{tmp}/bench.db", data_dir=Path(tmp)
        )
        project_id, key, ckpt = register_model(settings, args.encoder)
        obs, act = meta_world_trajectory(args.steps)
        port, thin_port = free_port(), free_port()
        server = start_server(settings, port, workers=args.workers)
        thin = start_server(
            settings, thin_port, factory="bench.scoring:thin_app",
            env={"BENCH_THIN_CHECKPOINT": str(ckpt)},
        )  # fmt: skip
        try:
            url = f"http://127.0.0.1:{port}/api/v1/projects/{project_id}/score"
            thin_url = f"http://127.0.0.1:{thin_port}/score"
            all_targets = targets((url, server.pid), (thin_url, thin.pid), key, obs, act)
            for target in all_targets:
                run_level(target, 2, 1.0)  # warm-up: loads the model and the encoder
            print(
                "same numbers as the thin endpoint:",
                same_numbers(all_targets[0], all_targets[-1]),
            )
            print(
                f"POST /score, one {args.steps}-step Meta-World trajectory, {args.seconds:.0f} s ",
                end="",
            )
            print(f"per endpoint and level, our server with {args.workers} process(es)")
            print_levels(all_targets, args.clients, args.seconds, args.rounds)
            http_rate, local_rate = batch_rates(url, key, ckpt, obs, act, args.batch, args.repeats)
        finally:
            for proc in (server, thin):
                proc.terminate()
                proc.wait(timeout=30)
    print(
        f"\nbatch of {args.batch} trajectories (.npz): HTTP {http_rate:.0f} traj/s, in process "
        f"{local_rate:.0f} traj/s, HTTP/in-process {http_rate / local_rate:.2f}"
    )


if __name__ == "__main__":
    main()
