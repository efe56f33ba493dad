"""What the CPU tests cannot show about a device: stored image segments, training, image timing."""

from __future__ import annotations

import time

import numpy as np

from recouple_core.dataset import PreferenceData
from recouple_core.segments import SegmentArray


def synthetic_image_pairs(n: int, length: int, size: int, seed: int = 0) -> PreferenceData:
    """Image pairs of random frames held once (stored segments), for checks needing no simulator.

    Args:
        n: Pairs.
        length: Segment length T.
        size: Frame height and width.
        seed: Seed of the frames, actions, labels and rationales.
    """
    rng = np.random.default_rng(seed)
    episodes = [
        rng.integers(0, 256, (4, 2 * length, size, size, 3), dtype=np.uint8) for _ in range(2)
    ]

    def side() -> SegmentArray:
        source, episode = rng.integers(0, 2, n), rng.integers(0, 4, n)
        return SegmentArray.from_episodes(
            episodes, source, episode, rng.integers(0, length + 1, n), length
        )

    return PreferenceData(
        obs_a=side(),
        act_a=rng.normal(size=(n, length, 4)).astype(np.float32),
        obs_b=side(),
        act_b=rng.normal(size=(n, length, 4)).astype(np.float32),
        label=rng.integers(0, 2, n).astype(np.float32),
        task_id=rng.integers(0, 2, n),
        task_texts=("lift the cube", "push the cube"),
        rationale=np.where(rng.random(n) < 0.5, "the cube is larger", ""),
    )


def device_checks(device: str, *, timing: bool = True) -> list[dict[str, str]]:
    """What the CPU tests cannot show about ``device``: rows of (check, result, detail).

    - Stored image segments gathered on the device equal the CPU's gather (exactly).
    - ReCouPLe-EC on stored image pairs trains on the device as on the CPU (losses of 10
      updates from one seed within 1e-3 relative).
    - With ``timing``: seconds per image update at the paper's frames (128×128, T = 64) for a
      few batch sizes, so that the paper's image budget can be sized (100k updates, batch 256).

    Args:
        device: Torch device to check.
        timing: Include the paper-shaped image timing (tens of seconds on a GPU).
    """
    data = synthetic_image_pairs(32, 8, 32)
    rows = [_gather_check(data, device), _training_check(data, device)]
    if timing:
        rows += _image_timing(device)
    return rows


def _gather_check(data: PreferenceData, device: str) -> dict[str, str]:
    import torch

    from recouple_core.training.data import StoredSegments

    index = torch.randperm(32, generator=torch.Generator().manual_seed(0))[:16]
    segments = data.obs_a
    assert isinstance(segments, SegmentArray)
    stored = StoredSegments(segments, {}, torch.device(device), flat=True)
    expected = torch.from_numpy(segments.gather(index.numpy()))
    equal = torch.equal(stored[index.to(device)].cpu(), expected)
    return {
        "check": "stored image segments gathered on the device",
        "result": "pass" if equal else "FAIL",
        "detail": "equal to the CPU's gather" if equal else "differ from the CPU's gather",
    }


def _training_check(data: PreferenceData, device: str) -> dict[str, str]:
    from recouple_core.config import TrainConfig
    from recouple_core.encoders.language import HashingEncoder
    from recouple_core.training.fit import fit

    encoder = HashingEncoder(16)
    losses = []
    for where in ("cpu", device):
        cfg = TrainConfig(
            method="recouple-ec",
            max_updates=10,
            batch_size=8,
            eval_every=5,
            hidden=(64, 64),
            seed=0,
            device=where,
        )
        run = fit(data, {"val": data}, cfg, encoder, progress=False).models[None]
        losses.append(np.array([h["loss"] for h in run.history]))
    diff = float(np.max(np.abs(losses[1] - losses[0]) / np.maximum(np.abs(losses[0]), 1e-6)))
    return {
        "check": "ReCouPLe-EC on stored image pairs, device against CPU",
        "result": "pass" if diff < 1e-3 else "FAIL",
        "detail": f"losses at updates 5, 10: max relative difference {diff:.1e}",
    }


def _image_timing(device: str) -> list[dict[str, str]]:
    import torch

    from recouple_core.config import TrainConfig
    from recouple_core.encoders.language import HashingEncoder
    from recouple_core.training.fit import fit

    data = synthetic_image_pairs(128, 64, 128)
    rows = []
    for batch in (16, 64):
        seconds = []
        try:
            for updates in (1, 2, 6):  # the first (1 update) warms the kernels up
                cfg = TrainConfig(
                    method="recouple-ec", max_updates=updates, batch_size=batch, device=device
                )
                start = time.perf_counter()
                fit(data, {}, cfg, HashingEncoder(384), progress=False)
                if device.startswith("cuda"):
                    torch.cuda.synchronize()
                seconds.append(time.perf_counter() - start)
        except torch.OutOfMemoryError:
            rows.append({"check": f"image update, batch {batch}", "result": "out of memory"})
            break
        per_update = (seconds[2] - seconds[1]) / 4
        rows.append(
            {
                "check": f"image update at 128×128, T = 64, batch {batch}, fp32",
                "result": f"{per_update:.3f} s",
                "detail": f"100k updates: {per_update * 1e5 / 3600:.1f} h at this batch",
            }
        )
    return rows
