"""Ensembles stored with a version, and the queue refill after a run: once, by the sampler."""

from __future__ import annotations

import uuid
from datetime import timedelta

import pytest
import sqlalchemy as sa
import torch
from sqlalchemy.orm import Session, aliased, sessionmaker

from recouple_core.acquisition import disagreement, preference_probs
from recouple_core.checkpoint import load_checkpoint
from recouple_core.encoders.language import load_language_encoder
from recouple_core.inference import EnsembleScorer
from server.db.base import utcnow
from server.db.models import Query, RationaleTerm, Segment
from server.db.training_models import ModelVersion, ProjectTraining, active_version
from server.labels import trajectory_arrays
from tests.worker.factories import TINY_CONFIG, labelled_project, queue_run
from worker.jobs.training import JobContext, Outcome, run_training


def _set_refill(
    factory: sessionmaker[Session], project_id: uuid.UUID, sampler: str, n: int
) -> None:
    with factory.begin() as session:
        session.add(
            ProjectTraining(
                project_id=project_id,
                auto_promote=True,
                default_config={},
                sampler=sampler,
                refill_pairs=n,
            )
        )


def _queries(factory: sessionmaker[Session], project_id: uuid.UUID) -> list[Query]:
    with factory() as session:
        stmt = sa.select(Query).where(Query.project_id == project_id).order_by(Query.created_at)
        return list(session.scalars(stmt))


def _version(factory: sessionmaker[Session]) -> ModelVersion:
    with factory() as session:
        return session.scalars(sa.select(ModelVersion)).one()


def _weights(path: object) -> torch.Tensor:
    model = load_checkpoint(path).model  # type: ignore[arg-type]
    return torch.cat([p.detach().flatten() for p in model.parameters()])


def test_an_ensemble_run_stores_its_members_and_refills_the_queue_once(
    factory: sessionmaker[Session], ctx: JobContext
) -> None:
    seeded = labelled_project(factory, 40)
    _set_refill(factory, seeded.project_id, "disagreement", 6)
    old = _queries(factory, seeded.project_id)
    run_id = queue_run(factory, seeded.project_id, config={**TINY_CONFIG, "ensemble_size": 3})
    assert run_training(factory, run_id, ctx) is Outcome.SUCCEEDED

    version = _version(factory)
    ensemble = version.metrics["ensemble"]
    assert ensemble["size"] == 3 and len(ensemble["checkpoints"]) == 3
    members = [ctx.data_dir / p for p in ensemble["checkpoints"]]
    primary = _weights(ctx.data_dir / version.checkpoint)
    assert not torch.equal(_weights(members[0]), _weights(members[1]))
    assert not any(torch.equal(primary, _weights(m)) for m in members)

    new = _queries(factory, seeded.project_id)[len(old) :]
    assert len(new) == 6 and {q.sampler for q in new} == {"disagreement"}
    assert {q.priority for q in new} == {max(q.priority for q in old) + 1}
    _check_scores_are_the_members_disagreement(factory, new, members)
    # A redelivered message changes nothing: the refill came with the registration.
    assert run_training(factory, run_id, ctx) is Outcome.SKIPPED
    assert len(_queries(factory, seeded.project_id)) == len(old) + 6


def _check_scores_are_the_members_disagreement(
    factory: sessionmaker[Session], new: list[Query], members: list[object]
) -> None:
    by_id = {q.id: q.acquisition_score for q in new}
    for query_id, expected in _members_disagreement(factory, new, members).items():
        # float32 sums in two orders (the pool's segment embeddings, the scorer's steps)
        assert abs(by_id[query_id] - expected) < 1e-6


def _members_disagreement(
    factory: sessionmaker[Session], new: list[Query], members: list[object]
) -> dict[uuid.UUID, float]:
    """Each query's disagreement under ``members``, computed here from the checkpoints."""
    scorer = EnsembleScorer(
        [load_checkpoint(m).model for m in members],  # type: ignore[arg-type]
        load_language_encoder("hashing:16"),
    )
    seg_a, seg_b = aliased(Segment), aliased(Segment)
    with factory() as session:
        rows = session.execute(
            sa.select(Query.id, seg_a, seg_b)
            .join(seg_a, seg_a.id == Query.segment_a_id)
            .join(seg_b, seg_b.id == Query.segment_b_id)
            .where(Query.id.in_([q.id for q in new]))
        ).all()
        arrays = trajectory_arrays(session, {s.trajectory_id for r in rows for s in r[1:]})
        task = "push the puck to the goal"
        expected = {}
        for query_id, a, b in rows:
            cut = [arrays[s.trajectory_id] for s in (a, b)]
            sa_, sb_ = (
                scorer.score(c["obs"][s.start : s.end], c["actions"][s.start : s.end], task)
                for c, s in zip(cut, (a, b), strict=True)
            )
            expected[query_id] = float(disagreement(preference_probs(sa_.returns, sb_.returns))[0])
    return expected


def _members(factory: sessionmaker[Session], ctx: JobContext, version: int) -> list[object]:
    with factory() as session:
        row = session.scalars(sa.select(ModelVersion).where(ModelVersion.version == version)).one()
        return [ctx.data_dir / p for p in row.metrics["ensemble"]["checkpoints"]]


def test_the_refill_asks_with_the_version_just_trained_when_it_is_not_promoted(
    factory: sessionmaker[Session], ctx: JobContext
) -> None:
    """Nothing held out: the worker promotes only the first version, but each run's refill
    comes from that run's own members, not from the older active version's."""
    seeded = labelled_project(factory, 40)
    _set_refill(factory, seeded.project_id, "disagreement", 5)
    for seed in (0, 1):
        config = {**TINY_CONFIG, "seed": seed, "ensemble_size": 3}
        run_id = queue_run(factory, seeded.project_id, config=config, holdout_fraction=0.0)
        assert run_training(factory, run_id, ctx) is Outcome.SUCCEEDED
    with factory() as session:
        rows = session.scalars(sa.select(ModelVersion).order_by(ModelVersion.version)).all()
        assert [v.version for v in rows] == [1, 2]
        assert session.scalars(active_version(seeded.project_id)).one().version == 1

    second = _queries(factory, seeded.project_id)[-5:]
    assert {q.sampler for q in second} == {"disagreement"}
    _check_scores_are_the_members_disagreement(factory, second, _members(factory, ctx, 2))
    by_old = _members_disagreement(factory, second, _members(factory, ctx, 1))
    assert any(abs(q.acquisition_score - by_old[q.id]) > 1e-6 for q in second)


def test_without_an_ensemble_an_active_refill_falls_back_to_uniform(
    factory: sessionmaker[Session], ctx: JobContext
) -> None:
    seeded = labelled_project(factory, 30)
    _set_refill(factory, seeded.project_id, "information-gain", 4)
    old = len(_queries(factory, seeded.project_id))
    assert run_training(factory, queue_run(factory, seeded.project_id), ctx) is Outcome.SUCCEEDED
    new = _queries(factory, seeded.project_id)[old:]
    assert len(new) == 4 and {q.sampler for q in new} == {"uniform"}
    assert all(q.acquisition_score is None for q in new)


@pytest.mark.parametrize("sampler", ["reason-gap", "tie-aware-reason-gap", "tie-margin-reason-gap"])
def test_the_reason_gap_refill_decomposes_by_the_most_used_reason(
    factory: sessionmaker[Session], ctx: JobContext, sampler: str
) -> None:
    seeded = labelled_project(factory, 30)
    _set_refill(factory, seeded.project_id, sampler, 3)
    with factory.begin() as session:
        now = utcnow()
        for text, uses in (("the puck gets closer to the goal", 9), ("it is faster", 2)):
            session.add(
                RationaleTerm(
                    project_id=seeded.project_id,
                    text=text,
                    uses=uses,
                    last_used_at=now - timedelta(seconds=uses),
                )
            )
    old = len(_queries(factory, seeded.project_id))
    assert run_training(factory, queue_run(factory, seeded.project_id), ctx) is Outcome.SUCCEEDED
    new = _queries(factory, seeded.project_id)[old:]
    assert len(new) == 3 and {q.sampler for q in new} == {sampler}
    scores = [q.acquisition_score for q in new]
    assert all(s is not None and 0.0 <= s <= 1.0 for s in scores)


def test_no_refill_unless_the_project_asks_for_one(
    factory: sessionmaker[Session], ctx: JobContext
) -> None:
    seeded = labelled_project(factory, 30)
    old = len(_queries(factory, seeded.project_id))
    assert run_training(factory, queue_run(factory, seeded.project_id), ctx) is Outcome.SUCCEEDED
    assert len(_queries(factory, seeded.project_id)) == old
