"""The simulators: ManiSkill 3 (:mod:`.maniskill`) and Meta-World 3 (:mod:`.metaworld`).

Each subpackage holds a suite's task specs and texts, rollouts and scripted oracles, the
per-step feature decompositions that the simulated annotators judge by, renderers of stored
states, and the suite builders that turn episodes into preference data. :mod:`.registry` is
the one place that maps a ``suite:task`` simulator name to its tasks and renderer (the
service validates and re-renders with it). The simulators themselves are imported lazily, so
importing these modules needs numpy and torch only.
"""
