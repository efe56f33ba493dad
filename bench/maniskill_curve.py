"""Learning curves of the ManiSkill tables, ID and OOD: under-trained, confounded, or budget-bound?

An investigation of ``recouple bench paper --table maniskill-image`` (``--obs image``, the
default) or ``--table maniskill`` (``--obs state``), not a table of its own. It trains the
table's data for ``--updates`` updates and measures each model on the in-distribution and the
colour-swapped validation pairs every ``--eval-every`` updates (final weights of each pass,
nothing selected), for each training seed of ``--seeds``. The trainer has no learning-rate
schedule, so the pass at update u is the model a run of u updates ends with: the state curve
at 500 is the quick table's cell, and later passes show where the paper's 100k-update budget
would head.

- Images: by default the 2-task Pick, Push (``--tasks`` picks others), the quick profile's
  128×128 frames and T = 8 windows (``--segment-length 64`` for the paper's whole episodes),
  batch 32 unless ``--batch-size``, bfloat16 where native, else float32.
- States: by default the 4-task suite, T = 4, batch 256, float32, the quick profile's data
  (the paper's episodes), as in the table.

``--train-episodes`` / ``--val-episodes`` override the profile's oracle episodes per task and
cube; ``--raw-obs`` trains on the raw state instead of the z-scored one (``TrainConfig``'s
``normalize_obs``: with z-scores a cube's half-size, 0.025 against 0.015, weighs as much at the
input as its colour channels, which differ by 1); ``--hide`` zeroes state fields of
``envs.STATE_LAYOUT`` in every training and validation segment (``cube0_half_size,
cube1_half_size``: is size read from somewhere else, such as the heights? ``cube0_rgba,
cube1_rgba``: no colour, so no confound to learn). An under-trained model is near chance on
both splits; a confounded one (it follows the cube's colour) is high in distribution and below
chance in the swapped split. The script writes OUT/README.md, curve.csv and curve.png (means
over seeds); the reading of a committed run is OUT/findings.md, written by hand.

    python bench/maniskill_curve.py --updates 600 --eval-every 150 \
        --out results/maniskill-image/curve
    python bench/maniskill_curve.py --obs state --updates 10000 --eval-every 500 \
        --methods bt-multi,rfp,recouple-ec --out results/maniskill/curve
"""

from __future__ import annotations

import argparse
import csv
import time
from dataclasses import replace
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from recouple_core.config import TrainConfig
from recouple_core.dataset import PreferenceData, concat_preferences
from recouple_core.encoders.language import LanguageEncoder, load_language_encoder
from recouple_core.encoders.trajectory import bf16_is_native
from recouple_core.simulators.maniskill import build_maniskill_suite
from recouple_core.simulators.maniskill.envs import STATE_LAYOUT
from recouple_core.simulators.maniskill.suite import IMAGE_FRAMES, Frames
from recouple_core.training.fit import fit

TASKS = {"image": "pick,push", "state": "pick,place,push,pull"}
BATCH = {"image": 32, "state": 256}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--updates", type=int, default=600)
    parser.add_argument("--eval-every", type=int, default=150)
    parser.add_argument("--methods", default="bt-multi,recouple-ec")
    parser.add_argument("--seeds", default="0", help="training seeds, comma-separated")
    parser.add_argument("--obs", choices=list(TASKS), default="image", help="observations")
    parser.add_argument(
        "--tasks",
        help="comma-separated (pick,place,push,pull); default pick,push for images, all 4 "
        "for states",
    )
    parser.add_argument(
        "--segment-length", type=int, default=IMAGE_FRAMES["quick"].length, help="T (64: whole)"
    )
    parser.add_argument("--batch-size", type=int, help="default 32 for images, 256 for states")
    parser.add_argument(
        "--train-episodes", type=int, help="oracle episodes per task and cube (profile's default)"
    )
    parser.add_argument(
        "--val-episodes", type=int, help="oracle episodes per task, cube and validation split"
    )
    parser.add_argument("--raw-obs", action="store_true", help="no z-scoring of state observations")
    parser.add_argument(
        "--hide", help="comma-separated STATE_LAYOUT fields to zero in every segment (states)"
    )
    parser.add_argument("--data-dir", type=Path, default=Path(".recouple/benchmarks"))
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    args.tasks = args.tasks or TASKS[args.obs]
    args.batch_size = args.batch_size or BATCH[args.obs]
    args.flags = "".join(
        f" --{name.replace('_', '-')} {getattr(args, name)}"
        for name in (
            "obs",
            "tasks",
            "segment_length",
            "batch_size",
            "seeds",
            "train_episodes",
            "val_episodes",
            "hide",
        )
        if getattr(args, name) not in (parser.get_default(name), _default(args, name))
    ) + (" --raw-obs" if args.raw_obs else "")
    start = time.perf_counter()
    tasks = args.tasks.split(",")
    suite = build_maniskill_suite(
        args.data_dir / "maniskill",
        tasks=tasks,
        obs_mode=args.obs,
        train_episodes=args.train_episodes,
        val_episodes=args.val_episodes,
        frames=Frames(IMAGE_FRAMES["quick"].size, args.segment_length),  # images only
    )
    args.episodes = suite.manifest["config"]["counts"]
    hide = _hidden_columns(args.hide, args.obs)
    train = _zero(suite.train, hide)
    splits = {
        "id": _zero(concat_preferences([suite.val_id[t] for t in tasks]), hide),
        "ood": _zero(concat_preferences([suite.val_ood[t] for t in tasks]), hide),
    }
    encoder = load_language_encoder("minilm")
    args.precision = "bf16" if args.obs == "image" and bf16_is_native("cpu") else "fp32"
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        for method in args.methods.split(","):
            rows += _train(method, seed, args, train, splits, encoder)
    args.out.mkdir(parents=True, exist_ok=True)
    with (args.out / "curve.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    minutes = (time.perf_counter() - start) / 60
    _write_markdown(rows, args, minutes)
    _plot(_mean_rows(rows), args.out / "curve.png")


def _hidden_columns(hide: str | None, obs: str) -> list[int]:
    """State columns of the ``--hide`` fields; exits naming an unknown field."""
    if not hide:
        return []
    if obs != "state":
        raise SystemExit("--hide: state observations only (--obs state)")
    unknown = sorted(set(hide.split(",")) - set(STATE_LAYOUT))
    if unknown:
        raise SystemExit(f"--hide: unknown fields {unknown}; known: {', '.join(STATE_LAYOUT)}")
    fields = [STATE_LAYOUT[name] for name in hide.split(",")]
    return [c for f in fields for c in range(f.start, f.stop)]


def _zero(data: PreferenceData, columns: list[int]) -> PreferenceData:
    """``data`` with the given state columns zeroed in both segments of every pair."""
    if not columns:
        return data
    masked = {}
    for key in ("obs_a", "obs_b"):
        obs = np.array(getattr(data, key), copy=True)
        obs[..., columns] = 0.0
        masked[key] = obs
    return replace(data, **masked)


def _default(args: argparse.Namespace, name: str) -> object:
    """The observation mode's own default of a flag (left out of the recorded command)."""
    return {"tasks": TASKS[args.obs], "batch_size": BATCH[args.obs]}.get(name)


def _train(
    method: str,
    seed: int,
    args: argparse.Namespace,
    train: PreferenceData,
    splits: dict[str, PreferenceData],
    encoder: LanguageEncoder,
) -> list[dict]:
    """One model's curve: a row per validation pass, split and task."""
    config = TrainConfig(
        method=method,
        max_updates=args.updates,
        eval_every=args.eval_every,
        select="final",
        seed=seed,
        batch_size=args.batch_size,
        precision=args.precision,
        normalize_obs=not args.raw_obs,
        # The image tables' single-task BT MLP; the state tables keep docs/method.md's [256, 256].
        **({"scalar_hidden": (512, 512)} if args.obs == "image" else {}),
    )
    result = fit(train, splits, config, encoder, progress=True).models[None]
    return [{"method": method, "seed": seed, **row} for row in result.curve_rows(splits)]


def _mean_rows(rows: list[dict]) -> list[dict]:
    """Rows averaged over seeds, with the seeds' standard deviation."""
    groups: dict[tuple, list[float]] = {}
    for r in rows:
        groups.setdefault((r["method"], r["task"], r["split"], r["update"]), []).append(
            r["accuracy"]
        )
    return [
        {
            "method": m,
            "task": t,
            "split": s,
            "update": u,
            "accuracy": float(np.mean(v)),
            "std": float(np.std(v)),
        }
        for (m, t, s, u), v in groups.items()
    ]


def _write_markdown(rows: list[dict], args: argparse.Namespace, minutes: float) -> None:
    updates = sorted({r["update"] for r in rows})
    title = (
        f"maniskill-image (quick data): learning curves, tasks {args.tasks}, "
        f"T = {args.segment_length}"
        if args.obs == "image"
        else f"maniskill state: learning curves, tasks {args.tasks}, T = 4"
    )
    lines = [
        f"# {title}",
        "",
        f"Command: `python bench/maniskill_curve.py --updates {args.updates} "
        f"--eval-every {args.eval_every} --methods {args.methods}{args.flags} --out {args.out}`",
        f"Oracle episodes per task and cube: {args.episodes['train']} training, "
        f"{args.episodes['val']} per validation split.",
        f"Training seeds {args.seeds}, batch {args.batch_size}, {args.precision}"
        + (" (bf16 where the CPU has native bf16 kernels)" if args.obs == "image" else "")
        + (
            ", raw state inputs"
            if args.raw_obs
            else ", z-scored state inputs"
            if args.obs == "state"
            else ""
        )
        + (f", zeroed in every segment: {args.hide}" if args.hide else "")
        + ", final weights at each pass, no learning-rate schedule. "
        f"Wall time {minutes:.1f} min.",
        "",
        "Mean over seeds (± std over seeds where there are several):",
        "",
        "| method | task | split | " + " | ".join(str(u) for u in updates) + " |",
        "|---|---|---|" + "---|" * len(updates),
    ]
    means = _mean_rows(rows)
    several = "," in args.seeds
    keys = sorted({(r["method"], r["task"], r["split"]) for r in means})
    for method, task, split in keys:
        cells = {
            r["update"]: f"{r['accuracy']:.3f}" + (f" ± {r['std']:.3f}" if several else "")
            for r in means
            if (r["method"], r["task"], r["split"]) == (method, task, split)
        }
        lines.append(
            f"| {method} | {task} | {split} | " + " | ".join(cells[u] for u in updates) + " |"
        )
    (args.out / "README.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def _plot(rows: list[dict], path: Path) -> None:
    """Accuracy against updates: a panel per split, a colour per method, a line style per task."""
    methods = sorted({r["method"] for r in rows})
    tasks = sorted({r["task"] for r in rows})
    styles = ["-", "--", ":", "-."]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, split in zip(axes, ("id", "ood"), strict=True):
        for m, method in enumerate(methods):
            for t, task in enumerate(tasks):
                pts = sorted(
                    (r["update"], r["accuracy"])
                    for r in rows
                    if (r["method"], r["task"], r["split"]) == (method, task, split)
                )
                ax.plot(
                    *zip(*pts, strict=True),
                    color=f"C{m}",
                    ls=styles[t % len(styles)],
                    marker="o",
                    label=f"{method} {task}",
                )
        ax.axhline(0.5, color="grey", lw=0.8, ls="--")
        ax.set_title(f"{split} validation")
        ax.set_xlabel("updates")
    axes[0].set_ylabel("reward accuracy")
    axes[1].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
