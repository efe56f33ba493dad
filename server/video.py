"""H.264 MP4 encoding with PyAV (yuv420p, ``+faststart`` so browsers can start at once)."""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import av
import numpy as np


def encode_mp4(frames: np.ndarray, path: Path, fps: int) -> Path:
    """Write ``frames`` (T, H, W, 3) uint8 to ``path`` atomically and return it.

    Odd widths or heights are padded by one black pixel: yuv420p needs even sizes.
    """
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be uint8 (T, H, W, 3), got {frames.dtype} {frames.shape}")
    pad_h, pad_w = frames.shape[1] % 2, frames.shape[2] % 2
    if pad_h or pad_w:
        frames = np.pad(frames, ((0, 0), (0, pad_h), (0, pad_w), (0, 0)))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    with av.open(str(tmp), "w", format="mp4", options={"movflags": "+faststart"}) as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.width, stream.height = int(frames.shape[2]), int(frames.shape[1])
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": "20", "preset": "veryfast", "g": str(max(1, fps // 2))}
        for image in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    os.replace(tmp, path)
    return path


def count_frames(path: Path) -> int:
    """Decoded frame count of a video file (tests and checks)."""
    with av.open(str(path)) as container:
        return sum(1 for _ in container.decode(video=0))
