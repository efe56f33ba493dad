"""The label-efficiency runner: its rounds through the real API on a toy task, and its report."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any, cast

import numpy as np
from fastapi.testclient import TestClient

from experiments.active.loop import Answered, Point, Training, answer_all, run_project
from experiments.active.report import (
    Reach,
    curves,
    markdown,
    noise_floor,
    reaches,
    verdict,
    write_report,
)
from experiments.active.suites import TaskData, Trajectory
from experiments.simulation.http_loop import Api, score_http
from recouple_core.dataset import PreferenceData
from recouple_core.synthetic.annotator import (
    FeatureRationale,
    FixedRationale,
    SimulatedAnnotator,
)
from tests.experiments.test_simulation import inline_app

STEPS, SEGMENT, OBS, ACT = 24, 6, 4, 2


def toy_task(seed: int = 0) -> TaskData:
    """Trajectories whose ground-truth reward is obs[:, 0]; validation pairs from others."""
    rng = np.random.default_rng(seed)

    def trajectory(i: int) -> Trajectory:
        obs = rng.normal(size=(STEPS, OBS)).astype(np.float32)
        act = rng.uniform(-1, 1, size=(STEPS, ACT)).astype(np.float32)
        features = {"x": obs[:, 0].astype(np.float64), "y": obs[:, 1].astype(np.float64)}
        return Trajectory(obs, act, obs[:, 0].astype(np.float64), features, f"toy:{i}")

    val_trajs = [trajectory(100 + i) for i in range(6)]
    a, b = [], []
    for _ in range(40):
        i, j = rng.choice(len(val_trajs), size=2, replace=False)
        a.append((val_trajs[i], int(rng.integers(0, STEPS - SEGMENT + 1))))
        b.append((val_trajs[j], int(rng.integers(0, STEPS - SEGMENT + 1))))
    ret = lambda side: np.array([t.rewards[s : s + SEGMENT].sum() for t, s in side])  # noqa: E731
    val = PreferenceData(
        obs_a=np.stack([t.obs[s : s + SEGMENT] for t, s in a]),
        act_a=np.stack([t.actions[s : s + SEGMENT] for t, s in a]),
        obs_b=np.stack([t.obs[s : s + SEGMENT] for t, s in b]),
        act_b=np.stack([t.actions[s : s + SEGMENT] for t, s in b]),
        label=(ret(a) > ret(b)).astype(np.float32),
        task_id=np.zeros(40, np.int64),
        task_texts=("push the puck to the goal",),
    )
    return TaskData(
        "toy",
        "push",
        "push the puck to the goal",
        SEGMENT,
        [trajectory(i) for i in range(6)],
        lambda: SimulatedAnnotator(rationale=FixedRationale(["the puck gets closer"])),
        val,
        "val",
    )


def noisy_annotator() -> SimulatedAnnotator:
    """A teacher whose answers draw random numbers: B-Pref mistakes and a drawn reason."""
    reasons = FeatureRationale({"x": "x is higher", "y": "y is higher"}, temperature=1.0)
    return SimulatedAnnotator(mistake_rate=0.3, rationale=reasons)


TOY = Training(max_updates=30, hidden=(16, 16), batch_size=8, ensemble_size=2, encoder="hashing:16")


def test_rounds_label_train_and_select_through_the_api(clean_db: str, tmp_path: Path) -> None:
    app, token = inline_app(clean_db, tmp_path / "data")
    data = toy_task()
    with TestClient(app, base_url="http://testserver/api/v1") as client:
        api = Api("http://testserver", token, client=client)
        active = run_project(api, data, "disagreement", 0, (12, 24, 30), TOY, 60)
        uniform = run_project(api, data, "uniform", 0, (12, 24), TOY, 60)
        projects = api.call("GET", "/projects")["items"]
        runs = {
            ("uniform" if "-uniform-" in p["name"] else "disagreement"): api.call(
                "GET", f"/projects/{p['id']}/training-runs"
            )["items"]
            for p in projects
        }
    assert [p.labels for p in active] == [12, 24, 30]
    # round 1 is uniform for every sampler; then the sampler, scored by the 2 members
    assert [p.served_sampler for p in active] == ["uniform", "disagreement", "disagreement"]
    assert active[0].mean_acquisition is None
    assert all(p.mean_acquisition is not None and p.mean_acquisition >= 0 for p in active[1:])
    assert all(0.0 <= p.accuracy <= 1.0 for p in active + uniform)
    assert [p.served_sampler for p in uniform] == ["uniform", "uniform"]
    # the active project's runs train members, uniform's do not; one run per round
    assert sorted(r["config"]["ensemble_size"] for r in runs["disagreement"]) == [2, 2, 2]
    assert [r["config"].get("ensemble_size", 1) for r in runs["uniform"]] == [1, 1]


def point(sampler: str, seed: int, labels: int, accuracy: float, task: str = "push") -> Point:
    return Point("metaworld", task, sampler, seed, labels, accuracy, 1.0, sampler, None)


def test_the_report_reads_labels_to_reach_uniforms_final_accuracy(tmp_path: Path) -> None:
    budgets = (100, 200, 300, 400, 500)
    uniform = [0.60, 0.65, 0.70, 0.72, 0.75]
    fast = [0.60, 0.70, 0.76, 0.80, 0.80]  # reaches 0.75 at 300: 40% fewer labels
    slow = [0.60, 0.62, 0.64, 0.70, 0.74]  # never does
    points = []
    for seed, shift in ((0, -0.01), (1, 0.01)):
        for task in ("push", "push-wall"):
            for name, acc in (("uniform", uniform), ("disagreement", fast), ("reason-gap", slow)):
                points += [
                    point(name, seed, b, a + shift, task) for b, a in zip(budgets, acc, strict=True)
                ]
    tasks = {"metaworld": ("push", "push-wall")}
    found = {r.sampler: r for r in reaches(curves(points, budgets, tasks))}
    assert found["uniform"].target == np.float64(0.75) or abs(found["uniform"].target - 0.75) < 1e-9
    assert found["disagreement"].labels == 300 and abs(found["disagreement"].saving - 0.4) < 1e-9
    assert found["reason-gap"].labels is None and found["uniform"].labels == 500
    # per seed, against the same seed's uniform: both seeds save 40%, none for reason-gap
    assert (found["disagreement"].seed_wins, found["disagreement"].seeds) == (2, 2)
    assert (found["reason-gap"].seed_wins, found["uniform"].seed_wins) == (0, 0)
    assert noise_floor(curves(points, budgets, tasks)) == {"metaworld": 0.0}
    assert "goal met" in verdict(list(found.values())) and "disagreement" in verdict(
        list(found.values())
    )
    # uniform's curve already at its final accuracy at the first budget (flat): round 1, which
    # is uniform for every sampler, reaches it too, and that is no saving
    flat = [0.80, 0.79, 0.80, 0.81, 0.80]
    better = [0.80, 0.84, 0.85, 0.86, 0.87]
    flat_points = [
        point(name, seed, b, a, task)
        for seed in (0, 1)
        for task in ("push", "push-wall")
        for name, acc in (("uniform", flat), ("disagreement", better))
        for b, a in zip(budgets, acc, strict=True)
    ]
    on_flat = {r.sampler: r for r in reaches(curves(flat_points, budgets, tasks))}
    assert on_flat["disagreement"].labels == 100 and on_flat["disagreement"].uniform_labels == 100
    assert on_flat["disagreement"].saving == 0.0 and on_flat["disagreement"].seed_wins == 0
    assert "NOT met" in verdict(list(on_flat.values()))
    just_short = Reach("metaworld", "disagreement", 0.75, 500, 400)  # 20% fewer
    assert "NOT met" in verdict([just_short])
    lone = Reach("maniskill", "information-gain", 0.56, 400, 200, seed_wins=1, seeds=1)
    minority = Reach("metaworld", "disagreement", 0.84, 400, 200, seed_wins=1, seeds=3)
    assert "NOT shown" in verdict([lone]) and "NOT shown" in verdict([minority])
    # a seed missing a task's point is left out of that budget rather than half-counted
    partial = [p for p in points if not (p.seed == 1 and p.task == "push-wall" and p.labels == 500)]
    (u,) = [c for c in curves(partial, budgets, tasks) if c.sampler == "uniform"]
    assert len(u.by_budget[500]) == 1 and len(u.by_budget[400]) == 2
    # paired by seed: with disagreement's seed 1 missing, the target is uniform's seed 0 alone
    one_seed = [p for p in points if not (p.sampler == "disagreement" and p.seed == 1)]
    paired = {r.sampler: r for r in reaches(curves(one_seed, budgets, tasks))}
    assert paired["disagreement"].seeds == 1 and abs(paired["disagreement"].target - 0.74) < 1e-9
    assert paired["uniform"].seeds == 2 and paired["disagreement"].labels == 300
    paths = write_report(points, budgets, tasks, tmp_path, ["# test"])
    text = paths["md"].read_text()
    assert "| metaworld | disagreement | 0.750 | 300 | 500 | 40% | 2 of 2 |" in text
    assert paths["png"].stat().st_size > 1000 and markdown(points, budgets, tasks, []).count("\n")


class ServedQueue:
    """A stand-in for the service's ``/queries/next`` and ``/annotation``: serves the given
    queries in order and keeps each answer."""

    def __init__(self, queries: list[dict[str, Any]]) -> None:
        self.queue = list(queries)
        self.answers: dict[str, dict[str, Any]] = {}

    def call(self, method: str, path: str, token: str | None = None, **kwargs: Any) -> Any:
        if path.endswith("/queries/next"):
            query = self.queue.pop(0) if self.queue else None
            return {"query": query, "progress": {"answered": 0, "open": len(self.queue)}}
        self.answers[path.split("/")[2]] = kwargs["json"]
        return {}


def _served(tid: str, start: int, fps: float = 10.0) -> dict[str, Any]:
    return {"video_url": f"/trajectories/{tid}/video", "start_time": start / fps, "steps": SEGMENT}


def test_each_answer_depends_on_its_pair_not_on_the_serving_order() -> None:
    """Two projects serve the same pairs in opposite orders, with other trajectory ids and
    some pairs' sides swapped: every pair gets the same answer (the mistakes and reasons are
    drawn per pair), a different run seed other answers."""
    data = replace(toy_task(), annotator=noisy_annotator)
    rng = np.random.default_rng(5)
    pairs = [
        (
            (int(rng.integers(6)), int(rng.integers(STEPS - SEGMENT + 1))),
            (int(rng.integers(6)), int(rng.integers(STEPS - SEGMENT + 1))),
        )
        for _ in range(40)
    ]

    composition: list[Answered] = []

    def answers(prefix: str, order: list[int], swap: set[int], seed: int) -> list[tuple[str, str]]:
        ids = {f"{prefix}{i}": t for i, t in enumerate(data.trajectories)}
        queries = []
        for k in order:
            (ta, sa_), (tb, sb) = pairs[k]
            left, right = _served(f"{prefix}{ta}", sa_), _served(f"{prefix}{tb}", sb)
            if k in swap:
                left, right = right, left
            queries.append({"query_id": f"q{k}", "fps": 10.0, "left": left, "right": right})
        served = ServedQueue(queries)
        composition.append(answer_all(cast(Api, served), "p", "t", ids, data, seed))
        out = []
        for k in range(len(pairs)):  # back to (A, B) orientation
            body = served.answers[f"q{k}"]
            choice = body["choice"]
            if k in swap and choice in ("left", "right"):
                choice = "right" if choice == "left" else "left"
            out.append((choice, body["rationale"]))
        return out

    forward = answers("one-", list(range(40)), set(), 7)
    backward = answers("two-", list(range(39, -1, -1)), set(range(0, 40, 3)), 7)
    assert forward == backward
    truth = [
        "left"
        if data.trajectories[ta].rewards[sa_ : sa_ + SEGMENT].sum()
        > data.trajectories[tb].rewards[sb : sb + SEGMENT].sum()
        else "right"
        for (ta, sa_), (tb, sb) in pairs
    ]
    # the draws matter here: some mistakes, both reasons
    assert 0 < sum(c != t for (c, _), t in zip(forward, truth, strict=True)) < 40
    assert {r for _, r in forward} == {"x is higher", "y is higher"}
    assert answers("one-", list(range(40)), set(), 8) != forward
    # the served pairs' composition, as computed by hand from the pairs and the answers
    gaps = [
        abs(
            data.trajectories[ta].rewards[sa_ : sa_ + SEGMENT].sum()
            - data.trajectories[tb].rewards[sb : sb + SEGMENT].sum()
        )
        for (ta, sa_), (tb, sb) in pairs
    ]
    decided = [(c, t) for (c, _), t in zip(forward, truth, strict=True) if c in ("left", "right")]
    first, again = composition[0], composition[1]
    assert first.labels == sum(c != "skip" for c, _ in forward)
    assert first.equal_share == sum(c == "equal" for c, _ in forward) / first.labels
    assert first.return_gap is not None and abs(first.return_gap - np.mean(gaps)) < 1e-6
    assert first.wrong_share == sum(c != t for c, t in decided) / len(decided) > 0
    assert again == first  # the same pairs in another order, other ids, sides swapped


def test_round_one_trains_the_same_model_for_every_sampler(clean_db: str, tmp_path: Path) -> None:
    """Round 1 is uniform for every sampler from the same state: the same pairs, answers,
    training set and so the same model (scores equal to the bit), whatever the random ids."""
    app, token = inline_app(clean_db, tmp_path / "data")
    data = replace(toy_task(), annotator=noisy_annotator)
    scores = {}
    with TestClient(app, base_url="http://testserver/api/v1") as client:
        api = Api("http://testserver", token, client=client)
        for sampler in ("uniform", "disagreement", "reason-gap"):
            (point,) = run_project(api, data, sampler, 0, (16,), TOY, 60)
            assert point.labels == 16
        for project in api.call("GET", "/projects")["items"]:
            pid = project["id"]
            key = api.call("POST", f"/projects/{pid}/scoring-keys", json={"name": "t"})["key"]
            scores[project["name"]] = score_http(
                api, pid, key, np.asarray(data.val.obs_a), data.val.act_a
            )
    assert len(scores) == 3
    first, *others = scores.values()
    for other in others:
        np.testing.assert_array_equal(first, other)
