"""``recouple simulate``: the whole loop over HTTP with simulated annotators as the users.

Against a running service and worker (``recouple serve`` and ``recouple worker``): roll out
Meta-World episodes, create a project, upload them, make pairs, let N simulated annotators
(the benchmark's :class:`~recouple_core.synthetic.annotator.SimulatedAnnotator`) label them
through the same queue and answer endpoints as people, request a training run, wait for the
worker, score held-out validation pairs through the scoring endpoint and print the accuracy.

For comparison it then trains the same method in process on the same labels (the project's
export, split and ordered as the worker's snapshot, same config and seed) and scores the same
validation pairs: the batch benchmark's number on the same data.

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
from typing import Any

import numpy as np

PLACEHOLDER = 32  # side of the placeholder frames, pixels
POLICY_MIX = (("expert", 0.1), ("expert", 0.3), ("expert", 0.5), ("random", 0.0))


def register(subparsers: Any) -> None:
    """Add ``simulate`` to the ``recouple`` parser."""
    p = subparsers.add_parser("simulate", help="simulated annotators drive the service over HTTP")
    p.add_argument("--url", default="http://127.0.0.1:8000", help="the service's address")
    p.add_argument("--admin-token", default=os.environ.get("RECOUPLE_ADMIN_TOKEN"))
    p.add_argument("--task", default="push", help="Meta-World task (push, push-wall, ...)")
    p.add_argument("--episodes", type=int, default=16, help="training episodes to upload")
    p.add_argument("--val-episodes", type=int, default=8, help="episodes of validation pairs")
    p.add_argument("--max-steps", type=int, default=150, help="steps per episode")
    p.add_argument("--segment", type=int, default=32, help="segment length")
    p.add_argument("--pairs", type=int, default=200, help="pairs to label")
    p.add_argument("--val-pairs", type=int, default=100)
    p.add_argument("--annotators", type=int, default=4, help="simulated annotators (threads)")
    p.add_argument("--method", default=None, help="default: the server's choice from the labels")
    p.add_argument("--max-updates", type=int, default=500)
    p.add_argument("--hidden", default="256,256")
    p.add_argument("--encoder", default="minilm")
    p.add_argument("--seed", type=int, default=0)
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


def collect(task: str, n: int, seed: int, max_steps: int) -> list[Any]:
    """``n`` episodes of a mix of noisy experts and random arms, seeded."""
    from recouple_core.benchmarks.metaworld import EnvPool

    pool = EnvPool()
    try:
        return [
            pool.collect(
                task,
                policy=policy,
                noise=noise,
                seed=seed + i,
                record_states=False,
                max_steps=max_steps,
            )
            for i, (policy, noise) in ((i, POLICY_MIX[i % len(POLICY_MIX)]) for i in range(n))
        ]
    finally:
        pool.close()


def create_project(api: Api, task: str, segment: int, seed: int) -> str:
    """A new Meta-World state project; returns its id."""
    from recouple_core.benchmarks.metaworld import task_spec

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


def _side(side: dict[str, Any], by_id: dict[str, Any], fps: float) -> Any:
    from recouple_core.synthetic.annotator import SegmentTruth

    traj_id = side["video_url"].split("/trajectories/")[1].split("/")[0]
    ep, start = by_id[traj_id], round(side["start_time"] * fps)
    span = slice(start, start + side["steps"])
    return SegmentTruth(ep.rewards[span], {c: v[span] for c, v in ep.features.items()})


def annotate(api: Api, pid: str, token: str, by_id: dict[str, Any], task: str, seed: int) -> int:
    """One simulated annotator answers queries until none is left; returns its answer count."""
    from recouple_core.benchmarks.metaworld import default_annotator, task_spec

    annotator, rng, answered = default_annotator(task_spec(task)), np.random.default_rng(seed), 0
    choices = {"a": "left", "b": "right", "equal": "equal", "skip": "skip"}
    while query := api.call("POST", f"/projects/{pid}/queries/next", token, json={})["query"]:
        fps = float(query["fps"])
        judged = annotator.judge(
            _side(query["left"], by_id, fps), _side(query["right"], by_id, fps), rng
        )
        body = {"choice": choices[judged.choice], "rationale": judged.rationale}
        api.call("POST", f"/queries/{query['query_id']}/annotation", token, json=body)
        answered += 1
    return answered


def label(api: Api, pid: str, by_id: dict[str, Any], args: argparse.Namespace) -> int:
    """Pairs made, then labelled by ``args.annotators`` concurrent simulated annotators."""
    api.call("POST", f"/projects/{pid}/queries", json={"n_pairs": args.pairs, "seed": args.seed})
    tokens = [
        api.call("POST", f"/projects/{pid}/annotators", json={"name": f"sim-{i}"})["token"]
        for i in range(args.annotators)
    ]
    with ThreadPoolExecutor(len(tokens)) as pool:
        counts = pool.map(
            lambda it: annotate(api, pid, it[1], by_id, args.task, args.seed * 1000 + it[0]),
            enumerate(tokens),
        )
        return sum(counts)


def train(api: Api, pid: str, args: argparse.Namespace) -> dict[str, Any]:
    """Request a run and wait for the worker to finish it."""
    config: dict[str, Any] = {"max_updates": args.max_updates, "seed": args.seed}
    config["hidden"] = [int(h) for h in args.hidden.split(",")]
    body = {"method": args.method, "config": config, "encoder": args.encoder}
    run = api.call("POST", f"/projects/{pid}/training-runs", json=body)
    deadline = time.monotonic() + args.timeout
    while run["status"] not in ("succeeded", "failed"):
        if time.monotonic() > deadline:
            raise RuntimeError(f"run {run['id']} still {run['status']} after {args.timeout} s")
        time.sleep(2)
        run = api.call("GET", f"/training-runs/{run['id']}")
    if run["status"] == "failed":
        raise RuntimeError(f"run {run['id']} failed: {run['error']}")
    return dict(run)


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


def batch_reference(api: Api, pid: str, run: dict[str, Any], val: Any, encoder: Any) -> float:
    """The in-process benchmark on the same labels, split, order, config and seed."""
    from recouple_core.config import TrainConfig
    from recouple_core.dataset import load_preferences
    from recouple_core.inference import RewardScorer
    from recouple_core.training.fit import fit

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "labels.npz"
        path.write_bytes(api.call("GET", f"/projects/{pid}/export?format=npz"))
        data = load_preferences(path)
    ids = [uuid.UUID(i) for i in data.meta["annotation_ids"]]
    held = set(run["label_snapshot"]["holdout_ids"])
    order = sorted(range(len(ids)), key=lambda k: ids[k])  # the snapshot's order
    train_idx = [k for k in order if str(ids[k]) not in held]
    hold_idx = [k for k in order if str(ids[k]) in held]
    models = api.call("GET", f"/projects/{pid}/models")["items"]
    config = TrainConfig.from_dict(next(m for m in models if m["run_id"] == run["id"])["config"])
    splits = {"holdout": data.subset(hold_idx)} if hold_idx else {}
    result = fit(data.subset(train_idx), splits, config, encoder, progress=False)
    (trained,) = result.models.values()
    scorer = RewardScorer(trained.model, encoder)
    text = data.task_texts[0]
    ret_a = scorer.score(val.obs_a, val.act_a, text).returns
    return pair_accuracy(ret_a, scorer.score(val.obs_b, val.act_b, text).returns, val.label)


@dataclass(frozen=True)
class Simulation:
    """What one simulated loop measured."""

    project_id: str
    answers: int
    run: dict[str, Any]
    http_accuracy: float
    batch_accuracy: float


def simulate(api: Api, args: argparse.Namespace) -> Simulation:
    """The loop of the module docstring against the service behind ``api``."""
    from recouple_core.benchmarks.metaworld import default_annotator, task_spec
    from recouple_core.benchmarks.metaworld.pairs import label_pairs
    from recouple_core.encoders.language import load_language_encoder

    episodes = collect(args.task, args.episodes, args.seed, args.max_steps)
    val_eps = collect(args.task, args.val_episodes, args.seed + 10_000, args.max_steps)
    rng = np.random.default_rng(args.seed + 1)
    annotator = default_annotator(task_spec(args.task))
    val = label_pairs(val_eps, args.val_pairs, annotator, rng, args.segment)
    pid = create_project(api, args.task, args.segment, args.seed)
    answered = label(api, pid, upload(api, pid, episodes), args)
    print(f"project {pid}: {answered} answers from {args.annotators} simulated annotators")
    run = train(api, pid, args)
    key = api.call("POST", f"/projects/{pid}/scoring-keys", json={"name": "simulate"})["key"]
    http_acc = pair_accuracy(
        score_http(api, pid, key, val.obs_a, val.act_a),
        score_http(api, pid, key, val.obs_b, val.act_b),
        val.label,
    )
    batch_acc = batch_reference(api, pid, run, val, load_language_encoder(args.encoder))
    return Simulation(pid, answered, run, http_acc, batch_acc)


def run_simulate(args: argparse.Namespace) -> int:
    """``recouple simulate``."""
    if not args.admin_token:
        print("recouple: error: --admin-token or RECOUPLE_ADMIN_TOKEN is required", file=sys.stderr)
        return 2
    started = time.monotonic()
    result = simulate(Api(args.url, args.admin_token), args)
    run, snapshot = result.run, result.run["label_snapshot"]
    print(f"run {run['id']}: {snapshot['n_train']} trained on, {snapshot['n_holdout']} held out")
    print(
        f"validation accuracy through the API: {result.http_accuracy:.3f} ({args.val_pairs} pairs)"
    )
    print(f"batch benchmark, same labels and seed: {result.batch_accuracy:.3f}")
    print(f"wall time {time.monotonic() - started:.0f} s")
    return 0
