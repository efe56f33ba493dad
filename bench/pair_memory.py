"""Memory and batch speed of image pairs: frames stored once (indices) against dense copies.

The ManiSkill image suite draws its pairs from collected episodes. Dense pairs copy each
segment's frames (2 · N · T frames per split, and concatenating the tasks copies the training
pairs once more); stored pairs (``recouple_core.segments.SegmentArray``) index the episodes'
frames. For each configuration the script builds the 4-task suite's pairs (500 training and
2 × 50 validation pairs per task, as ``build_maniskill_suite`` does) from episodes of the real
cache's shapes (128×128 RGB, 65 frames, filled with a constant so that every page is touched;
memory does not depend on the pixels), in a fresh process per configuration, and measures:

- the peak resident memory of the process (``ru_maxrss``) after the pairs and the trainer's
  ``PairTensors`` of the training pairs exist, less the same process's peak before;
- the time of one training batch (``PairTensors.batch`` of 32 random pairs), median of 30.

Dense configurations whose computed footprint exceeds ``--max-gb`` are reported, not run.
Writes OUT/README.md and OUT/pair_memory.csv.

    python bench/pair_memory.py --out results/pair-memory
"""

from __future__ import annotations

import argparse
import csv
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

TASKS = ("pick", "place", "push", "pull")
FRAME_BYTES = 128 * 128 * 3
EPISODE_FRAMES = 65
CONFIGS = [
    # name, train episodes per cube, validation episodes per cube and split, T
    ("quick data, T = 8 (the quick table)", 100, 25, 8),
    ("quick data, T = 64 (whole episodes)", 100, 25, 64),
    ("paper data, T = 64 (the paper table)", 500, 50, 64),
]
PAIRS = {"train": 500, "val_id": 50, "val_ood": 50}


def _episode_gb(train: int, val: int) -> float:
    episodes = len(TASKS) * 2 * (train + 2 * val)
    return episodes * EPISODE_FRAMES * FRAME_BYTES / 1e9


def _dense_gb(length: int) -> float:
    """Frames copied into dense pairs: every split's pairs, plus the concatenated training set."""
    per_task = sum(PAIRS.values()) + PAIRS["train"]
    return len(TASKS) * per_task * 2 * length * FRAME_BYTES / 1e9


def _peak_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9


def measure(train: int, val: int, length: int, mode: str) -> dict[str, float]:
    """Build the pairs in this process; peak memory above the start and one batch's time."""
    import torch

    from recouple_core.dataset import PreferenceData, concat_preferences
    from recouple_core.encoders.language import load_language_encoder
    from recouple_core.simulators.maniskill.suite import _SplitDrawer, default_annotator
    from recouple_core.training.data import PairTensors

    encoder = load_language_encoder("hashing:16")
    before = _peak_gb()
    data = {
        f"{task}-{split}-{target}": {
            "images": np.full(
                (train if split == "train" else val, EPISODE_FRAMES, 128, 128, 3), 7, np.uint8
            ),
            "actions": np.zeros(
                (train if split == "train" else val, EPISODE_FRAMES - 1, 8), np.float32
            ),
        }
        for task in TASKS
        for split in PAIRS
        for target in ("larger", "smaller")
    }
    draw = _SplitDrawer(data, "image", length, seed=0)

    def split_pairs(task: str, split: str) -> PreferenceData:
        pairs = draw(task, split, PAIRS[split], default_annotator())
        if mode == "dense":
            fields = pairs._fields()
            fields.update(obs_a=np.asarray(pairs.obs_a), obs_b=np.asarray(pairs.obs_b))
            pairs = PreferenceData(**fields)
        return pairs

    val = {s: [split_pairs(t, s) for t in TASKS] for s in ("val_id", "val_ood")}
    train_pairs = concat_preferences([split_pairs(t, "train") for t in TASKS])
    tensors = PairTensors(train_pairs, encoder)
    peak = _peak_gb() - before
    rng = torch.Generator().manual_seed(0)
    times = []
    for _ in range(30):
        index = torch.randint(0, len(tensors), (32,), generator=rng)
        start = time.perf_counter()
        batch = tensors.batch(index)
        times.append(time.perf_counter() - start)
    assert batch.obs_a.shape == (32, length, 128, 128, 3) and len(val["val_id"]) == len(TASKS)
    return {"peak_gb": peak, "batch_ms": 1000 * float(np.median(times))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--max-gb", type=float, default=16.0, help="largest dense run to try")
    parser.add_argument("--measure", nargs=4, help=argparse.SUPPRESS)  # the child process
    args = parser.parse_args()
    if args.measure:
        train, val, length = (int(v) for v in args.measure[:3])
        print(json.dumps(measure(train, val, length, args.measure[3])))
        return
    rows = []
    for name, train, val, length in CONFIGS:
        episodes = _episode_gb(train, val)
        for mode in ("stored", "dense"):
            held = episodes + (_dense_gb(length) if mode == "dense" else 0.0)
            row: dict[str, object] = {
                "configuration": name,
                "mode": mode,
                "episode_frames_gb": round(episodes, 2),
                "computed_gb": round(held, 2),
            }
            if held > args.max_gb:
                row.update(peak_gb="not run", batch_ms="")
            else:
                cmd = [sys.executable, __file__, "--out", str(args.out), "--measure"]
                cmd += [str(train), str(val), str(length), mode]
                result = subprocess.run(cmd, capture_output=True, text=True, check=True)
                got = json.loads(result.stdout.strip().splitlines()[-1])
                row.update(peak_gb=round(got["peak_gb"], 2), batch_ms=round(got["batch_ms"], 2))
            print(row, flush=True)
            rows.append(row)
    _write(rows, args)


def _write(rows: list[dict[str, object]], args: argparse.Namespace) -> None:
    args.out.mkdir(parents=True, exist_ok=True)
    with (args.out / "pair_memory.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    lines = [
        "# Image pairs: frames stored once against dense copies",
        "",
        f"Command: `python bench/pair_memory.py --out {args.out}"
        + (f" --max-gb {args.max_gb:g}`" if args.max_gb != 16.0 else "`"),
        "",
        "The 4-task ManiSkill image suite's pairs (500 training, 2 × 50 validation per task) "
        "from episodes of 65 frames of 128×128 RGB, in a fresh process per row. Peak: the "
        "process's peak resident memory growth while building the pairs and the trainer's "
        "tensors of the training pairs. Computed: the episodes' frames, plus for dense pairs "
        "every split's copied frames and the concatenated training copy. Batch: median time of "
        "one 32-pair training batch.",
        "",
        "| configuration | mode | episodes' frames (GB) | computed (GB) | peak (GB) | batch (ms) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['configuration']} | {r['mode']} | {r['episode_frames_gb']} | "
            f"{r['computed_gb']} | {r['peak_gb']} | {r['batch_ms']} |"
        )
    (args.out / "README.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
