"""Segments stored as indices into shared episodes: each frame is held once.

A dense dataset stores every segment's frames in its own rows, so N image pairs of T steps hold
2·N·T frames even when the segments are drawn from far fewer episodes (the ManiSkill image
suite's whole-episode pairs hold each episode about twice, and concatenating the tasks copied
them once more). A :class:`SegmentArray` holds the episodes' frames once, as flat (F, *item)
source arrays, and each segment as (source, offset): segment i is
``sources[source[i]][offset[i] : offset[i] + length]``. It behaves like the dense
(N, T, *item) array where the dataset and the trainer need it (``shape``, ``dtype``, ``ndim``,
``len``, indexing by an index array, a mask or a slice, which stays lazy), and
:meth:`SegmentArray.gather` or ``np.asarray`` materialise it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def source_key(frames: np.ndarray) -> tuple[Any, ...]:
    """Identifies a frame source by its memory (address, shape, strides, dtype), so two views
    of the same episodes (each flattening makes a new view object) count as one source."""
    return (frames.__array_interface__["data"][0], frames.shape, frames.strides, frames.dtype.str)


class SegmentArray:
    """N segments of ``length`` steps read from flat frame sources.

    Args:
        sources: Flat (F_k, *item) arrays of frames, one per episode set; all share the item
            shape and dtype.
        source: (N,) int, which source each segment reads.
        offset: (N,) int, the segment's first row in its source.
        length: Steps per segment T.

    Raises:
        ValueError: On no source, mismatched item shapes or dtypes, index arrays of different
            lengths, a source id out of range, or a segment that runs past its source's end.
    """

    def __init__(
        self,
        sources: Sequence[np.ndarray],
        source: np.ndarray,
        offset: np.ndarray,
        length: int,
    ) -> None:
        if not sources:
            raise ValueError("SegmentArray: at least one source is required")
        first = sources[0]
        for k, src in enumerate(sources):
            if src.ndim < 2 or src.shape[1:] != first.shape[1:] or src.dtype != first.dtype:
                raise ValueError(
                    f"SegmentArray: source {k} is {src.dtype} {src.shape}, expected (F, "
                    f"*{first.shape[1:]}) {first.dtype}"
                )
        self.sources = tuple(sources)
        self.source = np.asarray(source, dtype=np.int64).reshape(-1)
        self.offset = np.asarray(offset, dtype=np.int64).reshape(-1)
        self.length = int(length)
        if self.source.shape != self.offset.shape:
            raise ValueError(
                f"SegmentArray: {len(self.source)} source ids for {len(self.offset)} offsets"
            )
        if self.length < 1:
            raise ValueError(f"SegmentArray: length must be at least 1, got {self.length}")
        self._check_bounds()

    def _check_bounds(self) -> None:
        if not len(self.source):
            return
        if self.source.min() < 0 or self.source.max() >= len(self.sources):
            raise ValueError(f"SegmentArray: a source id is outside 0..{len(self.sources) - 1}")
        ends = np.array([len(s) for s in self.sources])[self.source]
        bad = (self.offset < 0) | (self.offset + self.length > ends)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"SegmentArray: segment {i} (offset {self.offset[i]}, length {self.length}) "
                f"runs outside its source of {ends[i]} rows"
            )

    # Construction ---------------------------------------------------------------------------
    @classmethod
    def from_episodes(
        cls,
        episodes: Sequence[np.ndarray],
        source: np.ndarray,
        episode: np.ndarray,
        start: np.ndarray,
        length: int,
    ) -> SegmentArray:
        """Segments ``episodes[source[i]][episode[i], start[i] : start[i] + length]``.

        Args:
            episodes: Episode arrays (E_k, L_k, *item); each is flattened to (E_k·L_k, *item),
                a view where the array is contiguous.
            source: (N,) which episode array.
            episode: (N,) episode within it.
            start: (N,) first step, ``start + length <= L_k``.
            length: Steps per segment T.

        Raises:
            ValueError: If a segment does not fit inside its episode.
        """
        source, episode, start = (np.asarray(a, np.int64) for a in (source, episode, start))
        steps = np.array([e.shape[1] for e in episodes], dtype=np.int64)
        if len(source) and ((start < 0) | (start + length > steps[source])).any():
            raise ValueError(f"SegmentArray: a segment of {length} steps overruns its episode")
        flat = [e.reshape(e.shape[0] * e.shape[1], *e.shape[2:]) for e in episodes]
        return cls(flat, source, episode * steps[source] + start, length)

    @classmethod
    def from_dense(cls, segments: np.ndarray) -> SegmentArray:
        """A view of a dense (N, T, *item) array as N segments of one source."""
        n, length = segments.shape[:2]
        flat = segments.reshape(n * length, *segments.shape[2:])
        return cls((flat,), np.zeros(n, np.int64), np.arange(n, dtype=np.int64) * length, length)

    @staticmethod
    def concat(parts: Sequence[SegmentArray | np.ndarray]) -> SegmentArray:
        """The segments of ``parts`` in order; sources shared by several parts are kept once."""
        if not parts:
            raise ValueError("SegmentArray.concat: nothing to concatenate")
        lazy = [p if isinstance(p, SegmentArray) else SegmentArray.from_dense(p) for p in parts]
        if len({p.length for p in lazy}) > 1:
            raise ValueError(f"SegmentArray.concat: lengths {[p.length for p in lazy]} differ")
        sources: list[np.ndarray] = []
        ids: dict[tuple[Any, ...], int] = {}
        source_ids = []
        for part in lazy:
            remap = np.empty(len(part.sources), np.int64)
            for k, src in enumerate(part.sources):
                key = source_key(src)
                if key not in ids:
                    ids[key] = len(sources)
                    sources.append(src)
                remap[k] = ids[key]
            source_ids.append(remap[part.source])
        return SegmentArray(
            sources,
            np.concatenate(source_ids),
            np.concatenate([p.offset for p in lazy]),
            lazy[0].length,
        )

    # The array protocol the dataset and trainer use -----------------------------------------
    @property
    def shape(self) -> tuple[int, ...]:
        """(N, T, *item), as the dense array would have."""
        return (len(self.source), self.length, *self.sources[0].shape[1:])

    @property
    def dtype(self) -> np.dtype[Any]:
        """The frames' dtype."""
        return self.sources[0].dtype

    @property
    def ndim(self) -> int:
        """Number of dimensions of the dense array."""
        return len(self.shape)

    @property
    def nbytes(self) -> int:
        """Bytes held by the sources (the frames, each once)."""
        return sum(int(s.nbytes) for s in self.sources)

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, index: Any) -> SegmentArray:
        """The segments at ``index`` (an index array, a boolean mask or a slice), still lazy."""
        if isinstance(index, (int, np.integer)):
            raise TypeError("SegmentArray: index with an array or a slice (use gather for one)")
        return SegmentArray(self.sources, self.source[index], self.offset[index], self.length)

    def gather(self, index: np.ndarray | None = None) -> np.ndarray:
        """The dense (len(index), T, *item) frames of the segments at ``index`` (all if None).

        Each segment is a contiguous block of its source, so this is one copy per segment
        (``np.stack`` of the blocks: on our 2-core CPU, torch's stack and advanced indexing of
        uint8 frames were several times slower, ``bench/pair_memory.py``).
        """
        source = self.source if index is None else self.source[index]
        offset = self.offset if index is None else self.offset[index]
        picks = list(zip(source.tolist(), offset.tolist(), strict=True))
        if not picks:
            return np.empty((0, *self.shape[1:]), self.dtype)
        return np.stack([self.sources[s][o : o + self.length] for s, o in picks])

    def __array__(self, dtype: Any = None, copy: bool | None = None) -> np.ndarray:
        dense = self.gather()
        return dense if dtype is None else dense.astype(dtype, copy=False)

    def __repr__(self) -> str:
        return (
            f"SegmentArray(shape={self.shape}, dtype={self.dtype}, sources={len(self.sources)}, "
            f"frames held {self.nbytes / 2**20:.1f} MiB)"
        )
