"""The Meta-World suite (BENCHMARKS.md §2): tasks, feature decomposition, rollouts and pairs."""

from recouple_core.benchmarks.metaworld.episode import (
    POLICIES,
    EnvPool,
    Episode,
    collect_episode,
    render_states,
)
from recouple_core.benchmarks.metaworld.tasks import (
    NOVEL_TASK,
    RATIONALE_TEXTS,
    TASKS,
    TRAIN_TASKS,
    TaskSpec,
    step_features,
    task_spec,
)

__all__ = [
    "NOVEL_TASK",
    "POLICIES",
    "RATIONALE_TEXTS",
    "TASKS",
    "TRAIN_TASKS",
    "EnvPool",
    "Episode",
    "TaskSpec",
    "collect_episode",
    "render_states",
    "step_features",
    "task_spec",
]
