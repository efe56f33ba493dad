"""Scorers kept in the API process, one per model version, swapped by promotion.

Each request looks up the project's active version and takes that version's scorer from the
cache (loading it on first use). A promotion changes the answer of the look-up: new requests
get the new scorer while requests already running finish with the one they hold, so nothing
is dropped. Language encoders are shared between versions with the same spec. A version's
bootstrap ensemble members are loaded only when a request asks for their spread.
"""

from __future__ import annotations

import threading
import uuid
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path

import torch

from recouple_core.checkpoint import load_checkpoint
from recouple_core.encoders.language import LanguageEncoder, load_language_encoder
from recouple_core.inference import RewardScorer
from server.scoring.batching import MicroBatcher


class ScorerCache:
    """At most ``capacity`` loaded model versions (least recently used evicted).

    ``torch_threads`` sets torch's intra-op threads for the process: a request's forward pass
    is small, and with the default (one thread per core) waking the pool cost more than the
    work (bench/scoring.py, 2 cores: p50 36 ms with 2 threads, 9 ms with 1). Requests run
    concurrently on the server's threads instead. None leaves torch's setting alone.
    """

    def __init__(self, data_dir: Path, capacity: int = 4, torch_threads: int | None = 1) -> None:
        if torch_threads is not None:
            torch.set_num_threads(torch_threads)
        self.data_dir = data_dir
        self.capacity = capacity
        self._scorers: OrderedDict[uuid.UUID, RewardScorer] = OrderedDict()
        self._ensembles: OrderedDict[uuid.UUID, list[RewardScorer]] = OrderedDict()
        self._encoders: dict[str, LanguageEncoder] = {}
        self._lock = threading.Lock()
        self.loads = 0
        self.batcher = MicroBatcher()

    def get(self, version_id: uuid.UUID, checkpoint: str, encoder_spec: str) -> RewardScorer:
        """The scorer of a version, loaded from ``data_dir / checkpoint`` on first use."""
        with self._lock:
            scorer = self._scorers.get(version_id)
            if scorer is not None:
                self._scorers.move_to_end(version_id)
                return scorer
            # Loading under the lock: concurrent first requests load a version once.
            scorer = self._scorers[version_id] = self._load(checkpoint, encoder_spec)
            self.loads += 1
            while len(self._scorers) > self.capacity:
                self._scorers.popitem(last=False)
            return scorer

    def members(
        self, version_id: uuid.UUID, checkpoints: Sequence[str], encoder_spec: str
    ) -> list[RewardScorer]:
        """The scorers of a version's ensemble members (``checkpoints``), loaded on first use.

        Kept apart from :meth:`get`'s scorers (at most ``capacity`` ensembles), so that
        requests that do not ask for the ensemble's spread never load or evict members.
        """
        with self._lock:
            scorers = self._ensembles.get(version_id)
            if scorers is not None:
                self._ensembles.move_to_end(version_id)
                return scorers
            scorers = [self._load(path, encoder_spec) for path in checkpoints]
            self._ensembles[version_id] = scorers
            self.loads += len(scorers)
            while len(self._ensembles) > self.capacity:
                self._ensembles.popitem(last=False)
            return scorers

    def _load(self, checkpoint: str, encoder_spec: str) -> RewardScorer:
        """A scorer of ``data_dir / checkpoint`` with the shared encoder of ``encoder_spec``."""
        ckpt = load_checkpoint(self.data_dir / checkpoint)
        encoder = self._encoders.get(encoder_spec)
        if encoder is None:
            encoder = self._encoders[encoder_spec] = load_language_encoder(encoder_spec)
        return RewardScorer.from_checkpoint(ckpt, encoder)
