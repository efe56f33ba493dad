"""One project's rounds through the service: label, train, measure, choose the next pairs.

For a (task, sampler, seed): create a project, upload the task's training trajectories (with
placeholder frames; simulated annotators judge from the ground truth of the served segments),
turn gold pairs and repeats off (every answer is a label), then for each label budget
b_1 < b_2 < ...:

1. make ``b_i - b_{i-1}`` pairs with ``POST /projects/{id}/queries``: the first round with
   ``uniform`` for every sampler (there is no model yet), later rounds with the sampler, which
   the service scores with the active version's bootstrap ensemble on a uniform pool 10 times
   the round (``server/annotation/samplers.py``);
2. the simulated annotator answers them through ``/queries/next`` and ``/annotation``; each
   answer's random draws (B-Pref's mistake, the reason) are seeded by the pair's content and
   the run's seed (:func:`~experiments.simulation.judging.judge_pair`), never by the order
   the service serves the queries in, so every sampler's project gets the same answer to the
   same pair (round 1 is the same for all of them);
3. train a run with ``ensemble_size`` K on all the labels (final weights at the profile's
   budget, nothing held out), promote its version (the first is promoted by the worker);
4. score the task's validation pairs through ``/score`` with the new model: the accuracy at
   ``b_i`` labels.

``uniform`` trains no members (it never reads them): its main model, the one measured, is
trained exactly as the other samplers' are.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from experiments.active.suites import TaskData, Trajectory
from experiments.simulation.http_loop import PLACEHOLDER, Api, pair_accuracy, score_http, train
from experiments.simulation.judging import PairJudge

CHOICES = {"a": "left", "b": "right", "equal": "equal", "skip": "skip"}


@dataclass(frozen=True)
class Training:
    """How each round trains (a ``TrainConfig`` subset and the run request's fields)."""

    max_updates: int
    hidden: tuple[int, ...]
    batch_size: int
    ensemble_size: int
    encoder: str = "minilm"
    method: str | None = None  # the server's default: recouple-ec when labels carry reasons

    def request(self, seed: int, members: bool) -> dict[str, Any]:
        """The training-run request of a round."""
        config = {
            "max_updates": self.max_updates,
            "eval_every": self.max_updates,
            "select": "final",
            "seed": seed,
            "hidden": list(self.hidden),
            "batch_size": self.batch_size,
        }
        return {
            "method": self.method,
            "config": config,
            "encoder": self.encoder,
            "holdout_fraction": 0.0,
            "ensemble_size": self.ensemble_size if members else 1,
        }


@dataclass(frozen=True)
class Point:
    """One measurement: labels collected so far and the model's validation accuracy."""

    suite: str
    task: str
    sampler: str
    seed: int
    labels: int
    accuracy: float
    round_seconds: float
    served_sampler: str
    mean_acquisition: float | None
    propose_seconds: float = 0.0
    label_seconds: float = 0.0
    train_seconds: float = 0.0
    equal_share: float | None = None
    return_gap: float | None = None
    wrong_share: float | None = None


@dataclass(frozen=True)
class Answered:
    """What the simulated annotator was served and said in one round (the served pairs'
    composition: what an acquisition function changes, beside the accuracy).

    Attributes:
        labels: Answers that are labels (left, right, equal; not skips).
        equal_share: The share of those labels that are "equal".
        return_gap: The mean |difference| of the two segments' ground-truth returns over the
            served pairs: how far apart the pairs were.
        wrong_share: The share of left/right labels against the ground-truth returns (B-Pref's
            mistakes, and the reasons' errors where the annotator judges by a feature).
    """

    labels: int
    equal_share: float | None
    return_gap: float | None
    wrong_share: float | None


def upload(api: Api, pid: str, trajectories: Sequence[Trajectory]) -> dict[str, Trajectory]:
    """Upload the trajectories (placeholder frames); returns trajectory id -> trajectory."""
    by_id: dict[str, Trajectory] = {}
    for traj in trajectories:
        frames = np.full((len(traj.rewards), PLACEHOLDER, PLACEHOLDER, 3), 128, np.uint8)
        body = {
            "obs": traj.obs.tolist(),
            "actions": traj.actions.tolist(),
            "frames": frames.tolist(),
            "source": traj.source,
        }
        result = api.call("POST", f"/projects/{pid}/trajectories", json={"trajectories": [body]})
        ids = [t["id"] for t in result["created"]] or list(result["duplicates"])
        by_id[str(ids[0])] = traj
    return by_id


def create_project(api: Api, data: TaskData, sampler: str, seed: int) -> str:
    """A state project for the task; returns its id."""
    body = {
        "name": f"label-efficiency-{data.suite}-{data.task}-{sampler}-{seed}-"
        + uuid.uuid4().hex[:6],
        "task_text": data.task_text,
        "observation_shape": [data.obs_dim],
        "action_dim": data.action_dim,
        "segment_length": data.segment_length,
    }
    return str(api.call("POST", "/projects", json=body)["id"])


def next_query(
    api: Api, pid: str, token: str, timeout: float = 1800.0, poll: float = 0.5
) -> dict[str, Any] | None:
    """The annotator's next query; None only when none is open. Queries whose videos are still
    being rendered are waited for (a loaded machine renders the uploads' placeholder videos
    late, and a round must not end short of its budget because of it).

    Raises:
        RuntimeError: If open queries stay unserved for ``timeout`` seconds.
    """
    deadline = time.monotonic() + timeout
    while True:
        reply = api.call("POST", f"/projects/{pid}/queries/next", token, json={})
        if reply["query"] is not None or not reply["progress"]["open"]:
            return cast(dict[str, Any] | None, reply["query"])
        if time.monotonic() > deadline:
            raise RuntimeError(f"project {pid}: {reply.get('reason')} after {timeout:.0f} s")
        time.sleep(poll)


def answer_all(
    api: Api, pid: str, token: str, by_id: dict[str, Trajectory], data: TaskData, seed: int
) -> Answered:
    """The simulated annotator answers every query it is served (each answer seeded by its
    pair's content and ``seed``: :func:`~experiments.simulation.judging.judge_pair`); returns
    the labels given and the served pairs' composition (:class:`Answered`)."""
    judge = PairJudge(data.annotator(), by_id, seed)
    choices: list[str] = []
    gaps: list[float] = []
    wrong: list[bool] = []
    # A skip is an answer but not a label: the budgets count labels (left, right, equal).
    while query := next_query(api, pid, token):
        judged = judge(query)
        body = {"choice": CHOICES[judged.choice], "rationale": judged.rationale}
        api.call("POST", f"/queries/{query['query_id']}/annotation", token, json=body)
        fps = float(query["fps"])
        left, right = (
            float(judge.side(query[side], fps)[1].rewards.sum()) for side in ("left", "right")
        )
        gaps.append(abs(left - right))
        choices.append(judged.choice)
        if judged.choice in ("a", "b") and left != right:
            wrong.append((judged.choice == "a") != (left > right))
    labels = [c for c in choices if c != "skip"]
    return Answered(
        len(labels),
        labels.count("equal") / len(labels) if labels else None,
        float(np.mean(gaps)) if gaps else None,
        float(np.mean(wrong)) if wrong else None,
    )


def promote(api: Api, pid: str, run: dict[str, Any]) -> None:
    """Make the run's version active (nothing is held out, so the worker promotes only the
    first version by itself)."""
    models = api.call("GET", f"/projects/{pid}/models")
    version = next(m for m in models["items"] if m["run_id"] == run["id"])
    if not version["active"]:
        api.call("POST", f"/projects/{pid}/models/{version['version']}/promote")


def accuracy(api: Api, pid: str, key: str, data: TaskData) -> float:
    """The active model's accuracy on the task's validation pairs, scored over HTTP."""
    val = data.val
    return pair_accuracy(
        score_http(api, pid, key, np.asarray(val.obs_a), val.act_a),
        score_http(api, pid, key, np.asarray(val.obs_b), val.act_b),
        val.label,
    )


def run_project(
    api: Api,
    data: TaskData,
    sampler: str,
    seed: int,
    budgets: Sequence[int],
    training: Training,
    timeout: float,
    on_point: Callable[[Point], None] = lambda _: None,
) -> list[Point]:
    """The module docstring's rounds for one (task, sampler, seed); returns one point per budget."""
    pid = create_project(api, data, sampler, seed)
    by_id = upload(api, pid, data.trajectories)
    api.call("PUT", f"/projects/{pid}/quality-settings", json={"gold_rate": 0, "repeat_rate": 0})
    token = api.call("POST", f"/projects/{pid}/annotators", json={"name": "sim"})["token"]
    key: str | None = None
    points: list[Point] = []
    labels = 0
    for i, budget in enumerate(budgets):
        clock = [time.monotonic()]
        round_sampler = sampler if i else "uniform"
        made = api.call(
            "POST",
            f"/projects/{pid}/queries",
            json={"n_pairs": budget - labels, "sampler": round_sampler, "seed": seed * 1000 + i},
        )["items"]
        scores = [q["acquisition_score"] for q in made if q["acquisition_score"] is not None]
        clock.append(time.monotonic())
        answered = answer_all(api, pid, token, by_id, data, seed)
        labels += answered.labels
        clock.append(time.monotonic())
        run = train(api, pid, training.request(seed, sampler != "uniform"), timeout)
        promote(api, pid, run)
        clock.append(time.monotonic())
        if key is None:
            key = api.call("POST", f"/projects/{pid}/scoring-keys", json={"name": "bench"})["key"]
        propose, label, training_s = np.diff(clock).tolist()
        point = Point(
            data.suite,
            data.task,
            sampler,
            seed,
            labels,
            accuracy(api, pid, key, data),
            time.monotonic() - clock[0],
            ",".join(sorted({q["sampler"] for q in made})),
            float(np.mean(scores)) if scores else None,
            propose_seconds=propose,
            label_seconds=label,
            train_seconds=training_s,
            equal_share=answered.equal_share,
            return_gap=answered.return_gap,
            wrong_share=answered.wrong_share,
        )
        points.append(point)
        on_point(point)
    return points
