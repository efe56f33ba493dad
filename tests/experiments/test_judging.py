"""Simulated answers are a function of the pair and the run's seed
(experiments/simulation/judging.py), in the label-efficiency rounds and in ``recouple simulate``."""

from __future__ import annotations

import argparse
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from fastapi.testclient import TestClient

from experiments.simulation.http_loop import Api, create_project, label, upload
from experiments.simulation.judging import PairJudge
from recouple_core.simulators.metaworld import task_spec
from recouple_core.synthetic.annotator import FeatureRationale, SimulatedAnnotator
from tests.experiments.test_simulation import inline_app

FPS, STEPS = 10.0, 8


@dataclass(frozen=True)
class Episode:
    """A stand-in for a Meta-World episode: what upload, the judge and the annotator read."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    features: dict[str, np.ndarray]
    seed: int
    task: str = "push"
    policy: str = "oracle"
    noise: float = 0.0

    def __len__(self) -> int:
        return len(self.rewards)


def episodes(n: int, length: int = 24) -> list[Episode]:
    rng = np.random.default_rng(7)
    codes = list(task_spec("push").rationale_texts)
    return [
        Episode(
            obs=rng.normal(size=(length, 39)).astype(np.float32),
            actions=rng.uniform(-1, 1, size=(length, 4)).astype(np.float32),
            rewards=rng.uniform(0, 1, size=length),
            features={c: rng.uniform(0, 1, size=length) for c in codes},
            seed=i,
        )
        for i in range(n)
    ]


def served(traj_id: str, start: int) -> dict[str, Any]:
    return {
        "video_url": f"/api/v1/trajectories/{traj_id}/video",
        "start_time": start / FPS,
        "steps": STEPS,
    }


def test_an_answer_depends_on_the_pair_not_on_the_order_or_the_sides() -> None:
    eps = episodes(6)
    by_id = {f"t{i}": ep for i, ep in enumerate(eps)}
    noisy = SimulatedAnnotator(
        mistake_rate=0.3, rationale=FeatureRationale(task_spec("push").rationale_texts)
    )
    queries = [
        {"fps": FPS, "left": served(f"t{i}", s), "right": served(f"t{j}", 16 - s)}
        for i in range(6)
        for j in range(i + 1, 6)
        for s in (0, 8)
    ]
    forward = [PairJudge(noisy, by_id, seed=3)(q) for q in queries]
    judge = PairJudge(noisy, by_id, seed=3)
    backward = [judge(q) for q in reversed(queries)][::-1]
    assert forward == backward
    mirrored = [judge({**q, "left": q["right"], "right": q["left"]}) for q in queries]
    flip = {"a": "b", "b": "a", "equal": "equal", "skip": "skip"}
    assert [(flip[m.choice], m.rationale) for m in mirrored] == [
        (f.choice, f.rationale) for f in forward
    ]
    # Not vacuous: the draws matter (mistakes, drawn reasons), so another seed answers otherwise
    # and only a seed taken from the pair can give the equalities above.
    other = [PairJudge(noisy, by_id, seed=4)(q) for q in queries]
    assert other != forward


class Recording(Api):
    """The client of the simulated annotators, recording each served query and its answer."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.lock, self.last, self.answers = threading.Lock(), {}, []

    def call(self, method: str, path: str, token: str | None = None, **kwargs: Any) -> Any:
        reply = super().call(method, path, token, **kwargs)
        with self.lock:
            if path.endswith("/queries/next") and reply["query"]:
                self.last[token] = reply["query"]
            elif path.endswith("/annotation"):
                self.answers.append((self.last[token], kwargs["json"]))
        return reply


def answers_by_content(api: Recording, by_id: dict[str, Episode]) -> set[tuple[str, ...]]:
    judge, out = PairJudge(SimulatedAnnotator(), by_id, seed=0), set()
    flip = {"left": "right", "right": "left"}
    for query, body in api.answers:
        fps = float(query["fps"])
        left, right = (judge.side(query[s], fps)[0] for s in ("left", "right"))
        choice = body["choice"]
        if right < left:  # the pair in content order, the choice turned with it
            left, right, choice = right, left, flip.get(choice, choice)
        out.add((left, right, choice, body["rationale"] or ""))
    return out


def test_simulate_answers_the_same_pairs_the_same_with_one_or_three_annotators(
    clean_db: str, tmp_path: Path
) -> None:
    app, token = inline_app(clean_db, tmp_path / "data")
    eps = episodes(8)
    results = []
    with TestClient(app, base_url="http://testserver/api/v1") as client:
        for annotators in (1, 3):
            api = Recording("http://testserver", token, client=client)
            pid = create_project(api, "push", STEPS, seed=0)
            by_id = upload(api, pid, eps)
            args = argparse.Namespace(annotators=annotators, task="push")
            assert label(api, pid, by_id, args, pairs=30, seed=5) == 30
            results.append(answers_by_content(api, by_id))
    assert len(results[0]) == 30
    assert results[0] == results[1]
    # The push annotator's reason is drawn (softmax over the features), so the equality needs
    # the pair-seeded draws: the 30 answers carry more than one reason.
    assert len({r[3] for r in results[0]}) > 1
