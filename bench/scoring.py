"""Throughput of the scoring endpoint on loopback, and its HTTP overhead against in-process.

Starts the service in its own process (uvicorn on 127.0.0.1, SQLite in a temporary folder
unless --database-url is given) with one registered, active model of the production shape
(state MLP 512-512, MiniLM task embedding of width 384; weights as initialised: scoring costs
the same for any weights), then:

1. N client threads (1, 8, 32) each POST one 64-step Meta-World push trajectory (JSON) in a
   loop for ``--seconds``: requests per second and p50/p99 latency;
2. batch scoring of ``--batch`` such trajectories as one .npz request, against the same call
   to ``RewardScorer.score`` in this process: trajectories per second, and their ratio.

    .venv/bin/python bench/scoring.py [--clients 1 8 32] [--seconds 5] [--batch 256]
"""

from __future__ import annotations

import argparse
import io
import tempfile
import threading
import time
import uuid
from pathlib import Path

import httpx
import numpy as np
import torch
from sqlalchemy.orm import Session

from bench.api_latency import free_port, start_server
from recouple_core.checkpoint import save_checkpoint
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


def client_loop(
    url: str, key: str, body: dict[str, object], until: float, out: list[float], errors: list[int]
) -> None:
    """POST ``body`` until ``until``, recording each latency in seconds."""
    with httpx.Client(headers={"Authorization": f"Bearer {key}"}, timeout=60) as http:
        while time.perf_counter() < until:
            t0 = time.perf_counter()
            resp = http.post(url, json=body)
            out.append(time.perf_counter() - t0)
            if resp.status_code != 200:
                errors.append(resp.status_code)


def run_level(url: str, key: str, body: dict[str, object], clients: int, seconds: float) -> str:
    """One concurrency level: a table row of req/s, p50 and p99."""
    latencies: list[list[float]] = [[] for _ in range(clients)]
    errors: list[int] = []
    until = time.perf_counter() + seconds
    threads = [
        threading.Thread(target=client_loop, args=(url, key, body, until, latencies[i], errors))
        for i in range(clients)
    ]
    start = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - start
    times = np.array([x for xs in latencies for x in xs]) * 1000
    p50, p99 = np.percentile(times, [50, 99])
    rate = len(times) / wall
    return f"| {clients} | {len(times)} | {rate:.1f} | {p50:.1f} | {p99:.1f} | {len(errors)} |"


def batch_rates(
    url: str, key: str, ckpt: Path, obs: np.ndarray, act: np.ndarray, batch: int, repeats: int
) -> tuple[float, float]:
    """Trajectories per second of one ``batch``-sized request, over HTTP and in process."""
    from recouple_core.checkpoint import load_checkpoint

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
    """Parse arguments, start the service, run the levels and the batch comparison."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clients", type=int, nargs="+", default=[1, 8, 32])
    parser.add_argument("--seconds", type=float, default=5.0, help="per concurrency level")
    parser.add_argument("--steps", type=int, default=64)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--encoder", default="minilm")
    parser.add_argument("--database-url", default="")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(
            database_url=args.database_url or f"sqlite:///{tmp}/bench.db", data_dir=Path(tmp)
        )
        project_id, key, ckpt = register_model(settings, args.encoder)
        obs, act = meta_world_trajectory(args.steps)
        port = free_port()
        server = start_server(settings, port)
        try:
            url = f"http://127.0.0.1:{port}/api/v1/projects/{project_id}/score"
            body: dict[str, object] = {"obs": obs.tolist(), "actions": act.tolist()}
            run_level(url, key, body, 1, 1.0)  # warm-up: loads the model and the encoder
            print(f"POST /score, one {args.steps}-step Meta-World trajectory (JSON), ", end="")
            print(f"{args.seconds:.0f} s per level")
            print("| clients | requests | req/s | p50 ms | p99 ms | errors |")
            print("|---|---|---|---|---|---|")
            for clients in args.clients:
                print(run_level(url, key, body, clients, args.seconds), flush=True)
            http_rate, local_rate = batch_rates(url, key, ckpt, obs, act, args.batch, args.repeats)
        finally:
            server.terminate()
            server.wait(timeout=30)
    print(
        f"\nbatch of {args.batch} trajectories (.npz): HTTP {http_rate:.0f} traj/s, in process "
        f"{local_rate:.0f} traj/s, HTTP/in-process {http_rate / local_rate:.2f}"
    )


if __name__ == "__main__":
    main()
