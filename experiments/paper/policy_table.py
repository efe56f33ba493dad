"""``recouple bench paper --table policy-metaworld``: the paper's downstream policy results.

Per training seed s, on the Meta-World suite of ``--table metaworld`` (data seed 0, the same
cache):

1. each reward method of the reward table (BT-Multi, RFP, ReCouPLe-EC, ReCouPLe-IC) is trained
   by the reward table's own code path (:func:`experiments.paper.tables.run_experiment`'s
   configuration: the profile's budget, final weights) with seed s, and its reward accuracy on
   the novel task's validation pairs (pick-place: OOD) is measured;
2. the novel Pick-Place's 4000 play segments are relabelled with each model's per-step reward,
   min-max normalised (``recouple_core.offline.relabel``), and IQL trains a policy with seed s;
3. the baselines on the same play data: BC, and IQL with the environment reward (the ceiling);
4. every final policy is evaluated on the same 20 seeded episodes (seed 1000 + s).

Outputs: results.csv (one row per method and seed), results.md (success mean ± std over seeds,
OOD reward accuracy), results.png (success per method) and scatter.png (OOD reward accuracy
against success of the IQL-with-reward-model runs, Pearson and Spearman over the runs and over
the method means; the paper reports Pearson 0.924 on Meta-World).

Budgets (``POLICY_BUDGETS``): ``quick`` cuts IQL/BC to 40k updates of [128, 128] networks (the
release: 250k, [512, 512]) with the reward table's quick budget; ``paper`` uses the release's
budgets and the reward table's paper budget (for a GPU); ``tiny`` is a smoke test.
"""

from __future__ import annotations

import csv
import json
import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from experiments.paper.policy import POLICY_BUDGETS, PolicyBudget, play_transitions, train_policy
from experiments.paper.tables import (
    BUDGETS,
    MULTI_TASK_METHODS,
    TableContext,
    metaworld_suite,
)
from recouple_core.config import TrainConfig
from recouple_core.dataset import concat_preferences
from recouple_core.encoders.language import LanguageEncoder
from recouple_core.inference import RewardScorer
from recouple_core.offline.relabel import relabel
from recouple_core.training.fit import evaluate, fit

POLICY_TABLES = ("policy-metaworld",)
BASELINES = ("bc", "iql-env")
"""BC of the play data, and IQL with the environment's reward (the ceiling)."""
METHODS = (*BASELINES, *(f"iql-{m}" for m in MULTI_TASK_METHODS))
"""Every row of the table, in its order."""
PAPER_PEARSON = 0.924
"""The paper's Pearson correlation of OOD reward accuracy and success on Meta-World."""


def reward_models(
    suite: Any, method: str, seed: int, updates: int, encoder: LanguageEncoder, device: str
) -> tuple[RewardScorer, float]:
    """Train ``method`` as the reward table does; its scorer and novel-task reward accuracy."""
    from recouple_core.simulators.metaworld.tasks import NOVEL_TASK

    val = concat_preferences([suite.val[t] for t in suite.val])
    config = TrainConfig(
        method=method,
        max_updates=updates,
        seed=seed,
        eval_every=updates,
        select="final",
        device=device,
    )
    result = fit(suite.train, {"val": val}, config, encoder, progress=False)
    accuracy = evaluate(result, {"val": val}, encoder)["val"][NOVEL_TASK]
    return RewardScorer(result.models[None].model, encoder), float(accuracy)


def reward_diagnostics(data: Any) -> dict[str, float]:
    """How a (relabelled) reward on the play data relates to the environment's there.

    Training-side numbers only (no evaluation episode): the normalised reward's mean and std
    (its scale sets the size of IQL's values, about mean / (1 - 0.99)), and the Spearman rank
    correlation with the environment reward per transition and per play segment (its return).
    """
    from scipy.stats import spearmanr

    rewards = np.asarray(data.rewards, dtype=np.float64)
    env = np.asarray(data.env_rewards, dtype=np.float64)
    episodes = np.asarray(data.episode)
    segment = np.bincount(episodes, weights=rewards)
    segment_env = np.bincount(episodes, weights=env)

    def rank_corr(x: np.ndarray, y: np.ndarray) -> float:
        ok = float(np.ptp(x)) > 0 and float(np.ptp(y)) > 0
        return float(spearmanr(x, y).statistic) if ok else float("nan")

    return {
        "reward_mean": float(rewards.mean()),
        "reward_std": float(rewards.std()),
        "step_spearman_env": rank_corr(rewards, env),
        "segment_spearman_env": rank_corr(segment, segment_env),
    }


DIAGNOSTICS = ("reward_mean", "reward_std", "step_spearman_env", "segment_spearman_env")


def reward_model_view(data: Any) -> Any:
    """``data`` as the reward models saw their training pairs: the goal slots zeroed.

    The Meta-World suite stores observations with the goal hidden and the reward models are
    trained on those; a goal-visible policy's play data fills the slots, which the models'
    z-scoring (std 0 there, clamped at 1e-6) would blow up to ~1e5 and let dominate the reward.
    """
    from recouple_core.simulators.metaworld.episode import GOAL_SLICE

    if str(data.meta.get("observation", "goal-hidden")) == "goal-hidden":
        return data
    obs, next_obs = data.obs.copy(), data.next_obs.copy()
    obs[:, GOAL_SLICE] = 0.0
    next_obs[:, GOAL_SLICE] = 0.0
    return replace(
        data, obs=obs, next_obs=next_obs, meta={**data.meta, "observation": "goal-hidden"}
    )


def run_seed(
    suite: Any,
    play: Any,
    seed: int,
    *,
    budget: PolicyBudget,
    reward_updates: int,
    encoder: LanguageEncoder,
    device: str,
    policy_dir: Path,
    workers: int,
    bar: Any,
    methods: Sequence[str] = METHODS,
) -> list[dict[str, Any]]:
    """The policies of ``methods`` (default: every row) for training seed ``seed``: rows of
    success and reward accuracy. A reward model is trained only where its row is asked for."""
    from recouple_core.simulators.metaworld.tasks import NOVEL_TASK

    rows = []

    def policy(method: str, data: Any, algo: str, accuracy: float | None) -> None:
        run = train_policy(
            data,
            algo,
            seed,
            budget,
            policy_dir / f"{method}-seed{seed}",
            task=NOVEL_TASK,
            workers=workers,
        )
        rows.append(
            {
                "method": method,
                "seed": seed,
                "success": run["success"],
                "mean_return": run["mean_return"],
                "ood_accuracy": accuracy,
                "train_s": run["train_s"],
                "eval_s": run["eval_s"],
                "curve": run["curve"],
                **(reward_diagnostics(data) if algo == "iql" else {}),
            }
        )
        if not bar.disable:
            acc = "" if accuracy is None else f", OOD reward accuracy {accuracy:.3f}"
            bar.write(f"{method} seed {seed}: success {run['success']:.2f}{acc}", file=bar.fp)
        bar.update()

    if "bc" in methods:
        policy("bc", play, "bc", None)
    if "iql-env" in methods:
        policy("iql-env", play, "iql", None)
    for method in MULTI_TASK_METHODS:
        if f"iql-{method}" not in methods:
            continue
        scorer, accuracy = reward_models(suite, method, seed, reward_updates, encoder, device)
        # The model scores the observations it was trained on (goal hidden); the policy
        # learns from the same transitions as it observes them.
        scored = relabel(scorer, reward_model_view(play), source=f"{method} seed {seed}")
        relabelled = play.with_rewards(scored.rewards, relabelled=scored.meta["relabelled"])
        policy(f"iql-{method}", relabelled, "iql", accuracy)
    return rows


def correlations(rows: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """Pearson and Spearman of OOD reward accuracy vs success: over runs and method means.

    Values are NaN where fewer than three points exist or either variable is constant.
    """
    from scipy.stats import pearsonr, spearmanr

    runs = [r for r in rows if r["ood_accuracy"] is not None]
    methods = sorted({r["method"] for r in runs})
    means = [
        (
            float(np.mean([r["ood_accuracy"] for r in runs if r["method"] == m])),
            float(np.mean([r["success"] for r in runs if r["method"] == m])),
        )
        for m in methods
    ]
    out: dict[str, float] = {}
    run_points = [(float(r["ood_accuracy"]), float(r["success"])) for r in runs]
    for name, points in (("runs", run_points), ("means", means)):
        x = np.asarray([p[0] for p in points], dtype=float)
        y = np.asarray([p[1] for p in points], dtype=float)
        ok = len(points) >= 3 and float(np.ptp(x)) > 0 and float(np.ptp(y)) > 0
        out[f"pearson_{name}"] = float(pearsonr(x, y).statistic) if ok else float("nan")
        out[f"spearman_{name}"] = float(spearmanr(x, y).statistic) if ok else float("nan")
        out[f"n_{name}"] = float(len(points))
    return out


def _method_order(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    seen: dict[str, None] = {}
    for r in rows:
        seen.setdefault(r["method"], None)
    return list(seen)


def write_policy_report(
    rows: Sequence[Mapping[str, Any]], out_dir: Path, notes: Sequence[str]
) -> dict[str, Path]:
    """OUT/results.{csv,md,png} and OUT/scatter.png of the policy table."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {k: out_dir / f"results.{k}" for k in ("csv", "md", "png")}
    paths["scatter"] = out_dir / "scatter.png"
    columns = ["method", "seed", "success", "mean_return", "ood_accuracy", "train_s", "eval_s"]
    columns += list(DIAGNOSTICS)
    with paths["csv"].open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            acc = r["ood_accuracy"]
            diagnostics = {k: f"{r[k]:.4f}" if k in r else "" for k in DIAGNOSTICS}
            writer.writerow(
                {**r, "ood_accuracy": "" if acc is None else f"{acc:.4f}", **diagnostics}
            )
    corr = correlations(rows)
    lines = [
        "| method | success (mean ± std) | per seed | OOD reward accuracy (mean ± std) |",
        "|---|---|---|---|",
    ]
    for method in _method_order(rows):
        runs = [r for r in rows if r["method"] == method]
        rates = [r["success"] for r in runs]
        accs = [r["ood_accuracy"] for r in runs if r["ood_accuracy"] is not None]
        acc = f"{np.mean(accs):.3f} ± {np.std(accs):.3f}" if accs else "–"
        lines.append(
            f"| {method} | {np.mean(rates):.3f} ± {np.std(rates):.3f} | "
            + ", ".join(f"{v:.2f}" for v in rates)
            + f" | {acc} |"
        )
    corr_line = (
        f"OOD reward accuracy vs success (IQL with a reward model): Pearson "
        f"{corr['pearson_runs']:.3f}, Spearman {corr['spearman_runs']:.3f} over "
        f"{corr['n_runs']:.0f} runs; Pearson {corr['pearson_means']:.3f}, Spearman "
        f"{corr['spearman_means']:.3f} over {corr['n_means']:.0f} method means "
        f"(the paper: Pearson {PAPER_PEARSON}). scatter.png"
    )
    diag = [
        "Each IQL run's reward on the play data (training side; mean over seeds): the "
        "normalised reward's mean and std, and its Spearman correlation with the environment "
        "reward per transition and per segment return.",
        "",
        "| method | reward mean | reward std | Spearman with env, per step | per segment |",
        "|---|---|---|---|---|",
    ]
    for method in _method_order(rows):
        runs = [r for r in rows if r["method"] == method and "reward_mean" in r]
        if runs:
            diag.append(
                f"| {method} | "
                + " | ".join(f"{np.mean([r[k] for r in runs]):.3f}" for k in DIAGNOSTICS)
                + " |"
            )
    text = ["# Paper table: policy-metaworld", "", *notes, "", *lines, "", corr_line, ""]
    text += diag
    paths["md"].write_text("\n".join(text) + "\n")
    _plot_success(rows, paths["png"])
    _plot_scatter(rows, corr, paths["scatter"])
    return paths


def _plot_success(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = _method_order(rows)
    rates = [[r["success"] for r in rows if r["method"] == m] for m in methods]
    fig, ax = plt.subplots(figsize=(max(5.0, 1.1 * len(methods)), 3.5))
    ax.bar(methods, [np.mean(v) for v in rates], yerr=[np.std(v) for v in rates], capsize=3)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (Pick-Place)")
    ax.set_title("final policies, mean ± std over seeds", fontsize=9)
    ax.tick_params(axis="x", labelsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_scatter(rows: Sequence[Mapping[str, Any]], corr: Mapping[str, float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4))
    for method in _method_order(rows):
        runs = [r for r in rows if r["method"] == method and r["ood_accuracy"] is not None]
        if runs:
            ax.scatter(
                [r["ood_accuracy"] for r in runs], [r["success"] for r in runs], label=method
            )
    ax.set_xlabel("OOD reward accuracy (pick-place validation pairs)")
    ax.set_ylabel("IQL success rate")
    ax.set_title(
        f"Pearson {corr['pearson_runs']:.2f}, Spearman {corr['spearman_runs']:.2f} "
        f"({corr['n_runs']:.0f} runs)",
        fontsize=9,
    )
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _notes(
    *,
    budget: PolicyBudget,
    reward_description: str,
    seeds: Sequence[int],
    play: Mapping[str, Any],
    observation: str,
    command: str,
    timing: str,
    partial: str = "",
) -> list[str]:
    """The report's lines above the table."""
    from recouple_core.simulators.metaworld.tasks import NOVEL_TASK

    composition = ", ".join(f"{k} {v}" for k, v in play["composition"].items())
    notes = [
        partial,
        f"Command: `{command}`" if command else "",
        f"Policy budget: {budget.description}. Reward models: {reward_description}.",
        f"Seeds: {list(seeds)} (reward model and policy seed; data seed 0); evaluation "
        "episodes seeded 1000 + seed, the same for every method; final policies, nothing "
        "selected on evaluation episodes.",
        f"Play data: {NOVEL_TASK}'s {play['segments']} segments of T = "
        f"{play['segment_length']} ({composition} by source episode); policy "
        f"observation {observation} (the reward models see the goal hidden).",
        timing,
    ]
    return [n for n in notes if n]


def part_name(seeds: Sequence[int], methods: Sequence[str]) -> str:
    """The file name of one part of a split run (``--only-seed`` / ``--methods``)."""
    which = "all" if list(methods) == list(METHODS) else "-".join(methods)
    return f"seed-{'-'.join(str(s) for s in seeds)}-{which}.json"


def run_policy_table(
    name: str,
    *,
    profile: str,
    seeds: Sequence[int],
    out_dir: Path,
    cache_dir: Path,
    encoder: LanguageEncoder,
    device: str = "cpu",
    progress: bool = True,
    command: str = "",
    observation: str = "goal-visible",
    policy_dir: Path | None = None,
    workers: int = 2,
    methods: Sequence[str] | None = None,
    part: bool = False,
) -> dict[str, Path]:
    """Build the data, train the reward models and the policies, write the report.

    The report is rewritten after every seed (a stopped run keeps its finished seeds, marked
    partial).

    Args:
        methods: The rows to run (default :data:`METHODS`, all of them).
        part: Run one part of a split table: write its rows, timings and settings to
            ``out_dir/parts/`` (:func:`part_name`) instead of the report, for
            :func:`merge_policy_parts` (several parts can run side by side).
    """
    from recouple_core.simulators.metaworld.tasks import NOVEL_TASK

    if name not in POLICY_TABLES:
        raise ValueError(f"unknown policy table {name!r}; known: {', '.join(POLICY_TABLES)}")
    methods = list(METHODS if methods is None else methods)
    unknown = sorted(set(methods) - set(METHODS))
    if unknown or not methods:
        raise ValueError(f"methods: unknown {unknown}; known: {', '.join(METHODS)}")
    methods = [m for m in METHODS if m in methods]
    budget, reward_budget = POLICY_BUDGETS[profile], BUDGETS[profile]
    ctx = TableContext(cache_dir, profile, reward_budget, progress, device)
    started = time.time()
    start = time.perf_counter()
    suite = metaworld_suite(ctx)
    play = play_transitions(
        suite.episodes[(NOVEL_TASK, "train")],
        NOVEL_TASK,
        segments=len(suite.play[NOVEL_TASK]),
        suite_seed=int(suite.manifest["seed"]),
        observation=observation,
    )
    data_seconds = time.perf_counter() - start
    play_meta = {k: play.meta[k] for k in ("segments", "segment_length", "composition")}
    policy_dir = policy_dir or cache_dir / "policies" / f"{name}-{profile}"
    bar = tqdm(total=len(methods) * len(seeds), desc=f"{name} policies", disable=not progress)
    rows: list[dict[str, Any]] = []
    paths: dict[str, Path] = {}
    for done, seed in enumerate(seeds, 1):
        rows += run_seed(
            suite,
            play,
            seed,
            budget=budget,
            reward_updates=reward_budget.metaworld,
            encoder=encoder,
            device=device,
            policy_dir=policy_dir,
            workers=workers,
            bar=bar,
            methods=methods,
        )
        seconds = time.perf_counter() - start
        if part:
            record = {
                "table": name,
                "profile": profile,
                "observation": observation,
                "seeds": list(seeds[:done]),
                "methods": methods,
                "finished": done == len(seeds),
                "command": command,
                "play": play_meta,
                "started": started,
                "ended": time.time(),
                "wall_s": round(seconds, 1),
                "data_s": round(data_seconds, 1),
                "rows": rows,
            }
            target = out_dir / "parts" / part_name(seeds, methods)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(json.dumps(record, indent=1, default=float))
            paths = {"part": target}
            continue
        partial = (
            f"Partial: seeds {list(seeds[:done])} of {list(seeds)} finished."
            if done < len(seeds)
            else ""
        )
        timing = (
            f"Wall time: {seconds / 60:.1f} min ({data_seconds / 60:.1f} min building/loading "
            "data)."
        )
        notes = _notes(
            budget=budget,
            reward_description=reward_budget.description,
            seeds=seeds,
            play=play_meta,
            observation=observation,
            command=command,
            timing=timing,
            partial=partial,
        )
        paths = write_policy_report(rows, out_dir, notes)
    bar.close()
    return paths


def merge_policy_parts(out_dir: Path, *, command: str = "") -> dict[str, Path]:
    """The report of a split run: every ``out_dir/parts/*.json`` of :func:`run_policy_table`.

    Rows are ordered by seed, then as :data:`METHODS`; a (method, seed) found in two parts is
    an error. The wall time is the span from the first part's start to the last part's end
    (parts side by side), beside the sum of the parts' own wall times.
    """
    files = sorted((out_dir / "parts").glob("*.json"))
    if not files:
        raise FileNotFoundError(f"no {out_dir / 'parts'}/*.json to merge")
    parts = [json.loads(f.read_text()) for f in files]
    settings = {(p["table"], p["profile"], p["observation"]) for p in parts}
    if len(settings) != 1:
        raise ValueError(f"parts of different tables, profiles or observations: {settings}")
    ((_, profile, observation),) = settings
    rows = [r for p in parts for r in p["rows"]]
    keys = [(r["method"], r["seed"]) for r in rows]
    if len(set(keys)) != len(keys):
        raise ValueError(f"a (method, seed) appears in two parts: {sorted(keys)}")
    rows.sort(key=lambda r: (r["seed"], METHODS.index(r["method"])))
    seeds = sorted({r["seed"] for r in rows})
    missing = [(m, s) for s in seeds for m in METHODS if (m, s) not in set(keys)]
    unfinished = [f.name for f, p in zip(files, parts, strict=True) if not p["finished"]]
    partial = ""
    if missing or unfinished:
        partial = "Partial: " + "; ".join(
            x
            for x in (
                "missing " + ", ".join(f"{m} seed {s}" for m, s in missing) if missing else "",
                "unfinished parts " + ", ".join(unfinished) if unfinished else "",
            )
            if x
        )
        partial += "."
    span = max(p["ended"] for p in parts) - min(p["started"] for p in parts)
    timing = (
        f"Wall time: {span / 60:.1f} min from the first part's start to the last part's end, "
        f"{len(parts)} parts side by side (their own wall times: "
        + ", ".join(f"{f.stem} {p['wall_s'] / 60:.1f}" for f, p in zip(files, parts, strict=True))
        + " min)."
    )
    commands = [p["command"] for p in parts if p["command"]]
    templates = {
        re.sub(r"--methods \S+", "--methods M", re.sub(r"--only-seed \S+", "--only-seed S", c))
        for c in commands
    }
    if len(templates) == 1 and len(commands) > 1:
        part_commands = f"{len(commands)} of `{templates.pop()}`, S and M as the parts' names"
    else:
        part_commands = "; ".join(f"`{c}`" for c in commands)
    notes = _notes(
        budget=POLICY_BUDGETS[profile],
        reward_description=BUDGETS[profile].description,
        seeds=seeds,
        play=parts[0]["play"],
        observation=observation,
        command=command,
        timing=timing,
        partial=partial,
    )
    if part_commands:
        notes.insert(1 if partial else 0, f"Parts: {part_commands}.")
    return write_policy_report(rows, out_dir, notes)
