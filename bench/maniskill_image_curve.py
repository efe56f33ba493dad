"""Is the quick maniskill-image table under-trained, or confounded? Learning curves, ID and OOD.

An investigation of ``recouple bench paper --table maniskill-image --profile quick``, not a
table of its own. It trains the table's 2-task data (Pick, Push; the quick profile's 128×128
frames and T = 8 windows, batch 32, bfloat16 where native, else float32; ``--train-episodes``
overrides the profile's oracle episodes per task and cube) for ``--updates`` updates and
measures each model on the in-distribution and the colour-swapped validation pairs every
``--eval-every`` updates (final weights of each pass, nothing selected). An under-trained model
is near chance on both splits; a confounded one (it follows the cube's colour) is high in
distribution and below chance in the swapped split. The script writes OUT/README.md, curve.csv
and curve.png; the reading of a committed run is OUT/findings.md, written by hand.

    python bench/maniskill_image_curve.py --updates 600 --eval-every 150 \
        --out results/maniskill-image/curve
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from recouple_core.benchmarks.maniskill import build_maniskill_suite
from recouple_core.config import TrainConfig
from recouple_core.dataset import concat_preferences
from recouple_core.encoders.language import load_language_encoder
from recouple_core.encoders.trajectory import bf16_is_native
from recouple_core.training.fit import fit

TASKS = ("pick", "push")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--updates", type=int, default=600)
    parser.add_argument("--eval-every", type=int, default=150)
    parser.add_argument("--methods", default="bt-multi,recouple-ec")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--train-episodes", type=int, help="oracle episodes per task and cube (profile's default)"
    )
    parser.add_argument("--data-dir", type=Path, default=Path(".recouple/benchmarks"))
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    start = time.perf_counter()
    suite = build_maniskill_suite(
        args.data_dir / "maniskill",
        tasks=list(TASKS),
        obs_mode="image",
        train_episodes=args.train_episodes,
    )
    args.episodes = suite.manifest["config"]["counts"]
    train = suite.train
    splits = {
        "id": concat_preferences([suite.val_id[t] for t in TASKS]),
        "ood": concat_preferences([suite.val_ood[t] for t in TASKS]),
    }
    encoder = load_language_encoder("minilm")
    precision = args.precision = "bf16" if bf16_is_native("cpu") else "fp32"
    rows = []
    for method in args.methods.split(","):
        config = TrainConfig(
            method=method,
            max_updates=args.updates,
            eval_every=args.eval_every,
            select="final",
            seed=args.seed,
            batch_size=32,
            precision=precision,
            scalar_hidden=(512, 512),
        )
        result = fit(train, splits, config, encoder, progress=True)
        for entry in result.models[None].history:
            for split in splits:
                for task, acc in entry[f"acc_{split}"].items():
                    rows.append(
                        {
                            "method": method,
                            "update": entry["update"],
                            "split": split,
                            "task": task,
                            "accuracy": acc,
                        }
                    )
    args.out.mkdir(parents=True, exist_ok=True)
    with (args.out / "curve.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    minutes = (time.perf_counter() - start) / 60
    _write_markdown(rows, args, minutes)
    _plot(rows, args.out / "curve.png")


def _write_markdown(rows: list[dict], args: argparse.Namespace, minutes: float) -> None:
    updates = sorted({r["update"] for r in rows})
    lines = [
        "# maniskill-image (quick data): learning curves, 2-task (Pick, Push)",
        "",
        f"Command: `python bench/maniskill_image_curve.py --updates {args.updates} "
        f"--eval-every {args.eval_every} --methods {args.methods} --out {args.out}"
        + (f" --train-episodes {args.train_episodes}`" if args.train_episodes else "`"),
        f"Oracle episodes per task and cube: {args.episodes['train']} training, "
        f"{args.episodes['val']} per validation split.",
        f"Training seed {args.seed}, batch 32, {args.precision} (bf16 where the CPU has native "
        "bf16 kernels), final weights at each pass. "
        f"Wall time {minutes:.1f} min.",
        "",
        "| method | task | split | " + " | ".join(str(u) for u in updates) + " |",
        "|---|---|---|" + "---|" * len(updates),
    ]
    keys = sorted({(r["method"], r["task"], r["split"]) for r in rows})
    for method, task, split in keys:
        accs = {
            r["update"]: r["accuracy"]
            for r in rows
            if (r["method"], r["task"], r["split"]) == (method, task, split)
        }
        lines.append(
            f"| {method} | {task} | {split} | "
            + " | ".join(f"{accs[u]:.3f}" for u in updates)
            + " |"
        )
    (args.out / "README.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def _plot(rows: list[dict], path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, split in zip(axes, ("id", "ood"), strict=True):
        for key in sorted({(r["method"], r["task"]) for r in rows}):
            pts = [
                (r["update"], r["accuracy"])
                for r in rows
                if (r["method"], r["task"]) == key and r["split"] == split
            ]
            ax.plot(*zip(*pts, strict=True), marker="o", label=f"{key[0]} {key[1]}")
        ax.axhline(0.5, color="grey", lw=0.8, ls="--")
        ax.set_title(f"{split} validation")
        ax.set_xlabel("updates")
    axes[0].set_ylabel("reward accuracy")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
