"""ORM models of annotator quality checks: project settings, gold pairs, repeats.

Check queries (a generated gold pair, every repeat) have ``required_annotations = 0``: the
regular queue only serves queries with room left, so they reach annotators solely through the
check draw in :mod:`server.quality.checks`, and look like any other served query.
"""

from __future__ import annotations

import enum
import uuid

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from server.db.base import Base, TimestampMixin

DEFAULT_CHECK_RATE = 0.05


class GoldSource(enum.StrEnum):
    """Where a gold pair's known answer came from."""

    ADMIN = "admin"
    RETURNS = "returns"


class ProjectQuality(Base):
    """Per-project quality settings: check rates and whether flagged labels are left out."""

    __tablename__ = "project_quality"

    project_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("projects.id", ondelete="CASCADE"), primary_key=True
    )
    gold_rate: Mapped[float] = mapped_column(sa.Float, nullable=False)
    repeat_rate: Mapped[float] = mapped_column(sa.Float, nullable=False)
    exclude_flagged: Mapped[bool] = mapped_column(sa.Boolean, nullable=False)


class GoldPair(TimestampMixin, Base):
    """A query with a known answer: ``label`` 1 when A is better, 0 when B is, 0.5 equal."""

    __tablename__ = "gold_pairs"

    query_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("queries.id", ondelete="CASCADE"), primary_key=True
    )
    label: Mapped[float] = mapped_column(sa.Float, nullable=False)
    source: Mapped[GoldSource] = mapped_column(
        sa.Enum(GoldSource, name="gold_source", values_callable=lambda e: [m.value for m in e]),
        nullable=False,
    )


class RepeatCheck(TimestampMixin, Base):
    """A query that serves an earlier answer's pair again to its annotator, sides swapped."""

    __tablename__ = "repeat_checks"

    query_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("queries.id", ondelete="CASCADE"), primary_key=True
    )
    original_id: Mapped[uuid.UUID] = mapped_column(
        sa.ForeignKey("annotations.id", ondelete="CASCADE"), nullable=False, unique=True
    )
