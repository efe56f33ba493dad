"""What tests that talk to real services (PostgreSQL, Redis) need from the environment."""

from __future__ import annotations

import os

import pytest


def require_env(*names: str) -> list[str]:
    """The values of environment variables a test needs (a PostgreSQL or Redis URL).

    A bare ``pytest`` on a machine without them skips the test, naming what is missing; under
    CI (``CI`` set) or ``scripts/test.sh``, which start the services and set them, a missing one
    fails the test instead, so a lost set-up step can never hide behind a skip.
    """
    missing = [n for n in names if not os.environ.get(n)]
    if missing:
        message = f"{', '.join(missing)} not set (scripts/test.sh starts the services and sets it)"
        if os.environ.get("CI") or os.environ.get("RECOUPLE_TESTS_REQUIRE_SERVICES"):
            pytest.fail(message)
        pytest.skip(message)
    return [os.environ[n] for n in names]
