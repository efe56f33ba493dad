"""Why does (or doesn't) ReCouPLe beat BT-Multi on Meta-World's novel Pick-Place?

An investigation of the Meta-World table (``recouple bench paper --table metaworld``), not a
table of its own. It looks at the three suspects that training alone can tell apart:

- budget: every method's accuracy on each validation task at every ``--eval-every`` updates up
  to ``--updates`` (the curves; final weights of each pass, nothing selected);
- validation noise: the standard 100 novel-task pairs against a larger draw of ``--novel-pairs``
  from the same held-out trajectories, and a paired bootstrap (over pairs) of the difference
  ReCouPLe − BT-Multi at the last pass;
- data and encoder: label shares and ties per task, how often the rationales seen in training
  occur, and the language encoder's cosine similarity between the novel task's text and each
  training task's.

The learning curves use validation data only to be looked at: the table's budget is not chosen
from them. Each trained model's rows and per-pair results are kept under OUT/models/, so a run
cut short resumes where it stopped (same arguments) and only missing models are trained.

    python bench/metaworld_novel.py --updates 900 --eval-every 150 --seeds 3 \
        --out results/metaworld_novel
"""

from __future__ import annotations

import argparse
import csv
import time
from collections import Counter
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from recouple_core.config import TrainConfig
from recouple_core.dataset import PreferenceData, concat_preferences
from recouple_core.encoders.language import LanguageEncoder, load_language_encoder
from recouple_core.simulators.metaworld import build_metaworld_suite
from recouple_core.training.data import PairTensors
from recouple_core.training.evaluation import correct_mask, pair_returns
from recouple_core.training.fit import fit

NOVEL = "pick-place"
BASELINE = "bt-multi"


def data_diagnostics(
    train: PreferenceData, val: dict[str, PreferenceData], encoder: LanguageEncoder
) -> list[str]:
    """Markdown lines: label shares, ties, rationale counts, task-text similarities."""
    lines = [
        "## Data",
        "",
        "| split | task | pairs | A preferred | B preferred | tie (not counted) |",
    ]
    lines.append("|---|---|---|---|---|---|")
    for split, data in [("train", train), *(("val", v) for v in val.values())]:
        for k, name in enumerate(data.task_names):
            lab = data.label[data.task_id == k]
            lines.append(
                f"| {split} | {name} | {len(lab)} | {np.mean(lab == 1):.0%} | "
                f"{np.mean(lab == 0):.0%} | {np.mean(lab == 0.5):.0%} |"
            )
    reasons = Counter(str(r) for r in train.rationale if r)
    lines += ["", "Rationales in training (count):", ""]
    lines += [f"- {text}: {n}" for text, n in reasons.most_common()]
    texts = {n: t for d in val.values() for n, t in zip(d.task_names, d.task_texts, strict=True)}
    emb = torch.as_tensor(encoder.encode(list(texts.values())), dtype=torch.float32)
    emb = torch.nn.functional.normalize(emb, dim=-1)
    names = list(texts)
    novel = emb[names.index(NOVEL)]
    lines += ["", f"Cosine similarity of the task texts to {NOVEL}'s ({encoder.spec}):", ""]
    lines += [f"- {n}: {float(emb[i] @ novel):.3f}" for i, n in enumerate(names) if n != NOVEL]
    # R∥ = (φ·ψ̂)(ψ̂·θ): how much of a task's reward can rest on a rationale depends on cos(θ, ψ).
    seen = list(reasons)
    psi = torch.nn.functional.normalize(
        torch.as_tensor(encoder.encode(seen), dtype=torch.float32), dim=-1
    )
    cos = emb @ psi.T  # (tasks, rationales)
    lines += [
        "",
        "Cosine between each task text and the training rationales (mean, min, max; the "
        "aligned reward R∥ = (φ·ψ̂)(ψ̂·θ) scales with it):",
        "",
    ]
    lines += [
        f"- {n}: {float(cos[i].mean()):.3f} ({float(cos[i].min()):.3f} to "
        f"{float(cos[i].max()):.3f})"
        for i, n in enumerate(names)
    ]
    off = psi @ psi.T
    pairs = off[~torch.eye(len(seen), dtype=torch.bool)]
    lines += [
        "",
        f"Cosine between distinct training rationales: mean {float(pairs.mean()):.3f}, "
        f"min {float(pairs.min()):.3f}, max {float(pairs.max()):.3f}.",
    ]
    return lines


def per_pair_correct(model: Any, data: PreferenceData, encoder: LanguageEncoder) -> np.ndarray:
    """(N,) 1.0 where the model orders a counted pair right, 0.0 wrong, NaN for tie labels."""
    pairs = PairTensors(data, encoder)
    ret_a, ret_b = pair_returns(model, pairs)
    correct, counted = correct_mask(ret_a, ret_b, pairs.label)
    out = correct.double().numpy()
    out[~counted.numpy()] = np.nan
    return out


def paired_bootstrap(diff_pairs: np.ndarray, rounds: int, seed: int) -> tuple[float, float]:
    """95% interval of the mean of per-pair differences (NaN pairs dropped)."""
    values = diff_pairs[~np.isnan(diff_pairs)]
    rng = np.random.default_rng(seed)
    means = rng.choice(values, size=(rounds, len(values))).mean(1)
    return float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--updates", type=int, default=900)
    parser.add_argument("--eval-every", type=int, default=150)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--methods", default="bt-multi,rfp,recouple-ec,recouple-ic")
    parser.add_argument("--novel-pairs", type=int, default=1000)
    parser.add_argument("--precision", choices=["fp32", "bf16"], default="fp32")
    parser.add_argument("--encoder", default="minilm")
    parser.add_argument("--data-dir", type=Path, default=Path(".recouple/benchmarks"))
    parser.add_argument(
        "--profile",
        choices=["quick", "paper", "half-trajectories", "half"],
        default="quick",
        help="the suite's data: quick and paper hold the paper's trajectory counts, "
        "half-trajectories (alias half) half of them",
    )
    parser.add_argument(
        "--data-seed", type=int, default=0, help="seeds the trajectories, pairs and labels"
    )
    parser.add_argument(
        "--val-profile",
        choices=["quick", "paper", "half-trajectories", "half"],
        help="validation pairs from this profile's held-out trajectories (default: --profile)",
    )
    parser.add_argument("--out", type=Path, default=Path("results/metaworld_novel"))
    args = parser.parse_args()
    torch.set_num_threads(2)
    start = time.perf_counter()
    encoder = load_language_encoder(args.encoder)
    cache = args.data_dir / "metaworld"
    args.val_profile = args.val_profile or args.profile
    data_seed = args.data_seed
    trained_on = build_metaworld_suite(cache, profile=args.profile, seed=data_seed)
    held_out = build_metaworld_suite(cache, profile=args.val_profile, seed=data_seed)
    large = build_metaworld_suite(
        cache, profile=args.val_profile, seed=data_seed, val_pairs=args.novel_pairs
    )
    # Training pairs of one profile, validation pairs of another's held-out trajectories.
    suite = SimpleNamespace(train=trained_on.train, val=held_out.val)
    val = concat_preferences([suite.val[t] for t in suite.val])
    splits = {"val": val, "novel-large": large.val[NOVEL]}
    methods = args.methods.split(",")
    args.out.mkdir(parents=True, exist_ok=True)
    parts = args.out / "models"  # one CSV + one .npz per trained model: a cut-short run keeps them
    parts.mkdir(exist_ok=True)
    rows: list[dict[str, Any]] = []
    finals: dict[tuple[str, int], dict[str, np.ndarray]] = {}
    train_seconds = 0.0
    bar = tqdm(total=len(methods) * args.seeds, desc="models")
    for seed in range(args.seeds):
        for method in methods:
            stem = parts / f"{method}-seed{seed}-{args.updates}-{args.precision}"
            if not (stem.with_suffix(".csv").is_file() and stem.with_suffix(".npz").is_file()):
                train_one(suite, large, splits, method, seed, args, encoder, stem)
            with open(stem.with_suffix(".csv"), newline="") as fh:
                rows += [
                    {
                        **r,
                        "seed": int(r["seed"]),
                        "update": int(r["update"]),
                        "accuracy": float(r["accuracy"]),
                    }
                    for r in csv.DictReader(fh)
                ]
            with np.load(stem.with_suffix(".npz")) as saved:
                finals[(method, seed)] = {"val": saved["val"], "novel-large": saved["large"]}
                train_seconds += float(saved["seconds"])
            bar.update()
    bar.close()
    minutes = (time.perf_counter() - start) / 60
    _write_csv(args.out / "curve.csv", rows)
    lines = report(rows, finals, methods, args, minutes, train_seconds / 60)
    lines += ["", *data_diagnostics(suite.train, suite.val, encoder)]
    (args.out / "README.md").write_text("\n".join(lines) + "\n")
    plot(rows, methods, args.out / "curve.png", args.novel_pairs)
    print("\n".join(lines))


def train_one(
    suite: Any,
    large: Any,
    splits: dict[str, PreferenceData],
    method: str,
    seed: int,
    args: argparse.Namespace,
    encoder: LanguageEncoder,
    stem: Path,
) -> None:
    """Train one model; write its curve rows (stem.csv) and per-pair correctness (stem.npz)."""
    config = TrainConfig(
        method=method,
        max_updates=args.updates,
        seed=seed,
        eval_every=args.eval_every,
        select="final",
        precision=args.precision,
    )
    start = time.perf_counter()
    trained = fit(suite.train, splits, config, encoder, progress=False).models[None]
    seconds = time.perf_counter() - start
    rows = [{"method": method, "seed": seed, **row} for row in trained.curve_rows(splits)]
    np.savez(
        stem.with_suffix(".npz"),
        val=per_pair_correct(trained.model, suite.val[NOVEL], encoder),
        large=per_pair_correct(trained.model, large.val[NOVEL], encoder),
        seconds=seconds,
    )
    _write_csv(stem.with_suffix(".csv"), rows)


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    tmp.replace(path)


def _mean_std(values: list[float]) -> str:
    return f"{np.mean(values):.3f} ± {np.std(values):.3f}"


def report(
    rows: list[dict[str, Any]],
    finals: dict[tuple[str, int], dict[str, np.ndarray]],
    methods: list[str],
    args: argparse.Namespace,
    minutes: float,
    train_minutes: float,
) -> list[str]:
    """Markdown: the novel task's curve per method, ID mean, and the bootstrap intervals."""
    updates = sorted({r["update"] for r in rows})
    lines = [
        "# Meta-World novel Pick-Place: budget, validation noise, data",
        "",
        f"Command: `python bench/metaworld_novel.py --updates {args.updates} --eval-every "
        f"{args.eval_every} --seeds {args.seeds} --methods {args.methods} --novel-pairs "
        f"{args.novel_pairs} --precision {args.precision} --encoder {args.encoder} "
        f"--profile {args.profile} --val-profile {args.val_profile} --data-seed "
        f"{args.data_seed}`",
        f"Training: {train_minutes:.1f} min summed over the models (this invocation "
        f"{minutes:.1f} min, on a shared 2-core CPU). Training pairs from the "
        f"{args.profile} profile's trajectories, validation pairs from the {args.val_profile} "
        f"profile's held-out ones (data seed {args.data_seed}), "
        f"training seeds 0..{args.seeds - 1}, final weights at each pass (no selection), "
        "batch 256.",
        "",
    ]
    for split, title in (
        ("val", f"{NOVEL} (novel), the table's 100 validation pairs"),
        ("novel-large", f"{NOVEL} (novel), {args.novel_pairs} pairs from the same trajectories"),
    ):
        lines += [f"## {title}", "", "| method | " + " | ".join(map(str, updates)) + " |"]
        lines.append("|---|" + "---|" * len(updates))
        for m in methods:
            cells = [
                _mean_std(
                    [
                        r["accuracy"]
                        for r in rows
                        if (r["method"], r["split"], r["task"], r["update"]) == (m, split, NOVEL, u)
                    ]
                )
                for u in updates
            ]
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Training tasks (mean of the three, the table's validation pairs)", ""]
    lines += ["| method | " + " | ".join(map(str, updates)) + " |", "|---|" + "---|" * len(updates)]
    for m in methods:
        cells = []
        for u in updates:
            per_seed = [
                np.mean(
                    [
                        r["accuracy"]
                        for r in rows
                        if (r["method"], r["split"], r["update"], r["seed"]) == (m, "val", u, s)
                        and r["task"] != NOVEL
                    ]
                )
                for s in range(args.seeds)
            ]
            cells.append(_mean_std(per_seed))
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    if BASELINE in methods:
        lines += [
            "",
            f"## Paired bootstrap at update {updates[-1]}: accuracy − {BASELINE} on {NOVEL}",
            "",
            "Per pair, correctness averaged over seeds; 10,000 resamples of the pairs; 95%.",
            "",
            "| method | 100 pairs: difference [95% interval] | "
            f"{args.novel_pairs} pairs: difference [95% interval] |",
            "|---|---|---|",
        ]
        for m in methods:
            if m == BASELINE:
                continue
            cells = []
            for split in ("val", "novel-large"):
                ours = np.mean([finals[(m, s)][split] for s in range(args.seeds)], 0)
                base = np.mean([finals[(BASELINE, s)][split] for s in range(args.seeds)], 0)
                diff = ours - base
                low, high = paired_bootstrap(diff, 10_000, 0)
                cells.append(f"{np.nanmean(diff):+.3f} [{low:+.3f}, {high:+.3f}]")
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return lines


def plot(rows: list[dict[str, Any]], methods: list[str], path: Path, n_large: int) -> None:
    """Novel-task accuracy against updates, mean ± std over seeds, both validation draws."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, split in zip(axes, ("val", "novel-large"), strict=True):
        for m in methods:
            sel = [r for r in rows if (r["method"], r["split"], r["task"]) == (m, split, NOVEL)]
            updates = sorted({r["update"] for r in sel})
            acc = np.array([[r["accuracy"] for r in sel if r["update"] == u] for u in updates])
            mean, std = acc.mean(1), acc.std(1)
            ax.plot(updates, mean, marker="o", label=m)
            ax.fill_between(updates, mean - std, mean + std, alpha=0.2)
        ax.set_title(f"{NOVEL} (novel), {100 if split == 'val' else n_large} validation pairs")
        ax.set_xlabel("updates")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("reward accuracy")
    axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
