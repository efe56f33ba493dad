"""The quality measures, pure functions of answer records (no database, no FastAPI).

Labels are oriented by the stored segments (1: A preferred, 0: B, 0.5: equal), never by the
screen side, except for the side-bias test, which is about the screen. The tests that flag
an annotator are one-sided where a shortfall is the problem, and Bonferroni-corrected over the
project's annotators, so a good annotator is flagged by each test with probability at most
``family_alpha / annotators``.
"""

from __future__ import annotations

import math
import statistics
import uuid
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Literal

import krippendorff
import numpy as np
from scipy.stats import binomtest

from server.db.models import Choice

# Iglewicz and Hoaglin's modified z-score: 0.6745 makes the MAD consistent with the normal
# standard deviation; |z| > 3.5 is their outlier threshold.
MAD_SCALE = 0.6745
MIN_SECONDS = 0.05


@dataclass(frozen=True)
class Thresholds:
    """When a measure becomes a flag."""

    family_alpha: float = 0.01
    """Error rate of each test over all the project's annotators (Bonferroni)."""
    outlier_z: float = 3.5
    """Robust z-score of log seconds beyond which an answer is a time outlier."""
    fast_share: float = 0.2
    """Share of fast outliers that flags an annotator."""
    not_watched_share: float = 0.2
    """Share of answers given faster than the clip plays that flags an annotator."""
    empty_rationale_share: float = 0.5
    """Share of labels without a rationale that flags an annotator."""
    gold_accuracy: float = 0.8
    """Accuracy on gold pairs a good annotator reaches (widely separated pairs)."""
    self_agreement: float = 0.75
    """Agreement with one's own earlier answer a good annotator reaches."""


@dataclass(frozen=True)
class AnswerRecord:
    """One answered assignment, as the measures need it."""

    annotation_id: uuid.UUID
    annotator_id: uuid.UUID
    query_id: uuid.UUID
    choice: Choice
    label: float | None
    seconds: float
    clip_seconds: float
    rationale: str
    gold_label: float | None = None
    repeat_of: uuid.UUID | None = None


@dataclass(frozen=True)
class Count:
    """``hits`` of ``n`` and the p-value of the test that judges them (None when n is 0)."""

    hits: int
    n: int
    p_value: float | None

    @property
    def rate(self) -> float | None:
        """hits / n."""
        return self.hits / self.n if self.n else None


def _labelled(records: Iterable[AnswerRecord]) -> list[AnswerRecord]:
    """Labels that compare the pair's segments: repeats and skips left out."""
    return [r for r in records if r.label is not None and r.repeat_of is None]


def units(records: Iterable[AnswerRecord]) -> dict[uuid.UUID, dict[uuid.UUID, float]]:
    """Pairs with two or more labels: query id -> annotator id -> label."""
    by_query: dict[uuid.UUID, dict[uuid.UUID, float]] = defaultdict(dict)
    for r in _labelled(records):
        assert r.label is not None
        by_query[r.query_id][r.annotator_id] = r.label
    return {q: labels for q, labels in by_query.items() if len(labels) >= 2}


def alpha(records: Iterable[AnswerRecord]) -> float | None:
    """Krippendorff's alpha (nominal: A, B, equal) over pairs with two or more labels.

    None when it is undefined: no such pair, or a single value in all of them.
    """
    table = units(records)
    if not table:
        return None
    coders = sorted({a for labels in table.values() for a in labels})
    data = np.full((len(coders), len(table)), np.nan)
    for j, labels in enumerate(table.values()):
        for annotator_id, label in labels.items():
            data[coders.index(annotator_id), j] = label
    if len(np.unique(data[~np.isnan(data)])) < 2:
        return None
    return float(krippendorff.alpha(reliability_data=data, level_of_measurement="nominal"))


def pair_agreements(
    records: Iterable[AnswerRecord],
) -> list[tuple[uuid.UUID, uuid.UUID, bool]]:
    """(annotator, other annotator, same label) for every two labels of the same pair."""
    out = []
    for labels in units(records).values():
        for (a, la), (b, lb) in combinations(sorted(labels.items()), 2):
            out.append((a, b, la == lb))
    return out


def agreement(
    pairs: Sequence[tuple[uuid.UUID, uuid.UUID, bool]], annotator_id: uuid.UUID
) -> tuple[Count, float | None]:
    """The annotator's agreement with the others, tested against theirs among themselves.

    Returns the count (p-value of "agrees less than the others do", one-sided) and the
    others' rate (None when the others share no pair).
    """
    mine = [same for a, b, same in pairs if annotator_id in (a, b)]
    others = [same for a, b, same in pairs if annotator_id not in (a, b)]
    reference = sum(others) / len(others) if others else None
    p = None
    if mine and reference is not None:
        p = binomtest(sum(mine), len(mine), reference, alternative="less").pvalue
    return Count(sum(mine), len(mine), p), reference


def side_bias(records: Sequence[AnswerRecord]) -> tuple[int, int, float | None]:
    """(left, right, two-sided binomial p-value of left against 1/2); sides are randomised."""
    left = sum(r.choice is Choice.LEFT for r in records)
    right = sum(r.choice is Choice.RIGHT for r in records)
    p = binomtest(left, left + right, 0.5).pvalue if left + right else None
    return left, right, p


def robust_z(seconds: Sequence[float]) -> list[float]:
    """Modified z-scores of log seconds (median and MAD); all zero when the MAD is zero."""
    logs = [math.log(max(s, MIN_SECONDS)) for s in seconds]
    if not logs:
        return []
    median = statistics.median(logs)
    mad = statistics.median(abs(x - median) for x in logs)
    if mad == 0:
        return [0.0 for _ in logs]
    return [MAD_SCALE * (x - median) / mad for x in logs]


def consistency(
    records: Sequence[AnswerRecord], expected: float, target: Literal["gold", "repeat"]
) -> Count:
    """Gold accuracy (``target="gold"``) or self-agreement (``"repeat"``) and its test.

    The p-value is that of "below ``expected``" (one-sided binomial test).
    """
    hits = n = 0
    by_id = {r.annotation_id: r for r in records}
    for r in records:
        truth = r.gold_label if target == "gold" else _original_label(r, by_id)
        if truth is None or r.label is None:
            continue
        n += 1
        hits += r.label == truth
    p = binomtest(hits, n, expected, alternative="less").pvalue if n else None
    return Count(hits, n, p)


def _original_label(record: AnswerRecord, by_id: dict[uuid.UUID, AnswerRecord]) -> float | None:
    if record.repeat_of is None or record.repeat_of not in by_id:
        return None
    return by_id[record.repeat_of].label
