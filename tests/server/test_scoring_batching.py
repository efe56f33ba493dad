"""Micro-batching: concurrent jobs share forward passes and get their own rows back."""

from __future__ import annotations

import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from recouple_core.encoders.language import HashingEncoder
from recouple_core.encoders.trajectory import StateEncoder
from recouple_core.inference import RewardScorer, ScoreResult
from recouple_core.reward.model import RewardModel
from server.scoring.batching import MicroBatcher


class SlowScorer(RewardScorer):
    """A scorer whose passes wait on a gate, so jobs pile up behind the first."""

    def __init__(self, gate: threading.Event) -> None:
        encoder = HashingEncoder(dim=8)
        super().__init__(RewardModel(StateEncoder(4, 2, 8, (16,))), encoder)
        self.gate = gate
        self.sizes: list[int] = []

    def score(
        self,
        obs: np.ndarray,
        act: np.ndarray,
        task_text: str | Sequence[str],
        rationale: str | Sequence[str] | None = None,
    ) -> ScoreResult:
        self.gate.wait()
        self.sizes.append(len(obs))
        return super().score(obs, act, task_text, rationale)


def test_concurrent_jobs_share_a_pass_and_get_their_own_rows(rng: np.random.Generator) -> None:
    gate = threading.Event()
    scorer, batcher = SlowScorer(gate), MicroBatcher()
    jobs = [(rng.normal(size=(n, 5, 4)), rng.normal(size=(n, 5, 2))) for n in (1, 2, 1, 3)]
    with ThreadPoolExecutor(len(jobs)) as pool:
        futures = [pool.submit(batcher.score, scorer, o, a, ["t"] * len(o), None) for o, a in jobs]
        while len(batcher._lines) == 0 or sum(len(x.waiting) for x in batcher._lines.values()) < 3:
            threading.Event().wait(0.01)  # the first runs (held at the gate), three wait
        gate.set()
        results = [f.result() for f in futures]
    assert sorted(scorer.sizes) == [1, 6] and batcher.passes == 2
    alone = RewardScorer(scorer.model, scorer.encoder)
    for (obs, act), result in zip(jobs, results, strict=True):
        expected = alone.score(obs, act, "t")
        np.testing.assert_allclose(result.step_rewards, expected.step_rewards, rtol=1e-5, atol=1e-6)
        assert result.step_rewards.shape == (len(obs), 5) and result.aligned is None


def test_a_failing_pass_fails_every_job_in_it(rng: np.random.Generator) -> None:
    gate = threading.Event()
    gate.set()
    scorer, batcher = SlowScorer(gate), MicroBatcher()
    with pytest.raises(ValueError):
        batcher.score(scorer, rng.normal(size=(1, 5, 3)), rng.normal(size=(1, 5, 2)), ["t"], None)
    ok = batcher.score(scorer, rng.normal(size=(1, 5, 4)), rng.normal(size=(1, 5, 2)), ["t"], None)
    assert ok.step_rewards.shape == (1, 5)  # the line is free again
