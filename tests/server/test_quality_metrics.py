"""The quality measures and flags on constructed annotators (pure: no database)."""

from __future__ import annotations

import uuid

import numpy as np
import pytest

from server.db.models import Choice
from server.quality.metrics import AnswerRecord, Thresholds, alpha, robust_z
from server.quality.schemas import FlagKind
from server.quality.service import build_report

CLIP = 2.0


def _record(
    annotator: uuid.UUID,
    query: uuid.UUID,
    label: float,
    a_on_left: bool,
    *,
    seconds: float = 8.0,
    rationale: str = "closer to the goal",
    gold: float | None = None,
    repeat_of: uuid.UUID | None = None,
) -> AnswerRecord:
    """An answer whose screen choice shows ``label`` (1: A, 0: B) given where A was."""
    choice = Choice.EQUAL if label == 0.5 else Choice.LEFT
    if label != 0.5 and (label == 1.0) != a_on_left:
        choice = Choice.RIGHT
    return AnswerRecord(
        annotation_id=uuid.uuid4(),
        annotator_id=annotator,
        query_id=query,
        choice=choice,
        label=label,
        seconds=seconds,
        clip_seconds=CLIP,
        rationale=rationale,
        gold_label=gold,
        repeat_of=repeat_of,
    )


def test_alpha_on_a_known_table() -> None:
    # Two coders, four pairs: (A, A), (A, A), (B, B), (A, B). Coincidences: o_AA = 4,
    # o_BB = 2, o_AB = o_BA = 1; n_A = 5, n_B = 3, n = 8. D_o = 2/8, D_e = 2*5*3/(8*7),
    # alpha = 1 - D_o / D_e = 1 - 14/30 = 8/15.
    x, y = uuid.uuid4(), uuid.uuid4()
    queries = [uuid.uuid4() for _ in range(4)]
    table = [(1.0, 1.0), (1.0, 1.0), (0.0, 0.0), (1.0, 0.0)]
    records = [
        _record(coder, q, label, a_on_left=i % 2 == 0)
        for i, (q, labels) in enumerate(zip(queries, table, strict=True))
        for coder, label in zip((x, y), labels, strict=True)
    ]
    records.append(_record(x, uuid.uuid4(), 1.0, True))  # a pair with one label: not a unit
    assert alpha(records) == pytest.approx(8 / 15)


def test_alpha_is_undefined_without_two_labels_or_two_values() -> None:
    x, y, q = uuid.uuid4(), uuid.uuid4(), uuid.uuid4()
    assert alpha([_record(x, q, 1.0, True)]) is None
    assert alpha([_record(x, q, 1.0, True), _record(y, q, 1.0, False)]) is None


def test_robust_z_flags_the_fast_label_and_survives_equal_times() -> None:
    z = robust_z([8.0, 7.0, 9.0, 8.5, 7.5, 0.2])
    assert z[-1] < -3.5 and all(abs(v) < 3.5 for v in z[:-1])
    assert robust_z([3.0, 3.0, 3.0]) == [0.0, 0.0, 0.0]


def _constructed(rng: np.random.Generator) -> tuple[list[AnswerRecord], dict[uuid.UUID, str]]:
    """Six good annotators and five with one problem each, on 60 pairs (10 of them gold)."""
    names = ["good1", "good2", "good3", "good4", "good5", "good6"]
    names += ["random", "left", "hasty", "silent", "liar"]
    ids = {name: uuid.uuid4() for name in names}
    queries = [uuid.uuid4() for _ in range(60)]
    truth = rng.integers(0, 2, size=60).astype(float)
    records = []
    for name in names:
        for i, q in enumerate(queries):
            a_on_left = bool(rng.random() < 0.5)
            label = truth[i] if rng.random() < 0.9 else 1.0 - truth[i]
            if name == "random":
                label = float(rng.integers(0, 2))
            if name == "left":
                label = 1.0 if a_on_left else 0.0
            gold = truth[i] if i < 10 else None
            if name == "liar" and gold is not None:
                label = 1.0 - gold
            records.append(
                _record(
                    ids[name],
                    q,
                    label,
                    a_on_left,
                    seconds=0.5 if name == "hasty" else float(rng.lognormal(np.log(8), 0.3)),
                    rationale="" if name == "silent" else "closer to the goal",
                    gold=gold,
                )
            )
    return records, {v: k for k, v in ids.items()}


def test_flags_on_constructed_annotators() -> None:
    records, names = _constructed(np.random.default_rng(0))
    report = build_report(uuid.uuid4(), records, names, Thresholds())
    kinds = {a.name: {f.kind for f in a.flags} for a in report.annotators}
    for good in ("good1", "good2", "good3", "good4", "good5", "good6"):
        assert kinds[good] == set(), (good, report.annotators)
    assert FlagKind.LOW_AGREEMENT in kinds["random"]
    assert {FlagKind.SIDE_BIAS, FlagKind.LOW_AGREEMENT} <= kinds["left"]
    assert kinds["hasty"] == {FlagKind.FAST, FlagKind.NOT_WATCHED}
    assert kinds["silent"] == {FlagKind.EMPTY_RATIONALES}
    assert FlagKind.GOLD_ERRORS in kinds["liar"]
    left = next(a for a in report.annotators if a.name == "left")
    assert any("chose left 60 and right 0 times" in f.reason for f in left.flags)
    assert report.units == 60 and report.alpha is not None and 0 < report.alpha < 1


def test_repeats_measure_self_agreement() -> None:
    me = uuid.uuid4()
    originals = [_record(me, uuid.uuid4(), 1.0, True) for _ in range(12)]
    # Sides swapped on each repeat: an always-left annotator contradicts itself every time.
    repeats = [_record(me, uuid.uuid4(), 0.0, False, repeat_of=o.annotation_id) for o in originals]
    report = build_report(uuid.uuid4(), originals + repeats, {me: "me"}, Thresholds())
    (quality,) = report.annotators
    assert (quality.self_agreement.hits, quality.self_agreement.n) == (0, 12)
    assert FlagKind.INCONSISTENT in {f.kind for f in quality.flags}
    consistent = [
        _record(me, uuid.uuid4(), 1.0, False, repeat_of=o.annotation_id) for o in originals
    ]
    report = build_report(uuid.uuid4(), originals + consistent, {me: "me"}, Thresholds())
    assert report.annotators[0].self_agreement.hits == 12
    assert FlagKind.INCONSISTENT not in {f.kind for f in report.annotators[0].flags}
