"""The experiments: the paper's tables, the confound suite, their reports, the GPU device kit and
the HTTP simulation of annotators with its batch reference.

They use the library (:mod:`recouple_core`, its simulators in :mod:`recouple_core.simulators`) and
talk to the service over HTTP only. The product (:mod:`server`, :mod:`worker`) never imports
them: an import-linter contract in ``pyproject.toml`` checks it. Their commands are
``recouple bench ...`` and ``recouple simulate`` (:mod:`experiments.cli`).
"""
