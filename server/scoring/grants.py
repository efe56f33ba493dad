"""What a scoring key may do, kept in the API process for a bounded time.

A ``/score`` request needs its key's project and that project's active model version: three
queries when read from the database. A grant holds both for ``ttl`` seconds after it was
read, so a burst of requests from a rollout loop costs no database round trip. The price is
staleness, bounded by ``ttl``: a promotion, a roll-back or a deleted key or token is seen by
every API process (each has its own grants) at most ``ttl`` seconds later. Refusals are never
kept: a new key or a first model works at once.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

from server.db.models import Project
from server.db.training_models import ModelVersion


@dataclass(frozen=True)
class Grant:
    """A key's project (a detached, read-only row) and its active version when read."""

    project: Project
    version: ModelVersion
    expires: float


class GrantCache:
    """Grants by (token digest, project id), at most ``capacity`` (least recently used go)."""

    def __init__(
        self, ttl: float, capacity: int = 1024, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.ttl = ttl
        self.capacity = capacity
        self._clock = clock
        self._grants: OrderedDict[tuple[str, uuid.UUID], Grant] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, digest: str, project_id: uuid.UUID) -> Grant | None:
        """The grant, unless it is missing or older than ``ttl``."""
        key = (digest, project_id)
        with self._lock:
            grant = self._grants.get(key)
            if grant is None:
                return None
            if grant.expires <= self._clock():
                del self._grants[key]
                return None
            self._grants.move_to_end(key)
            return grant

    def put(self, digest: str, project: Project, version: ModelVersion) -> Grant:
        """Keep what was just read from the database for ``ttl`` seconds."""
        grant = Grant(project, version, self._clock() + self.ttl)
        if self.ttl <= 0:
            return grant
        with self._lock:
            self._grants[(digest, project.id)] = grant
            self._grants.move_to_end((digest, project.id))
            while len(self._grants) > self.capacity:
                self._grants.popitem(last=False)
        return grant
