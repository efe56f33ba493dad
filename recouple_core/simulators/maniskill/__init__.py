"""ManiSkill two-cube benchmark (docs/benchmarks.md §1): tasks, scripted oracles, preference data.

Importing this package needs numpy and torch only; ManiSkill is imported (and the
``MS-<Task>-<Target>[-OOD]-v1`` environments registered) by :func:`make_env`.
"""

from recouple_core.simulators.maniskill.oracles import (
    ScriptedOracle,
    make_env,
    measure_oracle_success,
    rollout,
)
from recouple_core.simulators.maniskill.render import render_states
from recouple_core.simulators.maniskill.suite import (
    TASKS,
    ManiSkillSuite,
    build_maniskill_suite,
    default_annotator,
    make_pairs,
)
from recouple_core.simulators.maniskill.texts import PARAPHRASES, RATIONALE, TASK_TEXTS

__all__ = [
    "PARAPHRASES",
    "RATIONALE",
    "TASKS",
    "TASK_TEXTS",
    "ManiSkillSuite",
    "ScriptedOracle",
    "build_maniskill_suite",
    "default_annotator",
    "make_env",
    "make_pairs",
    "measure_oracle_success",
    "render_states",
    "rollout",
]
