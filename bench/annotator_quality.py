"""Does the quality report find bad annotators? 10 simulated annotators, 2 of them bad.

Eight good annotators answer by a Bradley-Terry model on a ground-truth segment return with a
B-Pref mistake rate; one bad annotator answers at random, one always picks the left side. All
label 50 pairs each (checks included: gold pairs and repeats at the default 5%), with the
same lognormal viewing times and non-empty rationales, so only the answers give the bad ones
away. Runs in process on a temporary SQLite database through the service functions (the
queue, the answers, the report) with a simulated clock, for each seed, and prints precision
and recall of "flagged" against "bad", and whether the training snapshot with
`exclude_flagged` holds exactly the good annotators' labels.

    .venv/bin/python bench/annotator_quality.py --out results/annotator-quality
"""

from __future__ import annotations

import argparse
import json
import random
import tempfile
import uuid
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from server.annotation.schemas import AnnotationCreate, PairsCreate
from server.annotation.service import make_pairs, next_query, shown_segments, submit_annotation
from server.config import Settings
from server.db.models import (
    Annotation,
    Annotator,
    Choice,
    Project,
    Query,
    Role,
    Segment,
    Trajectory,
)
from server.db.models import RenderStatus as Render
from server.db.quality_models import RepeatCheck
from server.db.session import make_engine, make_sessionmaker, unit_of_work
from server.jobs import ThreadDispatcher
from server.labels import trajectory_arrays
from server.migrate import upgrade_database
from server.projects.schemas import ProjectCreate
from server.projects.service import create_annotator, create_project
from server.quality.checks import mark_gold, write_settings
from server.quality.schemas import GoldPairCreate, QualitySettings
from server.quality.service import quality_report
from server.trajectories.arrays import TrajectoryArrays
from server.trajectories.service import store_trajectories
from worker.jobs.snapshot import take_snapshot

N_ANNOTATORS, N_BAD, LABELS, SEGMENT, FPS = 10, 2, 50, 20, 20
MISTAKE, TEMPERATURE, N_GOLD = 0.1, 1.0, 10
BAD = {"random": "answers at random", "left": "always picks left"}


@dataclass(frozen=True)
class Simulated:
    """An annotator's id and its behaviour: ``good``, ``random`` or ``left``."""

    id: uuid.UUID
    kind: str


def _seed_project(session: Session, settings: Settings, rng: np.random.Generator) -> Project:
    """A state project with 12 random trajectories and enough pairs for every label."""
    spec = ProjectCreate(
        name=f"quality-{uuid.uuid4().hex[:6]}",
        task_text="push the puck to the goal",
        observation_shape=[4],
        action_dim=2,
        segment_length=SEGMENT,
    )
    project = create_project(session, spec)
    trajs = [
        TrajectoryArrays(
            obs=rng.normal(size=(100, 4)).astype(np.float32),
            actions=rng.uniform(-1, 1, (100, 2)).astype(np.float32),
            source="bench",
        )
        for _ in range(12)
    ]
    created, _ = store_trajectories(session, settings, project, trajs)
    for traj in created:  # no videos are played here: mark them ready
        traj.render_status = Render.READY
    session.flush()
    n_pairs = N_ANNOTATORS * LABELS // 3 + N_GOLD + 20
    make_pairs(session, project, PairsCreate(n_pairs=n_pairs, required_annotations=3, seed=0))
    return project


Arrays = dict[uuid.UUID, dict[str, np.ndarray]]


def segment_return(arrays: Arrays, segment: Segment) -> float:
    """The ground truth: the sum of the first observation coordinate over the segment."""
    obs = arrays[segment.trajectory_id]["obs"]
    return float(obs[segment.start : segment.end, 0].sum())


def _project_arrays(session: Session, project: Project) -> Arrays:
    ids = session.scalars(sa.select(Trajectory.id).where(Trajectory.project_id == project.id))
    return trajectory_arrays(session, list(ids))


def _mark_gold(session: Session, project: Project, arrays: Arrays) -> None:
    """The first queries become gold pairs, their answer from the ground truth."""
    queries = session.scalars(sa.select(Query).where(Query.project_id == project.id)).all()
    for query in list(queries)[:N_GOLD]:
        seg_a = session.get_one(Segment, query.segment_a_id)
        seg_b = session.get_one(Segment, query.segment_b_id)
        better_a = segment_return(arrays, seg_a) > segment_return(arrays, seg_b)
        body = GoldPairCreate(query_id=query.id, answer="a" if better_a else "b")
        mark_gold(session, project, body)


def _choice(kind: str, left_return: float, right_return: float, rng: np.random.Generator) -> str:
    """Screen choice: Bradley-Terry with B-Pref mistakes for ``good``, else the bad habit."""
    if kind == "left":
        return "left"
    if kind == "random":
        return "left" if rng.random() < 0.5 else "right"
    p_left = 1 / (1 + np.exp(-(left_return - right_return) / TEMPERATURE))
    prefers_left = rng.random() < p_left
    if rng.random() < MISTAKE:
        prefers_left = not prefers_left
    return "left" if prefers_left else "right"


def _label_round(
    session: Session,
    project: Project,
    who: Simulated,
    arrays: Arrays,
    clock: datetime,
    rngs: tuple[np.random.Generator, random.Random],
) -> bool:
    """The annotator's next query answered at ``clock`` plus a lognormal viewing time."""
    rng, coin = rngs
    annotator = session.get_one(Annotator, who.id)
    assignment = next_query(session, project, annotator, [], clock, timedelta(minutes=10), coin)
    if assignment is None:
        return False
    _, left, right = shown_segments(session, assignment)
    choice = _choice(who.kind, segment_return(arrays, left), segment_return(arrays, right), rng)
    seconds = float(rng.lognormal(np.log(8.0), 0.4))
    body = AnnotationCreate(choice=Choice(choice), rationale="closer to the goal")
    answered = clock + timedelta(seconds=seconds)
    submit_annotation(session, annotator, assignment.query_id, body, answered)
    return True


def run_seed(seed: int, workdir: Path) -> dict[str, Any]:
    """One simulated project; the report's flags against the truth."""
    settings = Settings(database_url=f"sqlite:///{workdir / f'seed{seed}.db'}", data_dir=workdir)
    upgrade_database(settings.resolved_database_url)
    factory = make_sessionmaker(make_engine(settings.resolved_database_url))
    dispatcher = ThreadDispatcher({})
    rng, coin = np.random.default_rng(seed), random.Random(seed)
    with unit_of_work(factory, dispatcher) as session:
        project = _seed_project(session, settings, rng)
        arrays = _project_arrays(session, project)
        _mark_gold(session, project, arrays)
        write_settings(session, project.id, QualitySettings(exclude_flagged=True))
        kinds = ["random", "left"] + ["good"] * (N_ANNOTATORS - N_BAD)
        people = [
            Simulated(create_annotator(session, f"a{i}-{k}", Role.ANNOTATOR, project.id)[0].id, k)
            for i, k in enumerate(kinds)
        ]
        clock = datetime(2026, 12, 17, 9, 0, tzinfo=UTC)
        for _ in range(LABELS):
            for who in people:
                served = _label_round(session, project, who, arrays, clock, (rng, coin))
                assert served, "ran out of pairs"
                clock += timedelta(seconds=30)
        report = quality_report(session, project, FPS)
        snapshot = take_snapshot(session, project.id, 0.2, fps=FPS)
        good_labels = _good_label_ids(session, project, {p.id for p in people if p.kind == "good"})
    dispatcher.shutdown()
    return _summary(seed, people, report, snapshot.record, good_labels)


def _good_label_ids(session: Session, project: Project, good: set[uuid.UUID]) -> set[str]:
    """The good annotators' labels, repeats left out: what training should see."""
    stmt = (
        sa.select(Annotation.id)
        .join(Query, Query.id == Annotation.query_id)
        .outerjoin(RepeatCheck, RepeatCheck.query_id == Query.id)
        .where(
            Query.project_id == project.id,
            Annotation.annotator_id.in_(good),
            Annotation.choice.in_(["left", "right", "equal"]),
            RepeatCheck.query_id.is_(None),
        )
    )
    return {str(i) for i in session.scalars(stmt)}


def _summary(
    seed: int,
    people: list[Simulated],
    report: Any,
    record: dict[str, Any],
    good_labels: set[str],
) -> dict[str, Any]:
    kind = {p.id: p.kind for p in people}
    flagged = {a.annotator_id for a in report.annotators if a.flags}
    bad = {p.id for p in people if p.kind != "good"}
    hits = len(flagged & bad)
    return {
        "seed": seed,
        "alpha": report.alpha,
        "precision": hits / len(flagged) if flagged else None,
        "recall": hits / len(bad),
        "flags": {
            kind[a.annotator_id] + f" ({a.name})": [f.kind.value for f in a.flags]
            for a in report.annotators
            if a.flags
        },
        "answers": {a.name: a.answers for a in report.annotators},
        "gold_answers": sum(a.gold_accuracy.n for a in report.annotators),
        "repeats": sum(a.self_agreement.n for a in report.annotators),
        "snapshot_is_good_only": set(record["annotation_ids"]) == good_labels,
    }


def _markdown(rows: list[dict[str, Any]], command: str) -> str:
    lines = [
        "# Annotator quality report: finding 2 bad annotators among 10",
        "",
        f"Command: `{command}`",
        "",
        __doc__.split("\n\n")[1].replace("\n", " ").strip() if __doc__ else "",
        "",
        "| seed | alpha | flagged (kind: flags) | precision | recall | gold answers | repeats |"
        " snapshot = good only |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        flags = "; ".join(f"{k}: {', '.join(v)}" for k, v in r["flags"].items())
        lines.append(
            f"| {r['seed']} | {r['alpha']:.3f} | {flags} | {r['precision']:.2f} |"
            f" {r['recall']:.2f} | {r['gold_answers']} | {r['repeats']} |"
            f" {r['snapshot_is_good_only']} |"
        )
    precision = [r["precision"] for r in rows]
    recall = [r["recall"] for r in rows]
    lines += [
        "",
        f"Mean precision {np.mean(precision):.2f}, mean recall {np.mean(recall):.2f}"
        f" over {len(rows)} seeds.",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    """Run the seeds, print the table, write it (and the raw rows) under ``--out``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = [run_seed(seed, Path(tmp)) for seed in args.seeds]
    command = "python bench/annotator_quality.py --out results/annotator-quality"
    text = _markdown(rows, command)
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "README.md").write_text(text)
        (args.out / "runs.json").write_text(json.dumps(rows, indent=2, default=str) + "\n")


if __name__ == "__main__":
    main()
