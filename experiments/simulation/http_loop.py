"""``recouple simulate``: the whole loop over HTTP with simulated annotators as the users.

Against a running service and worker (``recouple serve --worker``, or ``recouple serve`` and
``recouple worker``): take the Meta-World batch benchmark's trajectories of one task (the suite
builder's seeded cache), create a project, upload them, make pairs, let N simulated annotators
(the benchmark's :class:`~recouple_core.synthetic.annotator.SimulatedAnnotator`) label them
through the same queue and answer endpoints as people, request a training run, wait for the
worker, score the benchmark's validation pairs of the task through the scoring endpoint and
print the accuracy: once per loop seed.

Beside it, the batch benchmark on the same trajectories, validation pairs, method, config and
seeds (:mod:`experiments.simulation.batch_reference`), its spread over seeds, and whether the
two agree within that noise.

Simulated annotators do not watch videos: they read the served segments' trajectory and step
range and judge from the ground truth. Uploads carry small placeholder frames so that pairs
become servable without re-rendering the simulator.
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import tempfile
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from experiments.simulation.plan import SIZES, Size, make_plan

if TYPE_CHECKING:
    from experiments.simulation.batch_reference import Agreement, BenchmarkData

PLACEHOLDER = 32  # side of the placeholder frames, pixels


def add_parser(subparsers: Any) -> None:
    """Add ``simulate`` to the ``recouple`` parser (:mod:`experiments.cli` calls it)."""
    p = subparsers.add_parser("simulate", help="simulated annotators drive the service over HTTP")
    p.add_argument("--url", default="http://127.0.0.1:8000", help="the service's address")
    p.add_argument("--admin-token", default=os.environ.get("RECOUPLE_ADMIN_TOKEN"))
    p.add_argument("--task", default="push", help="Meta-World task (push, push-wall, ...)")
    p.add_argument("--size", choices=list(SIZES), default="small", help="Size presets")
    p.add_argument("--loops", type=int, help="HTTP loops (default: the size's)")
    p.add_argument("--batch-seeds", type=int, help="batch benchmark runs (default: the size's)")
    p.add_argument("--pairs", type=int, help="pairs to label (default: the size's)")
    p.add_argument("--val-pairs", type=int, help="validation pairs (default: the size's)")
    p.add_argument("--max-updates", type=int, help="training updates (default: the size's)")
    p.add_argument("--hidden", help="hidden sizes, e.g. 256,256 (default: the size's)")
    p.add_argument("--annotators", type=int, default=4, help="simulated annotators (threads)")
    p.add_argument("--method", default=None, help="default: the server's choice from the labels")
    p.add_argument("--encoder", default="minilm")
    p.add_argument("--seed", type=int, default=0, help="data seed and first loop / batch seed")
    p.add_argument(
        "--cache-dir",
        type=Path,
        default=Path(tempfile.gettempdir()) / "recouple-simulate",
        help="the suite's trajectory cache",
    )
    p.add_argument("--workers", type=int, default=2, help="trajectory collection processes")
    p.add_argument("--timeout", type=float, default=1800, help="seconds to wait for training")
    p.set_defaults(handler=run_simulate)


class Api:
    """A small JSON client of the service that fails loudly with the server's error body."""

    def __init__(self, url: str, token: str, client: Any = None) -> None:
        import httpx

        base = url.rstrip("/") + "/api/v1"
        self.client = client or httpx.Client(base_url=base, timeout=120)
        self.token = token

    def call(self, method: str, path: str, token: str | None = None, **kwargs: Any) -> Any:
        """Send a request; returns the decoded JSON (or bytes for non-JSON bodies)."""
        headers = {"Authorization": f"Bearer {token or self.token}", **kwargs.pop("headers", {})}
        resp = self.client.request(method, path, headers=headers, **kwargs)
        if resp.status_code >= 400:
            raise RuntimeError(f"{method} {path}: {resp.status_code} {resp.text[:500]}")
        if resp.headers.get("content-type", "").startswith("application/json"):
            return resp.json()
        return resp.content


def create_project(api: Api, task: str, segment: int, seed: int) -> str:
    """A new Meta-World state project; returns its id."""
    from recouple_core.simulators.metaworld import task_spec

    body = {
        "name": f"simulate-{task}-{seed}-{uuid.uuid4().hex[:6]}",
        "task_text": task_spec(task).text,
        "observation_shape": [39],
        "action_dim": 4,
        "segment_length": segment,
    }
    project = api.call("POST", "/projects", json=body)
    return str(project["id"])


def upload(api: Api, pid: str, episodes: list[Any]) -> dict[str, Any]:
    """Upload the episodes; returns trajectory id → episode."""
    by_id: dict[str, Any] = {}
    for ep in episodes:
        frames = np.full((len(ep), PLACEHOLDER, PLACEHOLDER, 3), 128, np.uint8)
        traj = {
            "obs": ep.obs.tolist(),
            "actions": ep.actions.tolist(),
            "frames": frames.tolist(),
            "source": f"metaworld:{ep.task}:{ep.policy}:{ep.noise}",
            "meta": {"seed": ep.seed},
        }
        result = api.call("POST", f"/projects/{pid}/trajectories", json={"trajectories": [traj]})
        ids = [t["id"] for t in result["created"]] or list(result["duplicates"])
        by_id[str(ids[0])] = ep
    return by_id


def wait_rendered(api: Api, pid: str, timeout: float) -> None:
    """Wait for the worker to render the uploads' (placeholder) videos: queries are served
    only once both of their videos exist."""
    deadline = time.monotonic() + timeout
    while True:
        items = api.call("GET", f"/projects/{pid}/trajectories")["items"]
        status = {t["render_status"] for t in items}
        if "failed" in status:
            raise RuntimeError(f"project {pid}: a render failed: {items}")
        if status <= {"ready"}:
            return
        if time.monotonic() > deadline:
            raise RuntimeError(f"project {pid}: videos still rendering after {timeout} s")
        time.sleep(0.5)


def annotate(api: Api, pid: str, token: str, by_id: dict[str, Any], task: str, seed: int) -> int:
    """One simulated annotator answers queries until none is left; returns its answer count.

    Each answer is a function of the pair's content and the loop's ``seed``
    (:class:`~experiments.simulation.judging.PairJudge`), not of the order the queries are
    served in, nor of which of the concurrent annotators is served them.
    """
    from experiments.simulation.judging import PairJudge
    from recouple_core.simulators.metaworld import default_annotator, task_spec

    judge, answered = PairJudge(default_annotator(task_spec(task)), by_id, seed), 0
    choices = {"a": "left", "b": "right", "equal": "equal", "skip": "skip"}
    while query := api.call("POST", f"/projects/{pid}/queries/next", token, json={})["query"]:
        judged = judge(query)
        body = {"choice": choices[judged.choice], "rationale": judged.rationale}
        api.call("POST", f"/queries/{query['query_id']}/annotation", token, json=body)
        answered += 1
    return answered


def label(
    api: Api, pid: str, by_id: dict[str, Any], args: argparse.Namespace, pairs: int, seed: int
) -> int:
    """Pairs made, then labelled by ``args.annotators`` concurrent simulated annotators.

    Gold and repeat checks are off: every answer is a label, as in the batch benchmark.
    """
    checks_off = {"gold_rate": 0, "repeat_rate": 0}
    api.call("PUT", f"/projects/{pid}/quality-settings", json=checks_off)
    api.call("POST", f"/projects/{pid}/queries", json={"n_pairs": pairs, "seed": seed})
    tokens = [
        api.call("POST", f"/projects/{pid}/annotators", json={"name": f"sim-{i}"})["token"]
        for i in range(args.annotators)
    ]
    with ThreadPoolExecutor(len(tokens)) as pool:
        counts = pool.map(lambda token: annotate(api, pid, token, by_id, args.task, seed), tokens)
        return sum(counts)


def train(api: Api, pid: str, body: dict[str, Any], timeout: float) -> dict[str, Any]:
    """Request a run and wait for the worker to finish it."""
    run = api.call("POST", f"/projects/{pid}/training-runs", json=body)
    deadline = time.monotonic() + timeout
    while run["status"] not in ("succeeded", "failed"):
        if time.monotonic() > deadline:
            raise RuntimeError(f"run {run['id']} still {run['status']} after {timeout} s")
        time.sleep(2)
        run = api.call("GET", f"/training-runs/{run['id']}")
    if run["status"] == "failed":
        raise RuntimeError(f"run {run['id']} failed: {run['error']}")
    return dict(run)


def run_request(args: argparse.Namespace, size: Size, seed: int) -> dict[str, Any]:
    """The batch benchmark's training setting: final weights at the budget, no held-out share."""
    config: dict[str, Any] = {
        "max_updates": size.max_updates,
        "eval_every": size.max_updates,
        "select": "final",
        "seed": seed,
        "hidden": list(size.hidden),
    }
    return {
        "method": args.method,
        "config": config,
        "encoder": args.encoder,
        "holdout_fraction": 0.0,
    }


def pair_accuracy(returns_a: np.ndarray, returns_b: np.ndarray, label: np.ndarray) -> float:
    """Share of non-tie pairs whose preferred segment has the higher return (ties wrong)."""
    counted = label != 0.5
    correct = np.where(label == 1.0, returns_a > returns_b, returns_b > returns_a)
    return float((correct & counted).sum() / max(1, counted.sum()))


def score_http(api: Api, pid: str, key: str, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
    """Returns of a batch through the scoring endpoint (.npz body)."""
    buf = io.BytesIO()
    np.savez(buf, obs=obs.astype(np.float32), act=act.astype(np.float32))
    headers = {"content-type": "application/x-npz"}
    body = api.call("POST", f"/projects/{pid}/score", key, content=buf.getvalue(), headers=headers)
    return np.array([item["total"] for item in body["items"]])


@dataclass(frozen=True)
class Loop:
    """One HTTP loop: its seed, project, answer count, training run and validation accuracy."""

    seed: int
    project_id: str
    answers: int
    run: dict[str, Any]
    accuracy: float


def http_loop(
    api: Api, args: argparse.Namespace, data: BenchmarkData, size: Size, seed: int
) -> tuple[Loop, dict[str, Any]]:
    """Upload, label, train and score once; returns the loop and its model's stored config."""
    from recouple_core.simulators.metaworld.pairs import SEGMENT_LENGTH

    pid = create_project(api, args.task, SEGMENT_LENGTH, seed)
    by_id = upload(api, pid, data.episodes)
    wait_rendered(api, pid, args.timeout)
    answered = label(api, pid, by_id, args, size.pairs, seed)
    print(f"seed {seed}: project {pid}, {answered} answers from {args.annotators} annotators")
    run = train(api, pid, run_request(args, size, seed), args.timeout)
    key = api.call("POST", f"/projects/{pid}/scoring-keys", json={"name": "simulate"})["key"]
    val = data.val
    accuracy = pair_accuracy(
        score_http(api, pid, key, np.asarray(val.obs_a), val.act_a),
        score_http(api, pid, key, np.asarray(val.obs_b), val.act_b),
        val.label,
    )
    models = api.call("GET", f"/projects/{pid}/models")["items"]
    config = next(m for m in models if m["run_id"] == run["id"])["config"]
    return Loop(seed, pid, answered, run, accuracy), dict(config)


@dataclass(frozen=True)
class Simulation:
    """What one simulation measured: the loops, the batch runs by seed, their agreement."""

    loops: tuple[Loop, ...]
    batch: dict[int, float]
    agreement: Agreement
    method: str
    cache_path: Path
    counted_val_pairs: int


def simulate(api: Api, args: argparse.Namespace) -> Simulation:
    """The loops of the module docstring against the service behind ``api``, then the batch."""
    from experiments.simulation.batch_reference import batch_accuracy, benchmark_data, compare
    from recouple_core.config import TrainConfig
    from recouple_core.encoders.language import load_language_encoder
    from recouple_core.simulators.metaworld import TrajectoryCounts

    plan = make_plan(args)
    size = plan.size
    data = benchmark_data(
        args.task,
        args.cache_dir,
        seed=args.seed,
        train_counts=TrajectoryCounts(*size.train),
        val_counts=TrajectoryCounts(*size.val),
        pairs=size.pairs,
        val_pairs=size.val_pairs,
        workers=args.workers,
    )
    results = [http_loop(api, args, data, size, seed) for seed in plan.seeds]
    loops = tuple(loop for loop, _ in results)
    # The batch runs train what the worker trained: its method and config, seed by seed.
    config = TrainConfig.from_dict(results[0][1])
    encoder = load_language_encoder(args.encoder)
    batch = {s: batch_accuracy(data, size.pairs, config, encoder, s) for s in plan.batch_seeds}
    agreement = compare(
        [loop.accuracy for loop in loops], list(batch.values()), data.counted_val_pairs
    )
    return Simulation(
        loops, batch, agreement, config.method, data.cache_path, data.counted_val_pairs
    )


def report(result: Simulation, args: argparse.Namespace) -> list[str]:
    """The printed summary: accuracies by seed, the batch spread, the verdict."""
    a = result.agreement
    http = {loop.seed: loop.accuracy for loop in result.loops}
    lines = [
        f"task {args.task}, size {args.size}, method {result.method}, encoder {args.encoder}",
        f"validation: {result.counted_val_pairs} counted pairs of the benchmark's {args.task} "
        f"validation set (trajectories: {result.cache_path})",
        "seed  HTTP loop  batch benchmark",
    ]
    for seed in sorted(set(http) | set(result.batch)):
        loop = f"{http[seed]:.3f}" if seed in http else "-"
        batch = f"{result.batch[seed]:.3f}" if seed in result.batch else "-"
        lines.append(f"{seed:>4}  {loop:>9}  {batch}")
    lines += [
        f"batch over {len(a.batch)} seeds: {a.batch_mean:.3f} ± {a.batch_std:.3f} (std); "
        f"HTTP over {len(a.http)}: {a.http_mean:.3f}",
        f"difference {a.difference:+.3f}, tolerance ±{a.tolerance:.3f} (99% prediction "
        f"interval): {'AGREE' if a.agree else 'DISAGREE'}",
    ]
    return lines


def run_simulate(args: argparse.Namespace) -> int:
    """``recouple simulate``: 0 when the loop agrees with the batch benchmark, 1 when not."""
    if not args.admin_token:
        print("recouple: error: --admin-token or RECOUPLE_ADMIN_TOKEN is required", file=sys.stderr)
        return 2
    try:
        make_plan(args)
    except ValueError as exc:
        print(f"recouple: error: {exc}", file=sys.stderr)
        return 2
    started = time.monotonic()
    result = simulate(Api(args.url, args.admin_token), args)
    for line in report(result, args):
        print(line)
    print(f"wall time {time.monotonic() - started:.0f} s")
    return 0 if result.agreement.agree else 1
