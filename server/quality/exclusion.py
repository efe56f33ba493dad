"""Which stored answers the datasets (training snapshot, exports) leave out; all stay stored.

Repeat checks are always left out: each duplicates an earlier answer of the same annotator
on the same pair and counts only in the quality report. With the project's
``exclude_flagged`` setting, so are all labels of the annotators the report flags.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass

from sqlalchemy.orm import Session

from server.db.models import Annotation, Project
from server.quality.repository import quality_settings, repeat_query_ids
from server.quality.service import flagged_annotators


@dataclass(frozen=True)
class LabelFilter:
    """The annotators and the (repeat) queries whose answers a dataset leaves out."""

    excluded_annotators: frozenset[uuid.UUID]
    repeat_queries: frozenset[uuid.UUID]

    def keeps(self, annotation: Annotation) -> bool:
        """Whether the answer enters datasets."""
        return (
            annotation.annotator_id not in self.excluded_annotators
            and annotation.query_id not in self.repeat_queries
        )


def label_filter(session: Session, project: Project, fps: int) -> LabelFilter:
    """The project's filter now (flags computed from its current answers, clips at ``fps``)."""
    settings = quality_settings(session, project.id)
    excluded: set[uuid.UUID] = set()
    if settings is not None and settings.exclude_flagged:
        excluded = flagged_annotators(session, project, fps)
    return LabelFilter(frozenset(excluded), frozenset(repeat_query_ids(session, project.id)))
