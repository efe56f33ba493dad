"""H.264 MP4 encoding with PyAV (yuv420p, ``+faststart`` so browsers can start at once)."""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import av
import numpy as np


def upscale_factor(height: int, width: int, size: int) -> int:
    """The whole factor that brings the frame's longer side closest to ``size`` without passing
    it (1 when the frame is already as large): ``size`` 256 on 64x64 frames gives 4."""
    return max(1, size // max(height, width))


def encode_mp4(frames: np.ndarray, path: Path, fps: int, scale: int = 1) -> Path:
    """Write ``frames`` (T, H, W, 3) uint8 to ``path`` atomically and return it.

    ``scale`` > 1 repeats every pixel ``scale`` x ``scale`` times (nearest neighbour, one frame
    at a time): small frames get crisp square pixels, and their colour survives yuv420p's
    half-resolution chroma, which at 64 px would smear a 4-pixel puck into its floor. Odd
    widths or heights are padded by one black pixel: yuv420p needs even sizes.
    """
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be uint8 (T, H, W, 3), got {frames.dtype} {frames.shape}")
    if scale < 1:
        raise ValueError(f"scale must be at least 1, got {scale}")
    height, width = scale * int(frames.shape[1]), scale * int(frames.shape[2])
    pad = ((0, height % 2), (0, width % 2), (0, 0))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    with av.open(str(tmp), "w", format="mp4", options={"movflags": "+faststart"}) as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.width, stream.height = width + width % 2, height + height % 2
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": "20", "preset": "veryfast", "g": str(max(1, fps // 2))}
        for image in frames:
            if scale > 1:
                image = image.repeat(scale, axis=0).repeat(scale, axis=1)
            if height % 2 or width % 2:
                image = np.pad(image, pad)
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
