"""``pack``: a kit of already-built tables (pair sets, embeddings, ``kit.json``) and its loading."""

from __future__ import annotations

import hashlib
import json
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from experiments.paper.tables import BUDGETS, TABLES, Experiment, TableContext, pairs_line
from recouple_core.dataset import ARRAY_KEYS, PreferenceData
from recouple_core.encoders.language import LanguageEncoder, save_embeddings
from recouple_core.simulators.provenance import installed_versions

KIT_FILE = "kit.json"
EMBEDDINGS = "embeddings.npz"
FORMAT = 1
VERSIONED = ("numpy", "torch", "transformers", "mani-skill", "metaworld", "recouple")


def _digest(data: PreferenceData) -> str:
    """A content digest of a pair set (observations, actions, labels, tasks, rationales)."""
    h = hashlib.sha256()
    for key in ARRAY_KEYS:
        arr = np.ascontiguousarray(np.asarray(getattr(data, key)))
        h.update(f"{key}{arr.dtype}{arr.shape}".encode())
        h.update(arr.tobytes())
    for arr in (data.label, data.task_id):
        h.update(np.ascontiguousarray(arr).tobytes())
    for texts in (data.task_texts, data.task_names, data.rationale):
        h.update("\x00".join(str(t) for t in texts).encode() + b"\x01")
    return h.hexdigest()[:16]


def _job_kind(data: PreferenceData, overrides: Mapping[str, Any]) -> str:
    """Jobs of one kind train at one rate: segment shape, batch size and precision."""
    batch = overrides.get("batch_size", 256)
    precision = overrides.get("precision", "fp32")
    shape = "×".join(str(s) for s in data.obs_shape)
    return f"T={data.segment_length} obs={shape} batch={batch} {precision}"


def _versions() -> dict[str, str]:
    return {"python": sys.version.split()[0], **installed_versions(VERSIONED)}


@dataclass
class _PairStore:
    """Writes each distinct pair set of a kit once and collects the texts to embed."""

    out_dir: Path
    texts: set[str] = field(default_factory=set)
    stored: dict[int, str] = field(default_factory=dict)

    def store(self, data: PreferenceData) -> str:
        """The kit-relative file of ``data``, written on its first use."""
        if id(data) not in self.stored:
            name = f"data/{_digest(data)}.npz"
            if not (self.out_dir / name).is_file():
                tmp = self.out_dir / f"{name}.part"
                data.save(tmp)
                tmp.rename(self.out_dir / name)
            self.texts.update(data.task_texts)
            self.texts.update(str(r) for r in data.rationale if r)
            self.stored[id(data)] = name
        return self.stored[id(data)]

    def experiment(self, e: Experiment) -> dict[str, Any]:
        """``kit.json``'s entry of one experiment, its pair sets stored."""
        return {
            "setting": e.setting,
            "methods": list(e.methods),
            "max_updates": e.max_updates,
            "overrides": dict(e.overrides),
            "notes": list(e.notes),
            "kind": _job_kind(e.train, e.overrides),
            "n_tasks": len(e.train.task_names),
            "train": self.store(e.train),
            "splits": {k: self.store(v) for k, v in e.splits.items()},
        }


def pack_experiments(
    tables: Mapping[str, Sequence[Experiment]],
    out_dir: Path,
    encoder: LanguageEncoder,
    *,
    profile: str,
    budget: str,
    data_seconds: Mapping[str, float] | None = None,
) -> dict[str, Any]:
    """Write the kit of already-built ``tables`` into ``out_dir``; returns ``kit.json``'s content.

    Args:
        tables: Table name → its experiments (as the ``TABLES`` builders yield them).
        out_dir: The kit directory (created).
        encoder: The language encoder whose embeddings the kit carries.
        profile: The data and budget profile's name, for the reports.
        budget: The profile's budget description, for the reports.
        data_seconds: Seconds spent building each table's data, for the reports.
    """
    (out_dir / "data").mkdir(parents=True, exist_ok=True)
    pairs = _PairStore(out_dir)
    entries = {
        name: {
            "pairs": pairs_line(experiments),
            "data_seconds": float((data_seconds or {}).get(name, 0.0)),
            "experiments": [pairs.experiment(e) for e in experiments],
        }
        for name, experiments in tables.items()
    }
    save_embeddings(out_dir / EMBEDDINGS, encoder, sorted(pairs.texts))
    kit = {
        "format": FORMAT,
        "profile": profile,
        "budget": budget,
        "encoder": encoder.spec,
        "data_seed": 0,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "versions": _versions(),
        "tables": entries,
    }
    kit["bytes"] = sum(p.stat().st_size for p in out_dir.rglob("*.npz"))
    (out_dir / KIT_FILE).write_text(json.dumps(kit, indent=1, default=list))
    return kit


def pack_kit(
    tables: Sequence[str],
    out_dir: Path,
    encoder: LanguageEncoder,
    *,
    profile: str = "paper",
    cache_dir: Path = Path(".recouple/benchmarks"),
    progress: bool = True,
) -> dict[str, Any]:
    """Build ``tables``' data as ``recouple bench paper --profile PROFILE`` does, and pack it.

    Args:
        tables: Names of tables in ``TABLES``, in the order the plan takes them.
        out_dir: The kit directory (created).
        encoder: The language encoder whose embeddings the kit carries.
        profile: The data and budget profile (a key of ``BUDGETS``).
        cache_dir: Where the simulators' trajectories are cached.
        progress: Show the data builders' progress bars.

    Returns:
        ``kit.json``'s content.

    Raises:
        ValueError: A table is not in ``TABLES``.
    """
    unknown = [t for t in tables if t not in TABLES]
    if unknown:
        raise ValueError(f"unknown table {unknown[0]!r}; known: {', '.join(TABLES)}")
    ctx = TableContext(cache_dir, profile, BUDGETS[profile], progress)
    built: dict[str, list[Experiment]] = {}
    seconds: dict[str, float] = {}
    for name in tables:
        start = time.perf_counter()
        built[name] = list(TABLES[name](ctx))
        seconds[name] = time.perf_counter() - start
    return pack_experiments(
        built,
        out_dir,
        encoder,
        profile=profile,
        budget=BUDGETS[profile].description,
        data_seconds=seconds,
    )


def load_kit(kit_dir: Path) -> dict[str, Any]:
    """``kit.json`` of a kit directory, checked for its format and files.

    Args:
        kit_dir: A directory written by :func:`pack_kit`.

    Returns:
        ``kit.json``'s content.

    Raises:
        ValueError: No ``kit.json``, another format, or a file it names is missing.
    """
    path = kit_dir / KIT_FILE
    if not path.is_file():
        raise ValueError(f"{kit_dir}: not a device kit (no {KIT_FILE}); make one with `pack`")
    kit: dict[str, Any] = json.loads(path.read_text())
    if kit.get("format") != FORMAT:
        raise ValueError(f"{path}: kit format {kit.get('format')!r}, expected {FORMAT}")
    files = {
        f
        for t in kit["tables"].values()
        for e in t["experiments"]
        for f in (e["train"], *e["splits"].values())
    }
    missing = sorted(f for f in (*files, EMBEDDINGS) if not (kit_dir / f).is_file())
    if missing:
        raise ValueError(f"{kit_dir}: kit file {missing[0]} is missing")
    return kit
