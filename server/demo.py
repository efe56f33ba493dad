"""The demo project: Meta-World push episodes at several noise levels, rendered, paired."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from server.annotation.repository import query_count
from server.annotation.schemas import PairsCreate
from server.annotation.service import make_pairs
from server.config import Settings
from server.db.models import Project, Role
from server.db.session import unit_of_work
from server.jobs import JobDispatcher
from server.projects.repository import annotator_by_token_hash, project_by_name
from server.projects.schemas import ProjectCreate
from server.projects.service import create_annotator, create_project
from server.security import hash_token
from server.trajectories.arrays import TrajectoryArrays
from server.trajectories.service import requeue_stale_renders, store_trajectories

DEMO_NAME = "Meta-World push (demo)"
DEMO_TASK = "push"
SEGMENT_LENGTH = 40
MAX_STEPS = 120
# (policy, action-noise std, seed): from clean expert pushes to flailing random arms.
EPISODES = (
    ("expert", 0.0, 0),
    ("expert", 0.0, 1),
    ("expert", 0.2, 2),
    ("expert", 0.5, 3),
    ("expert", 1.0, 4),
    ("expert", 2.0, 5),
    ("random", 0.0, 6),
)
N_PAIRS = 40


@dataclass(frozen=True)
class DemoInfo:
    """What the person who started the demo needs."""

    project_id: str
    annotator_token: str
    admin_token: str


def collect_demo_episodes() -> list[TrajectoryArrays]:
    """Roll out the demo episodes (needs Meta-World), keeping simulator states for rendering."""
    from recouple_core.simulators.metaworld import collect_episode

    out = []
    for policy, noise, seed in EPISODES:
        ep = collect_episode(
            DEMO_TASK,
            policy=policy,
            noise=noise,
            seed=seed,
            record_states=True,
            max_steps=MAX_STEPS,
        )
        if len(ep) < SEGMENT_LENGTH:
            continue
        meta = {
            "policy": policy,
            "noise": noise,
            "seed": seed,
            "success": bool(ep.success),
            "return": float(np.sum(ep.rewards)),
        }
        out.append(
            TrajectoryArrays(
                obs=ep.obs.astype(np.float32),
                actions=ep.actions.astype(np.float32),
                states=ep.states.astype(np.float64),
                source=f"metaworld:{DEMO_TASK}:{policy}:noise={noise}:seed={seed}",
                meta=meta,
            )
        )
    return out


def _create_demo_project(session: Session, settings: Settings) -> Project:
    from recouple_core.simulators.metaworld import task_spec

    project = create_project(
        session,
        ProjectCreate(
            name=DEMO_NAME,
            task_text=task_spec(DEMO_TASK).text,
            observation_shape=[39],
            action_dim=4,
            segment_length=SEGMENT_LENGTH,
            simulator=f"metaworld:{DEMO_TASK}",
        ),
    )
    store_trajectories(session, settings, project, collect_demo_episodes())
    make_pairs(session, project, PairsCreate(n_pairs=N_PAIRS, seed=0))
    return project


def _token(session: Session, path: Path, name: str, role: Role, project: Project | None) -> str:
    """Reuse the token saved under the data folder if it is still valid, else make one."""
    if path.is_file():
        token = path.read_text().strip()
        digest = hash_token(token)
        if annotator_by_token_hash(session, digest) is not None:
            return token
    _, token = create_annotator(session, name, role, project.id if project else None)
    path.write_text(token + "\n")
    os.chmod(path, 0o600)
    return token


def seed_demo(
    factory: sessionmaker[Session], dispatcher: JobDispatcher, settings: Settings
) -> DemoInfo:
    """Create the demo project once (renders are queued), and the demo tokens."""
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    with unit_of_work(factory, dispatcher) as session:
        project = project_by_name(session, DEMO_NAME)
        if project is None:
            project = _create_demo_project(session, settings)
        else:  # videos rendered before a change of render size (or fps) are made again
            requeue_stale_renders(session, project, settings.video_fps)
        admin = _token(session, settings.data_dir / "admin_token", "admin", Role.ADMIN, None)
        annotator = _token(
            session, settings.data_dir / "demo_token", "demo annotator", Role.ANNOTATOR, project
        )
        if not query_count(session, project.id):
            make_pairs(session, project, PairsCreate(n_pairs=N_PAIRS, seed=0))
        info = DemoInfo(str(project.id), annotator, admin)
    return info
