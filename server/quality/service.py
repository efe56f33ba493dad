"""The per-annotator quality report and the flags it raises (FastAPI-free: the worker uses it)."""

from __future__ import annotations

import statistics
import uuid
from collections import defaultdict
from collections.abc import Callable, Sequence

from sqlalchemy.orm import Session

from server.db.models import Project
from server.labels import label_for
from server.quality import metrics
from server.quality.metrics import AnswerRecord, Count, Thresholds
from server.quality.repository import AnswerRow, answer_rows
from server.quality.schemas import (
    AnnotatorQuality,
    FlagKind,
    QualityFlag,
    QualityReport,
    SideBias,
    Tally,
    Timing,
)


def record_of(row: AnswerRow, clip_seconds: float) -> AnswerRecord:
    """The measures' view of a stored answer (label oriented by A/B)."""
    a = row.annotation
    assert a.choice is not None and a.answered_at is not None
    return AnswerRecord(
        annotation_id=a.id,
        annotator_id=a.annotator_id,
        query_id=a.query_id,
        choice=a.choice,
        label=label_for(a.choice, a.presented_order),
        seconds=(a.answered_at - a.shown_at).total_seconds(),
        clip_seconds=clip_seconds,
        rationale=a.rationale,
        gold_label=row.gold_label,
        repeat_of=row.repeat_of,
    )


def quality_report(
    session: Session, project: Project, fps: int, thresholds: Thresholds | None = None
) -> QualityReport:
    """The project's report from its stored answers; clips last segment_length / fps."""
    rows = answer_rows(session, project.id)
    records = [record_of(r, project.segment_length / fps) for r in rows]
    names = {r.annotation.annotator_id: r.annotator_name for r in rows}
    return build_report(project.id, records, names, thresholds or Thresholds())


def build_report(
    project_id: uuid.UUID,
    records: Sequence[AnswerRecord],
    names: dict[uuid.UUID, str],
    thresholds: Thresholds,
) -> QualityReport:
    """The report from answer records (``names``: every annotator with an answer)."""
    pairs = metrics.pair_agreements(records)
    z = dict(zip(records, metrics.robust_z([r.seconds for r in records]), strict=True))
    by_annotator: dict[uuid.UUID, list[AnswerRecord]] = defaultdict(list)
    for r in records:
        by_annotator[r.annotator_id].append(r)
    level = thresholds.family_alpha / max(len(by_annotator), 1)
    annotators = [
        _annotator(a, names[a], mine, pairs, [z[r] for r in mine], thresholds, level)
        for a, mine in sorted(by_annotator.items(), key=lambda kv: (names[kv[0]], kv[0]))
    ]
    return QualityReport(
        project_id=project_id,
        alpha=metrics.alpha(records),
        units=len(metrics.units(records)),
        annotators=annotators,
    )


def _annotator(
    annotator_id: uuid.UUID,
    name: str,
    mine: Sequence[AnswerRecord],
    pairs: Sequence[tuple[uuid.UUID, uuid.UUID, bool]],
    z: Sequence[float],
    thresholds: Thresholds,
    level: float,
) -> AnnotatorQuality:
    labelled = [r for r in mine if r.label is not None]
    agreement, reference = metrics.agreement(pairs, annotator_id)
    left, right, side_p = metrics.side_bias(mine)
    timing = Timing(
        median_seconds=statistics.median(r.seconds for r in mine),
        fast_outliers=sum(v < -thresholds.outlier_z for v in z),
        slow_outliers=sum(v > thresholds.outlier_z for v in z),
        not_watched=sum(r.seconds < r.clip_seconds for r in mine),
    )
    empty = sum(not r.rationale for r in labelled) / len(labelled) if labelled else None
    quality = AnnotatorQuality(
        annotator_id=annotator_id,
        name=name,
        answers=len(mine),
        labels=len(labelled),
        agreement=_tally(agreement),
        agreement_reference=reference,
        side=SideBias(left=left, right=right, p_value=side_p),
        timing=timing,
        empty_rationale_share=empty,
        self_agreement=_tally(metrics.consistency(mine, thresholds.self_agreement, "repeat")),
        gold_accuracy=_tally(metrics.consistency(mine, thresholds.gold_accuracy, "gold")),
        flags=[],
    )
    quality.flags = flags(quality, thresholds, level)
    return quality


def _tally(count: Count) -> Tally:
    return Tally(hits=count.hits, n=count.n, rate=count.rate, p_value=count.p_value)


def _below(tally: Tally, level: float) -> bool:
    return tally.p_value is not None and tally.p_value < level


def flags(q: AnnotatorQuality, t: Thresholds, level: float) -> list[QualityFlag]:
    """Every problem of the annotator, each with the numbers that raised it.

    ``level`` is the per-annotator significance level of the tests (Bonferroni).
    """
    found = [check(q, t, level) for check in _CHECKS]
    return [f for f in found if f is not None]


def _agreement_flag(q: AnnotatorQuality, _: Thresholds, level: float) -> QualityFlag | None:
    if not _below(q.agreement, level):
        return None
    reason = (
        f"agrees with the others on {q.agreement.hits}/{q.agreement.n} shared pairs, while they"
        f" agree among themselves at {q.agreement_reference or 0:.2f}"
        f" (binomial p={q.agreement.p_value:.2g} < {level:.2g})"
    )
    return QualityFlag(kind=FlagKind.LOW_AGREEMENT, reason=reason)


def _side_flag(q: AnnotatorQuality, _: Thresholds, level: float) -> QualityFlag | None:
    if q.side.p_value is None or q.side.p_value >= level:
        return None
    reason = (
        f"chose left {q.side.left} and right {q.side.right} times though the sides are"
        f" randomised (binomial p={q.side.p_value:.2g} < {level:.2g})"
    )
    return QualityFlag(kind=FlagKind.SIDE_BIAS, reason=reason)


def _fast_flag(q: AnnotatorQuality, t: Thresholds, _: float) -> QualityFlag | None:
    if q.timing.fast_outliers < t.fast_share * q.answers:
        return None
    reason = (
        f"{q.timing.fast_outliers}/{q.answers} answers are fast outliers"
        f" (robust z of log seconds below -{t.outlier_z})"
    )
    return QualityFlag(kind=FlagKind.FAST, reason=reason)


def _watched_flag(q: AnnotatorQuality, t: Thresholds, _: float) -> QualityFlag | None:
    if q.timing.not_watched < t.not_watched_share * q.answers:
        return None
    reason = f"{q.timing.not_watched}/{q.answers} answers came before the clip finished playing"
    return QualityFlag(kind=FlagKind.NOT_WATCHED, reason=reason)


def _rationale_flag(q: AnnotatorQuality, t: Thresholds, _: float) -> QualityFlag | None:
    share = q.empty_rationale_share
    if share is None or share <= t.empty_rationale_share:
        return None
    reason = f"{share:.0%} of labels have no rationale (more than {t.empty_rationale_share:.0%})"
    return QualityFlag(kind=FlagKind.EMPTY_RATIONALES, reason=reason)


def _repeat_flag(q: AnnotatorQuality, t: Thresholds, level: float) -> QualityFlag | None:
    s = q.self_agreement
    if not _below(s, level):
        return None
    reason = (
        f"agreed with its own earlier answer on {s.hits}/{s.n} repeated pairs (sides swapped),"
        f" below {t.self_agreement:.0%} (binomial p={s.p_value:.2g} < {level:.2g})"
    )
    return QualityFlag(kind=FlagKind.INCONSISTENT, reason=reason)


def _gold_flag(q: AnnotatorQuality, t: Thresholds, level: float) -> QualityFlag | None:
    g = q.gold_accuracy
    if not _below(g, level):
        return None
    reason = (
        f"{g.hits}/{g.n} gold pairs right, below {t.gold_accuracy:.0%}"
        f" (binomial p={g.p_value:.2g} < {level:.2g})"
    )
    return QualityFlag(kind=FlagKind.GOLD_ERRORS, reason=reason)


_CHECKS: tuple[Callable[[AnnotatorQuality, Thresholds, float], QualityFlag | None], ...] = (
    _agreement_flag,
    _side_flag,
    _fast_flag,
    _watched_flag,
    _rationale_flag,
    _repeat_flag,
    _gold_flag,
)


def flagged_annotators(session: Session, project: Project, fps: int) -> set[uuid.UUID]:
    """Annotators of the project whose report has at least one flag."""
    report = quality_report(session, project, fps)
    return {a.annotator_id for a in report.annotators if a.flags}
