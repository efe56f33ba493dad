"""Gold pairs generated from ground-truth returns: segments far apart in return.

A trajectory carries its ground truth as ``meta["rewards"]``, one reward per step. Windows
of the project's segment length are drawn uniformly; each gold pair joins a window from the
top quarter of their returns with one from the bottom quarter (A and B in random order), so
its known answer does not hinge on a small difference.
"""

from __future__ import annotations

import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from sqlalchemy.orm import Session

from server.annotation.repository import ensure_segments
from server.db.models import Project, Query
from server.db.quality_models import GoldPair, GoldSource
from server.errors import Conflict
from server.projects.examples import example_segment_pairs
from server.quality.repository import trajectory_rewards
from server.quality.schemas import GoldGenerate

GOLD_SAMPLER = "gold-returns"
DRAWS_PER_PAIR = 8


@dataclass(frozen=True)
class Window:
    """Steps ``[start, start + length)`` of a trajectory and their ground-truth return."""

    trajectory_id: uuid.UUID
    start: int
    ret: float


def draw_windows(
    rewards: Mapping[uuid.UUID, Sequence[float]], length: int, n: int, rng: np.random.Generator
) -> list[Window]:
    """``n`` uniformly drawn windows of ``length`` steps (none if no trajectory is long enough)."""
    ids = sorted((t for t, r in rewards.items() if len(r) >= length), key=str)
    windows = []
    for _ in range(n if ids else 0):
        traj = ids[int(rng.integers(len(ids)))]
        start = int(rng.integers(0, len(rewards[traj]) - length + 1))
        ret = float(np.sum(rewards[traj][start : start + length]))
        windows.append(Window(traj, start, ret))
    return windows


def separated_pairs(windows: Sequence[Window], n_pairs: int) -> list[tuple[Window, Window]]:
    """Up to ``n_pairs`` (high, low) pairs: top quarter against bottom quarter by return."""
    ranked = sorted(windows, key=lambda w: w.ret)
    quarter = len(ranked) // 4
    low, high = ranked[:quarter], ranked[len(ranked) - quarter :][::-1]
    return [(h, lo) for h, lo in zip(high, low, strict=True) if h.ret > lo.ret][:n_pairs]


def generate_gold(
    session: Session, project: Project, body: GoldGenerate, rng: np.random.Generator
) -> list[GoldPair]:
    """New gold queries from the trajectories' per-step rewards (422 when none has them)."""
    rewards = trajectory_rewards(session, project.id)
    if not rewards:
        raise Conflict("project_id: no trajectory of the project carries per-step meta.rewards")
    length = project.segment_length
    pairs = separated_pairs(
        draw_windows(rewards, length, DRAWS_PER_PAIR * body.n_pairs, rng), body.n_pairs
    )
    shown = example_segment_pairs(session, project.id)
    out = []
    for high, low in pairs:
        a, b = (high, low) if rng.random() < 0.5 else (low, high)
        key_a = (a.trajectory_id, a.start, a.start + length)
        key_b = (b.trajectory_id, b.start, b.start + length)
        ids = ensure_segments(session, {key_a, key_b})
        if {ids[key_a], ids[key_b]} in shown:
            continue  # the guidelines show this pair's answer: it cannot test anyone
        query = Query(
            project_id=project.id,
            segment_a_id=ids[key_a],
            segment_b_id=ids[key_b],
            sampler=GOLD_SAMPLER,
            acquisition_score=None,
            priority=0,
            required_annotations=0,
        )
        session.add(query)
        session.flush()
        gold = GoldPair(
            query_id=query.id, label=1.0 if a is high else 0.0, source=GoldSource.RETURNS
        )
        session.add(gold)
        out.append(gold)
    session.flush()
    return out
