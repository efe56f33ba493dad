"""How visible are the cubes' sizes and colours in the maniskill-image frames? Pixel counts.

An investigation of ``recouple bench paper --table maniskill-image``: the table asks a model
to prefer the episode that moves the larger cube, and its OOD split swaps the cubes' colours.
A model can only learn size if size shows in the frames. This script reads the cached oracle
episodes (``--data``: a ``maniskill-image-*`` folder under the benchmark cache, by default the
newest) and counts, per task, split and episode kind (the oracle moves the larger or the
smaller cube), the pixels of the red and of the blue cube in the 128×128 base-camera frames at
the first, middle and last step, and how far each cube's centre moved in the image from the
first step to the last: colour thresholds, no simulator needed. It prints a Markdown
table and writes it, with a CSV, to ``--out``.

    python bench/maniskill_cube_pixels.py --out results/maniskill-image/cube-pixels
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

CACHE = Path(".recouple/benchmarks/maniskill")
STEPS = (0, 32, 64)


def cube_masks(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Masks of the red and of the blue cube; ``frames`` (..., H, W, 3) uint8 RGB.

    Saturated primaries only: the wooden table (orange, green channel above 60) and the grey
    robot fall outside both masks.
    """
    r, g, b = (frames[..., i].astype(np.int16) for i in range(3))
    dark_others = {"red": (g < 60) & (b < 60), "blue": (r < 60) & (g < 60)}
    bright = {"red": r > 120, "blue": b > 120}
    return {c: bright[c] & dark_others[c] for c in ("red", "blue")}


def centroid_shift(mask: np.ndarray) -> np.ndarray:
    """Pixels the mask's centre moved between the first and the last frame; mask (E, S, H, W).

    NaN where the cube is out of sight in either frame.
    """
    rows, cols = np.indices(mask.shape[-2:])
    area = mask.sum(axis=(-2, -1))
    with np.errstate(invalid="ignore", divide="ignore"):
        centre = np.stack(
            [(mask * rows).sum(axis=(-2, -1)) / area, (mask * cols).sum(axis=(-2, -1)) / area], -1
        )
    return np.linalg.norm(centre[:, -1] - centre[:, 0], axis=-1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, help="a maniskill-image-* cache folder")
    parser.add_argument("--episodes", type=int, default=50, help="per task, split and cube")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    found = sorted(CACHE.glob("maniskill-image-*"), key=lambda p: p.stat().st_mtime)
    if not (args.data or found):
        parser.error(f"--data: no maniskill-image-* folder under {CACHE}; run the table first")
    data = args.data or found[-1]
    rows = []
    for group in sorted(p for p in data.iterdir() if p.is_dir()):
        task, split, kind = group.name.split("-")
        images = np.concatenate(
            [np.load(f)["images"][:, list(STEPS)] for f in sorted(group.glob("*.npz"))]
        )[: args.episodes]
        for colour, mask in cube_masks(images).items():
            px = mask.sum(axis=(-2, -1))  # (E, len(STEPS))
            shift = centroid_shift(mask)
            seen = shift[~np.isnan(shift)]  # episodes where the cube shows at both ends
            rows.append(
                {"task": task, "split": split, "episodes": kind, "cube": colour, "n": len(px)}
                | {f"px_t{t}": round(float(px[:, i].mean()), 1) for i, t in enumerate(STEPS)}
                | {"moved_px": round(float(seen.mean()), 1) if seen.size else None}
            )
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "pixels.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    head = "| task | split | oracle moves | cube | episodes | " + " | ".join(
        f"pixels at step {t}" for t in STEPS
    )
    lines = [head + " | centre moved, steps 0 to 64 (px) |", "|" + "---|" * (6 + len(STEPS))]
    lines += [
        f"| {r['task']} | {r['split']} | {r['episodes']} cube | {r['cube']} | {r['n']} | "
        + " | ".join(f"{r[f'px_t{t}']:.1f}" for t in STEPS)
        + (f" | {r['moved_px']:.1f} |" if r["moved_px"] is not None else " | hidden at the end |")
        for r in rows
    ]
    text = "\n".join(
        [
            "# Cube pixels in the maniskill-image frames",
            "",
            f"Command: `python bench/maniskill_cube_pixels.py --out {args.out}`; "
            f"data: `{data.name}`, first {args.episodes} episodes per group, 128×128 base "
            "camera, mean pixels per cube (red: R > 120, G and B < 60; blue: B > 120, R and "
            "G < 60).",
            "",
            *lines,
        ]
    )
    (args.out / "README.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
