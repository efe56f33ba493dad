"""The preference-pair dataset: in-memory form, validation and the ``.npz`` file format.

A dataset holds N pairs of trajectory segments (A, B) of a common length T, the label, the task
each pair belongs to and an optional free-text rationale. ``label = 1`` means A ≻ B, ``0`` means
B ≻ A and ``0.5`` means "equal" (docs/method.md, "Notation"). An empty rationale means "no reason
given"; such pairs take the plain Bradley-Terry loss (docs/method.md §4).

File format (``numpy.savez_compressed``, loaded with ``allow_pickle=False``):

=============  ==========================  ===============================================
key            dtype / shape               meaning
=============  ==========================  ===============================================
obs_a, obs_b   float32 (N, T, O) or        state vectors, or RGB frames (uint8)
               uint8 (N, T, H, W, 3)
act_a, act_b   float32 (N, T, A)           actions
label          float32 (N,)                1, 0 or 0.5
task_id        int64 (N,)                  index into ``task_texts``
task_texts     str (K,)                    the task's instruction, embedded by the LM
task_names     str (K,)                    short names used in tables (optional)
rationale      str (N,)                    rationale text, "" when none (optional)
meta           str ()                      JSON object: provenance (optional)
=============  ==========================  ===============================================

Observations held as a :class:`~recouple_core.segments.SegmentArray` (frames stored once,
segments as indices into them) are saved without expanding them: ``obs_a`` and ``obs_b`` are
replaced by ``obs_frames_0`` .. ``obs_frames_{K-1}`` (the flat (F_k, *item) sources, shared by
both sides), ``obs_a_segments`` and ``obs_b_segments`` (int64 (N, 2): source, offset) and
``obs_length`` (int64 (): T); loading gives the same lazy arrays back.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from recouple_core.files import save_npz
from recouple_core.segments import SegmentArray

FORMAT_VERSION = 1
ARRAY_KEYS = ("obs_a", "act_a", "obs_b", "act_b")
VALID_LABELS = (0.0, 0.5, 1.0)


class DatasetError(ValueError):
    """A dataset file or array is malformed; the message names the pair and the field."""


@dataclass(frozen=True)
class PreferenceData:
    """N labelled pairs of segments, validated on construction.

    Args:
        obs_a: Observations of segment A, shape (N, T, O) float32 or (N, T, H, W, 3) uint8,
            dense or a :class:`~recouple_core.segments.SegmentArray` (frames held once).
        act_a: Actions of segment A, shape (N, T, A).
        obs_b: Observations of segment B, same shape as ``obs_a``.
        act_b: Actions of segment B, same shape as ``act_a``.
        label: (N,) in {0, 0.5, 1}; 1 means A is preferred.
        task_id: (N,) integer index into ``task_texts``.
        task_texts: One instruction per task.
        rationale: (N,) strings, "" where the annotator gave none.
        task_names: Short task names for tables; defaults to ``task0``, ``task1``, ...
        meta: Free-form provenance (seed, source, package versions).

    Raises:
        DatasetError: On a wrong shape or dtype, NaN/Inf, a label outside {0, 0.5, 1} or a task
            id out of range, naming the first offending pair and field.
    """

    obs_a: np.ndarray | SegmentArray
    act_a: np.ndarray
    obs_b: np.ndarray | SegmentArray
    act_b: np.ndarray
    label: np.ndarray
    task_id: np.ndarray
    task_texts: tuple[str, ...]
    rationale: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=str))
    task_names: tuple[str, ...] = ()
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.label)
        set_ = object.__setattr__
        set_(self, "task_texts", tuple(str(t) for t in self.task_texts))
        if not self.task_names:
            set_(self, "task_names", tuple(f"task{i}" for i in range(len(self.task_texts))))
        set_(self, "task_names", tuple(str(t) for t in self.task_names))
        if len(self.rationale) == 0 and n > 0:
            set_(self, "rationale", np.full(n, "", dtype="<U1"))
        set_(self, "rationale", np.asarray(self.rationale, dtype=str))
        set_(self, "label", _as_float(self.label, "label"))
        set_(self, "task_id", _as_int(self.task_id, "task_id"))
        for key in ARRAY_KEYS:
            arr = getattr(self, key)
            lazy_ok = key.startswith("obs") and isinstance(arr, SegmentArray)
            if not (isinstance(arr, np.ndarray) or lazy_ok):
                raise DatasetError(f"field {key}: expected an array, got {type(arr).__name__}")
            if lazy_ok:
                if arr.dtype not in (np.uint8, np.float32):
                    raise DatasetError(f"field {key}: stored segments must be uint8 or float32")
            elif key.startswith("act") or (arr.ndim == 3 and arr.dtype.kind in "fiu"):
                set_(self, key, _as_float(arr, key))
        _validate(self)

    # Shapes -----------------------------------------------------------------------------------
    @property
    def n_pairs(self) -> int:
        """Number of pairs N."""
        return len(self.label)

    @property
    def segment_length(self) -> int:
        """Steps per segment T."""
        return int(self.obs_a.shape[1])

    @property
    def obs_shape(self) -> tuple[int, ...]:
        """Shape of one observation: (O,) for states, (H, W, 3) for images."""
        return tuple(int(s) for s in self.obs_a.shape[2:])

    @property
    def act_dim(self) -> int:
        """Action width A."""
        return int(self.act_a.shape[2])

    @property
    def stores_segments(self) -> bool:
        """True when the observations are indices into frames held once (SegmentArray)."""
        return isinstance(self.obs_a, SegmentArray)

    @property
    def is_image(self) -> bool:
        """True when observations are RGB frames."""
        return self.obs_a.ndim == 5

    @property
    def has_rationale(self) -> np.ndarray:
        """(N,) bool mask of the pairs that carry a non-empty rationale."""
        return np.char.str_len(self.rationale) > 0

    # Transformations --------------------------------------------------------------------------
    def subset(self, index: np.ndarray | Sequence[int]) -> PreferenceData:
        """The pairs at ``index`` (an integer array or a boolean mask), same task table."""
        idx = np.asarray(index)
        return PreferenceData(
            obs_a=self.obs_a[idx],
            act_a=self.act_a[idx],
            obs_b=self.obs_b[idx],
            act_b=self.act_b[idx],
            label=self.label[idx],
            task_id=self.task_id[idx],
            task_texts=self.task_texts,
            rationale=self.rationale[idx],
            task_names=self.task_names,
            meta=dict(self.meta),
        )

    def select_tasks(self, names: Sequence[str]) -> PreferenceData:
        """The pairs of the tasks called ``names``, with the task table reduced to them.

        Raises:
            DatasetError: If a name is not one of the dataset's tasks.
        """
        missing = [n for n in names if n not in self.task_names]
        if missing:
            raise DatasetError(f"field task_names: no task called {', '.join(missing)}")
        old = [self.task_names.index(n) for n in names]
        remap = np.full(len(self.task_names), -1, np.int64)
        remap[old] = np.arange(len(old))
        sub = self.subset(np.flatnonzero(np.isin(self.task_id, old)))
        return PreferenceData(
            **{
                **sub._fields(),
                "task_id": remap[sub.task_id],
                "task_texts": tuple(self.task_texts[i] for i in old),
                "task_names": tuple(names),
            }
        )

    def with_rationales(self, rationale: np.ndarray | Sequence[str]) -> PreferenceData:
        """A copy whose rationale column is replaced (e.g. sparse or paraphrased reasons)."""
        return PreferenceData(
            **{
                **self._fields(),
                "rationale": np.asarray(rationale, dtype=str),
            }
        )

    def _fields(self) -> dict[str, Any]:
        return {
            "obs_a": self.obs_a,
            "act_a": self.act_a,
            "obs_b": self.obs_b,
            "act_b": self.act_b,
            "label": self.label,
            "task_id": self.task_id,
            "task_texts": self.task_texts,
            "rationale": self.rationale,
            "task_names": self.task_names,
            "meta": dict(self.meta),
        }

    # Files ------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the dataset as a compressed ``.npz`` file, whole (:mod:`recouple_core.files`),
        and return its path."""
        meta = {"format_version": FORMAT_VERSION, **dict(self.meta)}
        return save_npz(
            path,
            **_observation_arrays(self.obs_a, self.obs_b),
            act_a=self.act_a,
            act_b=self.act_b,
            label=self.label,
            task_id=self.task_id,
            task_texts=np.asarray(self.task_texts, dtype=str),
            task_names=np.asarray(self.task_names, dtype=str),
            rationale=self.rationale,
            meta=np.asarray(json.dumps(meta, default=str)),
        )


def load_preferences(path: str | Path) -> PreferenceData:
    """Read and validate a dataset file written by :meth:`PreferenceData.save`.

    Args:
        path: An ``.npz`` file.

    Returns:
        The validated dataset.

    Raises:
        DatasetError: If the file is missing, not an npz archive, lacks a required key, or any
            array is malformed (the message names the pair and the field).
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such file")
    try:
        archive = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: not a readable .npz archive ({exc})") from exc
    with archive:
        keys = set(archive.files)
        stored = "obs_a_segments" in keys
        obs_keys = ("obs_a_segments", "obs_b_segments") if stored else ("obs_a", "obs_b")
        required = {*obs_keys, "act_a", "act_b", "label", "task_id", "task_texts"}
        missing = sorted(required - keys)
        if missing:
            raise DatasetError(f"{path}: missing field(s) {', '.join(missing)}")
        try:
            arrays = {k: archive[k] for k in keys}
        except ValueError as exc:
            raise DatasetError(f"{path}: {exc} (object arrays are not allowed)") from exc
    meta: dict[str, Any] = {}
    if "meta" in arrays:
        try:
            meta = json.loads(str(arrays["meta"]))
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{path}: field meta: not JSON ({exc})") from exc
    try:
        obs_a, obs_b = _read_observations(arrays)
        return PreferenceData(
            obs_a=obs_a,
            act_a=arrays["act_a"],
            obs_b=obs_b,
            act_b=arrays["act_b"],
            label=arrays["label"],
            task_id=arrays["task_id"],
            task_texts=tuple(arrays["task_texts"].tolist()),
            rationale=arrays.get("rationale", np.zeros(0, dtype=str)),
            task_names=tuple(arrays["task_names"].tolist()) if "task_names" in arrays else (),
            meta=meta,
        )
    except DatasetError as exc:
        raise DatasetError(f"{path}: {exc}") from exc


def concat_preferences(datasets: Sequence[PreferenceData]) -> PreferenceData:
    """Concatenate datasets, merging their task tables by task text.

    Raises:
        DatasetError: If the datasets disagree on observation shape, action width or T.
    """
    if not datasets:
        raise DatasetError("concat_preferences: no datasets given")
    first = datasets[0]
    texts: list[str] = []
    names: list[str] = []
    parts: dict[str, list[np.ndarray]] = {k: [] for k in (*ARRAY_KEYS, "label", "rationale")}
    task_ids: list[np.ndarray] = []
    for i, data in enumerate(datasets):
        if data.obs_a.shape[1:] != first.obs_a.shape[1:] or data.act_dim != first.act_dim:
            raise DatasetError(
                f"dataset {i}: segments {data.obs_a.shape[1:]} / action {data.act_dim} differ "
                f"from dataset 0's {first.obs_a.shape[1:]} / {first.act_dim}"
            )
        remap = np.empty(len(data.task_texts), dtype=np.int64)
        for j, (text, name) in enumerate(zip(data.task_texts, data.task_names, strict=True)):
            if text not in texts:
                texts.append(text)
                names.append(name)
            remap[j] = texts.index(text)
        task_ids.append(remap[data.task_id])
        for key in parts:
            parts[key].append(getattr(data, key))
    return PreferenceData(
        **{k: _concat(v) for k, v in parts.items()},
        task_id=np.concatenate(task_ids),
        task_texts=tuple(texts),
        task_names=tuple(names),
        meta={"concatenated": [dict(d.meta) for d in datasets]},
    )


def _concat(arrays: list[Any]) -> Any:
    """``np.concatenate``, or :meth:`SegmentArray.concat` where any part stores segments."""
    if any(isinstance(a, SegmentArray) for a in arrays):
        return SegmentArray.concat(arrays)
    return np.concatenate(arrays)


def _observation_arrays(obs_a: Any, obs_b: Any) -> dict[str, Any]:
    """The file's observation keys: dense ``obs_a``/``obs_b``, or the frames once + indices."""
    if not isinstance(obs_a, SegmentArray):
        return {"obs_a": obs_a, "obs_b": obs_b}
    both = SegmentArray.concat([obs_a, obs_b])
    index = np.stack([both.source, both.offset], axis=1)
    n = len(obs_a)
    return {
        **{f"obs_frames_{k}": src for k, src in enumerate(both.sources)},
        "obs_a_segments": index[:n],
        "obs_b_segments": index[n:],
        "obs_length": np.asarray(both.length, dtype=np.int64),
    }


def _read_observations(arrays: Mapping[str, np.ndarray]) -> tuple[Any, Any]:
    """``obs_a``, ``obs_b`` from a file's arrays, rebuilding stored segments where present."""
    if "obs_a_segments" not in arrays:
        return arrays["obs_a"], arrays["obs_b"]
    names = [f"obs_frames_{k}" for k in range(sum(k.startswith("obs_frames_") for k in arrays))]
    if not names or any(k not in arrays for k in names) or "obs_length" not in arrays:
        raise DatasetError("field obs_frames: stored segments need obs_frames_0.. and obs_length")
    sources = [arrays[k] for k in names]
    out = []
    for key in ("obs_a_segments", "obs_b_segments"):
        index = np.asarray(arrays[key])
        if index.ndim != 2 or index.shape[1] != 2 or index.dtype.kind not in "iu":
            raise DatasetError(f"field {key}: expected int (N, 2), got {index.dtype} {index.shape}")
        try:
            out.append(SegmentArray(sources, index[:, 0], index[:, 1], int(arrays["obs_length"])))
        except ValueError as exc:
            raise DatasetError(f"field {key}: {exc}") from exc
    return out[0], out[1]


def _as_float(arr: Any, key: str) -> np.ndarray:
    a = np.asarray(arr)
    if a.dtype.kind not in "fiu":
        raise DatasetError(f"field {key}: expected numbers, got dtype {a.dtype}")
    return a.astype(np.float32, copy=False)


def _as_int(arr: Any, key: str) -> np.ndarray:
    a = np.asarray(arr)
    if a.dtype.kind not in "iu":
        raise DatasetError(f"field {key}: expected integers, got dtype {a.dtype}")
    return a.astype(np.int64, copy=False)


def _first_bad(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _validate(d: PreferenceData) -> None:
    n = d.n_pairs
    if d.label.ndim != 1:
        raise DatasetError(f"field label: expected shape (N,), got {d.label.shape}")
    obs_ndim = d.obs_a.ndim
    if obs_ndim not in (3, 5):
        raise DatasetError(
            f"field obs_a: expected (N, T, O) states or (N, T, H, W, 3) images, "
            f"got shape {d.obs_a.shape}"
        )
    if obs_ndim == 5 and (d.obs_a.shape[-1] != 3 or d.obs_a.dtype != np.uint8):
        raise DatasetError(
            f"field obs_a: images must be uint8 (N, T, H, W, 3), got {d.obs_a.dtype} "
            f"{d.obs_a.shape}"
        )
    if d.obs_a.dtype.kind not in "fiu":
        raise DatasetError(f"field obs_a: expected numbers, got dtype {d.obs_a.dtype}")
    for key in ARRAY_KEYS:
        arr = getattr(d, key)
        if arr.shape[0] != n:
            raise DatasetError(f"field {key}: {arr.shape[0]} pairs, but label has {n}")
        ref = d.obs_a if key.startswith("obs") else d.act_a
        if arr.dtype.kind not in "fiu" or (arr.dtype == np.uint8) != (ref.dtype == np.uint8):
            raise DatasetError(f"field {key}: dtype {arr.dtype} does not match {ref.dtype}")
        if arr.shape != ref.shape:
            raise DatasetError(f"field {key}: shape {arr.shape} differs from {ref.shape}")
        if key.startswith("act") and (arr.ndim != 3 or arr.shape[1] != d.obs_a.shape[1]):
            raise DatasetError(
                f"field {key}: expected (N, T={d.obs_a.shape[1]}, A), got {arr.shape}"
            )
        if isinstance(arr, SegmentArray):
            if arr.dtype.kind == "f" and not all(np.isfinite(s).all() for s in arr.sources):
                raise DatasetError(f"field {key}: its stored frames contain NaN or Inf")
        elif arr.dtype.kind == "f":
            bad = ~np.isfinite(arr.reshape(n, -1)).all(axis=1)
            if bad.any():
                raise DatasetError(f"pair {_first_bad(bad)}, field {key}: contains NaN or Inf")
    if d.obs_a.shape[1] < 1:
        raise DatasetError("field obs_a: segments must have at least one step")
    bad = ~np.isin(d.label, VALID_LABELS)
    if bad.any():
        i = _first_bad(bad)
        raise DatasetError(f"pair {i}, field label: {d.label[i]!r} is not 0, 0.5 or 1")
    if d.task_id.shape != (n,):
        raise DatasetError(f"field task_id: expected shape ({n},), got {d.task_id.shape}")
    if not d.task_texts:
        raise DatasetError("field task_texts: at least one task is required")
    bad = (d.task_id < 0) | (d.task_id >= len(d.task_texts))
    if bad.any():
        i = _first_bad(bad)
        raise DatasetError(
            f"pair {i}, field task_id: {d.task_id[i]} is out of range for "
            f"{len(d.task_texts)} task(s)"
        )
    if len(d.task_names) != len(d.task_texts):
        raise DatasetError(
            f"field task_names: {len(d.task_names)} names for {len(d.task_texts)} tasks"
        )
    if d.rationale.shape != (n,):
        raise DatasetError(f"field rationale: expected shape ({n},), got {d.rationale.shape}")
