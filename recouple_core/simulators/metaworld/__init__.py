"""The Meta-World suite (docs/benchmarks.md §2): tasks, feature decomposition, rollouts and pairs.

Modules: ``tasks`` (task table, rationale texts, per-step features of the v2 reward),
``episode`` (rollouts and re-rendering), ``collection`` (parallel, seeded collection),
``store`` (episodes on disk), ``pairs`` (labelled pairs and play segments) and ``suite``
(the cached builder).
"""

from recouple_core.simulators.metaworld.collection import NOISE_LEVELS, TrajectoryCounts
from recouple_core.simulators.metaworld.episode import (
    POLICIES,
    EnvPool,
    Episode,
    collect_episode,
    render_states,
)
from recouple_core.simulators.metaworld.pairs import PlaySegments
from recouple_core.simulators.metaworld.suite import (
    PROFILES,
    MetaWorldSuite,
    SuiteProfile,
    build_metaworld_suite,
    default_annotator,
)
from recouple_core.simulators.metaworld.tasks import (
    NOVEL_TASK,
    RATIONALE_TEXTS,
    TASKS,
    TRAIN_TASKS,
    TaskSpec,
    step_features,
    task_spec,
)

__all__ = [
    "NOISE_LEVELS",
    "NOVEL_TASK",
    "POLICIES",
    "PROFILES",
    "RATIONALE_TEXTS",
    "TASKS",
    "TRAIN_TASKS",
    "EnvPool",
    "Episode",
    "MetaWorldSuite",
    "PlaySegments",
    "SuiteProfile",
    "TaskSpec",
    "TrajectoryCounts",
    "build_metaworld_suite",
    "collect_episode",
    "default_annotator",
    "render_states",
    "step_features",
    "task_spec",
]
