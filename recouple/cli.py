"""``recouple``: the single console script.

Each part of the project contributes its sub-commands through a ``register(subparsers)``
function, so the library's commands work without the service's dependencies being imported.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from pathlib import Path

# Modules that add sub-commands. The library's own (train, eval, score, relabel, policy) come
# first, then the experiments' (bench, simulate).
COMMAND_MODULES = (
    "recouple_core.cli",
    "recouple_core.policy.cli",
    "experiments.cli",
    "server.cli",
    "worker.cli",
)
OPTIONAL = {"fastapi", "sqlalchemy", "uvicorn", "alembic", "pydantic_settings", "celery"}


def _prepare_environment() -> None:
    """Offline model loading, headless rendering and the project's software Vulkan driver."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
    os.environ.setdefault("MUJOCO_GL", "egl")
    vendor = Path(__file__).resolve().parent.parent / ".vendor" / "vulkan.env"
    if "VK_ICD_FILENAMES" not in os.environ and vendor.is_file():
        for line in vendor.read_text().splitlines():
            if line.startswith("export ") and "=" in line:
                key, value = line[len("export ") :].split("=", 1)
                os.environ.setdefault(key.strip(), value.strip().strip('"'))


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser, with every available sub-command registered."""
    parser = argparse.ArgumentParser(
        prog="recouple",
        description="ReCouPLe Studio: reward learning from preferences with rationales.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            # The service's commands need the [server] extra; the library's work without it.
            if exc.name is None or not (name.startswith(exc.name) or exc.name in OPTIONAL):
                raise
            continue
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen sub-command; returns the exit status."""
    _prepare_environment()
    args = build_parser().parse_args(argv)
    return int(args.handler(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
