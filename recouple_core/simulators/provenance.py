"""Installed package versions, recorded with collected data and packed kits."""

from __future__ import annotations

from collections.abc import Sequence
from importlib import metadata


def installed_versions(names: Sequence[str]) -> dict[str, str]:
    """``{name: version}`` of each distribution in ``names``, ``"absent"`` where not installed."""
    versions = {}
    for name in names:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "absent"
    return versions
