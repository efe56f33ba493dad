"""The training snapshot's order: the same labels make the same training set and model,
whatever random ids the rows drew and whatever order the answers came in."""

from __future__ import annotations

import hashlib
import uuid
from datetime import timedelta

import numpy as np
import sqlalchemy as sa
import torch
from sqlalchemy.orm import Session, sessionmaker

from recouple_core.checkpoint import load_checkpoint
from recouple_core.dataset import PreferenceData
from server.db.base import utcnow
from server.db.models import (
    Annotation,
    Choice,
    PresentedOrder,
    Query,
    RenderStatus,
    Segment,
    Trajectory,
)
from server.db.training_models import ModelVersion
from tests.worker.factories import (
    ACT_DIM,
    OBS_DIM,
    SEGMENT,
    STEPS,
    Labelled,
    _blob,
    queue_run,
    seed_project,
)
from worker.jobs.snapshot import take_snapshot
from worker.jobs.training import JobContext, Outcome, run_training

Pair = tuple[int, int, int, int, bool, bool, str]  # traj a, start a, traj b, start b, ...


def _pairs(n: int) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[Pair]]:
    rng = np.random.default_rng(3)
    trajs = [
        (
            rng.normal(size=(STEPS, OBS_DIM)).astype(np.float32),
            rng.uniform(-1, 1, size=(STEPS, ACT_DIM)).astype(np.float32),
        )
        for _ in range(4)
    ]
    pairs: list[Pair] = []
    for k in range(n):
        ta, tb = (int(t) for t in rng.choice(4, size=2, replace=False))
        sa_, sb = (int(s) for s in rng.integers(0, STEPS - SEGMENT + 1, size=2))
        a_better = (
            trajs[ta][0][sa_ : sa_ + SEGMENT, 0].sum() > trajs[tb][0][sb : sb + SEGMENT, 0].sum()
        )
        pairs.append((ta, sa_, tb, sb, bool(a_better), bool(rng.integers(2)), f"reason {k % 3}"))
    return trajs, pairs


def _write(
    session: Session,
    seeded: Labelled,
    trajs: list[tuple[np.ndarray, np.ndarray]],
    pairs: list[Pair],
) -> None:
    """The pairs' queries and answers, a fresh random id each, answered in the given order."""
    ids = []
    for obs, act in trajs:
        blob = _blob(obs, act)
        traj = Trajectory(
            project_id=seeded.project_id,
            content_hash=hashlib.sha256(obs.tobytes() + act.tobytes()).hexdigest(),
            source="test",
            length=STEPS,
            arrays=blob,
            has_states=False,
            render_status=RenderStatus.READY,
            meta={},
        )
        session.add(traj)
        session.flush()
        ids.append(traj.id)
    segments: dict[tuple[uuid.UUID, int], Segment] = {}

    def segment(trajectory_id: uuid.UUID, begin: int) -> Segment:
        if (trajectory_id, begin) not in segments:
            seg = Segment(trajectory_id=trajectory_id, start=begin, end=begin + SEGMENT)
            session.add(seg)
            session.flush()
            segments[(trajectory_id, begin)] = seg
        return segments[(trajectory_id, begin)]

    start = utcnow()
    for k, (ta, sa_, tb, sb, a_better, a_left, rationale) in enumerate(pairs):
        seg_a, seg_b = (segment(ids[t], st) for t, st in ((ta, sa_), (tb, sb)))
        query = Query(
            project_id=seeded.project_id,
            segment_a_id=seg_a.id,
            segment_b_id=seg_b.id,
            sampler="uniform",
            priority=0,
            required_annotations=1,
            created_at=start,  # created together, as one POST /queries makes them
        )
        session.add(query)
        session.flush()
        now = start + timedelta(seconds=k + 1)
        session.add(
            Annotation(
                query_id=query.id,
                annotator_id=seeded.annotator_id,
                presented_order=PresentedOrder.AB if a_left else PresentedOrder.BA,
                shown_at=now,
                lease_until=now + timedelta(minutes=5),
                choice=Choice.LEFT if a_better == a_left else Choice.RIGHT,
                rationale=rationale,
                answered_at=now,
            )
        )
    session.flush()


def _projects(factory: sessionmaker[Session], n: int) -> tuple[uuid.UUID, uuid.UUID]:
    """Two projects holding the same labels, answered in opposite orders."""
    trajs, pairs = _pairs(n)
    with factory.begin() as session:
        first, second = seed_project(session), seed_project(session)
        _write(session, first, trajs, pairs)
        _write(session, second, trajs, pairs[::-1])
    return first.project_id, second.project_id


def _arrays(data: PreferenceData) -> dict[str, np.ndarray]:
    return {
        "obs_a": np.asarray(data.obs_a),
        "obs_b": np.asarray(data.obs_b),
        "act_a": data.act_a,
        "act_b": data.act_b,
        "label": data.label,
        "rationale": np.asarray(data.rationale),
    }


def test_the_same_labels_make_the_same_snapshot_whatever_their_ids_and_order(
    factory: sessionmaker[Session],
) -> None:
    first, second = _projects(factory, 24)
    with factory() as session:
        a = take_snapshot(session, first, 0.0, fps=10)
        b = take_snapshot(session, second, 0.0, fps=10)
    assert a.record["count"] == b.record["count"] == 24
    arrays_a, arrays_b = _arrays(a.train), _arrays(b.train)
    for key, value in arrays_a.items():
        np.testing.assert_array_equal(value, arrays_b[key], err_msg=key)


def test_the_same_labels_train_the_same_model(
    factory: sessionmaker[Session], ctx: JobContext
) -> None:
    first, second = _projects(factory, 40)
    for project in (first, second):
        # the held-out split is by pair content: the same labels are held out in both
        run_id = queue_run(factory, project, holdout_fraction=0.25)
        assert run_training(factory, run_id, ctx) is Outcome.SUCCEEDED
    with factory() as session:
        versions = {v.project_id: v for v in session.scalars(sa.select(ModelVersion)).all()}
    weights = [
        load_checkpoint(ctx.data_dir / versions[p].checkpoint).model.state_dict()
        for p in (first, second)
    ]
    assert weights[0].keys() == weights[1].keys()
    for key in weights[0]:
        assert torch.equal(weights[0][key], weights[1][key]), key


def test_the_same_labels_hold_out_the_same_pairs_and_every_answer_of_a_pair_together(
    factory: sessionmaker[Session],
) -> None:
    trajs, pairs = _pairs(40)
    # six pairs answered twice, the second time shown the other way round and answered otherwise
    again = [(tb, sb, ta, sa_, not ab, not al, "other") for ta, sa_, tb, sb, ab, al, _ in pairs[:6]]
    with factory.begin() as session:
        first, second = seed_project(session), seed_project(session)
        _write(session, first, trajs, pairs + again)
        _write(session, second, trajs, (pairs + again)[::-1])
    with factory() as session:
        a = take_snapshot(session, first.project_id, 0.3, fps=10)
        b = take_snapshot(session, second.project_id, 0.3, fps=10)
    assert a.holdout is not None and b.holdout is not None
    assert 0 < a.record["n_holdout"] < 46 and a.record["n_holdout"] == b.record["n_holdout"]
    for part in ("train", "holdout"):
        arrays_a, arrays_b = _arrays(getattr(a, part)), _arrays(getattr(b, part))
        for key, value in arrays_a.items():
            np.testing.assert_array_equal(value, arrays_b[key], err_msg=f"{part} {key}")

    # a pair's two answers are on one side of the split: the held-out rows' pairs, unordered,
    # never appear among the training rows'
    def pairs_of(data: PreferenceData) -> set[bytes]:
        obs_a, obs_b = np.asarray(data.obs_a), np.asarray(data.obs_b)
        return {
            min(x.tobytes(), y.tobytes()) + max(x.tobytes(), y.tobytes())
            for x, y in zip(obs_a, obs_b, strict=True)
        }

    held, trained = pairs_of(a.holdout), pairs_of(a.train)
    assert not held & trained
    assert len(held) + len(trained) == 40  # the six repeated pairs counted once
