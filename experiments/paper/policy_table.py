"""``recouple bench paper --table policy-metaworld|policy-maniskill``: the paper's downstream
policy results.

Per training seed s:

1. each reward method of the reward table (BT-Multi, RFP, ReCouPLe-EC, ReCouPLe-IC) is trained
   by the reward table's own code path (:func:`experiments.paper.tables.run_experiment`'s
   configuration: the profile's budget, final weights) with seed s, and its reward accuracy on
   each policy task's OOD validation pairs is measured;
2. each policy task's play data is relabelled with each model's per-step reward, min-max
   normalised (``recouple_core.offline.relabel``), and IQL trains a policy with seed s;
3. the baselines on the same play data: BC, and IQL with the environment reward (the ceiling);
4. every final policy is evaluated on the same 20 seeded episodes (seed 1000 + s).

The tables (:data:`POLICY_TABLES`):

- ``policy-metaworld``: the Meta-World suite of ``--table metaworld`` (data seed 0, the same
  cache); the novel Pick-Place's 4000 play segments; its OOD pairs are pick-place's validation
  pairs; policies observe the goal (``observation``) while the models see it hidden.
- ``policy-maniskill``: the 4-task ManiSkill state suite of ``--table maniskill`` (data seed 0,
  the same cache) trains the models; the policy tasks are the colour-swapped Pick and Pull
  (``recouple_core.simulators.maniskill.play``: oracle play data at four levels of
  optimality, 250 episodes each); the OOD pairs are the swapped validation pairs of each task.

Outputs: results.csv (one row per task, method and seed), results.md (success mean ± std over
seeds, OOD reward accuracy), results.png (success per method) and scatter.png (OOD reward
accuracy against success of the IQL-with-reward-model runs, Pearson and Spearman over the runs
and over the method means, per task and over all; the paper reports Pearson 0.924 on
Meta-World).

Budgets (``POLICY_BUDGETS``, ``MANISKILL_POLICY_BUDGETS``): ``quick`` cuts IQL/BC to 40k
(Meta-World) or 20k (ManiSkill) updates of [128, 128] networks (the release: 250k / 150k,
[512, 512]) with the reward table's quick budget; ``paper`` uses the release's budgets and the
reward table's paper budget (for a GPU); ``tiny`` is a smoke test.
"""

from __future__ import annotations

import csv
import functools
import json
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from experiments.paper.policy import (
    MANISKILL_POLICY_BUDGETS,
    POLICY_BUDGETS,
    PolicyBudget,
    play_transitions,
    train_policy,
)
from experiments.paper.tables import (
    BUDGETS,
    FOUR_TASK,
    MULTI_TASK_METHODS,
    TableContext,
    _maniskill_pairs,
    metaworld_suite,
)
from recouple_core.config import TrainConfig
from recouple_core.dataset import concat_preferences
from recouple_core.encoders.language import LanguageEncoder
from recouple_core.inference import RewardScorer
from recouple_core.offline.relabel import relabel
from recouple_core.training.fit import evaluate, fit

POLICY_TABLES = ("policy-metaworld", "policy-maniskill")
BASELINES = ("bc", "iql-env")
"""BC of the play data, and IQL with the environment's reward (the ceiling)."""
METHODS = (*BASELINES, *(f"iql-{m}" for m in MULTI_TASK_METHODS))
"""Every row of the table, in its order."""
PAPER_PEARSON = 0.924
"""The paper's Pearson correlation of OOD reward accuracy and success on Meta-World."""


@dataclass(frozen=True)
class PolicySetting:
    """What a policy table trains on: the reward models' pairs and each policy task's play data.

    Attributes:
        table: The table's name.
        suite: ``metaworld`` or ``maniskill`` (where the policies are evaluated).
        pairs: Gives the reward models' training pairs and the validation pairs holding each
            policy task's OOD pairs (accuracy per task); called only when a reward model is
            trained (a part of baselines alone does not build the reward suite).
        updates: Updates per reward model.
        plays: Each policy task's play data, the environment reward min-max normalised.
        budget: The policies' budget.
        observation: What the policies observe.
    """

    table: str
    suite: str
    pairs: Callable[[], tuple[Any, Any]]
    updates: int
    plays: Mapping[str, Any]
    budget: PolicyBudget
    observation: str

    @property
    def tasks(self) -> list[str]:
        """The policy tasks, in the table's order."""
        return list(self.plays)

    def policy_name(self, task: str, method: str, seed: int) -> str:
        """The policy checkpoint's folder name (the task named when the table has several)."""
        name = f"{method}-seed{seed}"
        return name if len(self.plays) == 1 else f"{task}-{name}"


def reward_models(
    setting: PolicySetting, method: str, seed: int, encoder: LanguageEncoder, device: str
) -> tuple[RewardScorer, dict[str, float]]:
    """Train ``method`` as the reward table does; its scorer and each policy task's OOD reward
    accuracy."""
    config = TrainConfig(
        method=method,
        max_updates=setting.updates,
        seed=seed,
        eval_every=setting.updates,
        select="final",
        device=device,
    )
    train, val = setting.pairs()
    result = fit(train, {"val": val}, config, encoder, progress=False)
    accuracy = evaluate(result, {"val": val}, encoder)["val"]
    scorer = RewardScorer(result.models[None].model, encoder)
    return scorer, {task: float(accuracy[task]) for task in setting.tasks}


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
    setting: PolicySetting,
    seed: int,
    *,
    encoder: LanguageEncoder,
    device: str,
    policy_dir: Path,
    workers: int,
    bar: Any,
    methods: Sequence[str] = METHODS,
) -> list[dict[str, Any]]:
    """The policies of ``methods`` (default: every row) for training seed ``seed`` on every
    policy task: rows of success and reward accuracy. A reward model is trained only where one
    of its rows is asked for, once for all the tasks."""
    rows = []

    def policy(task: str, method: str, data: Any, algo: str, accuracy: float | None) -> None:
        run = train_policy(
            data,
            algo,
            seed,
            setting.budget,
            policy_dir / setting.policy_name(task, method, seed),
            task=task,
            workers=workers,
            suite=setting.suite,
        )
        rows.append(
            {
                "task": task,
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
            bar.write(
                f"{task} {method} seed {seed}: success {run['success']:.2f}{acc}", file=bar.fp
            )
        bar.update()

    for task, play in setting.plays.items():
        if "bc" in methods:
            policy(task, "bc", play, "bc", None)
        if "iql-env" in methods:
            policy(task, "iql-env", play, "iql", None)
    for method in MULTI_TASK_METHODS:
        if f"iql-{method}" not in methods:
            continue
        plays, accuracies = relabelled_plays(setting, method, seed, encoder, device)
        for task, relabelled in plays.items():
            policy(task, f"iql-{method}", relabelled, "iql", accuracies[task])
    return rows


def relabelled_plays(
    setting: PolicySetting, method: str, seed: int, encoder: LanguageEncoder, device: str
) -> tuple[dict[str, Any], dict[str, float]]:
    """Every policy task's play data relabelled by ``method``'s reward model of seed ``seed``.

    One model (:func:`reward_models`) serves every task. The model scores the observations it
    was trained on (Meta-World: the goal hidden); the policy learns from the same transitions
    as it observes them.

    Returns:
        Task → its play data with the model's min-max normalised rewards, and task → the
        model's OOD reward accuracy there.
    """
    scorer, accuracies = reward_models(setting, method, seed, encoder, device)
    plays = {}
    for task, play in setting.plays.items():
        seen = reward_model_view(play) if setting.suite == "metaworld" else play
        scored = relabel(scorer, seen, source=f"{method} seed {seed}")
        plays[task] = play.with_rewards(scored.rewards, relabelled=scored.meta["relabelled"])
    return plays, accuracies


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


def _task_order(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    seen: dict[str, None] = {}
    for r in rows:
        seen.setdefault(r["task"], None)
    return list(seen)


def _correlation_line(corr: Mapping[str, float], where: str) -> str:
    def pair(name: str) -> str:
        pearson, spearman = corr[f"pearson_{name}"], corr[f"spearman_{name}"]
        if np.isnan(pearson):
            # The reader is told why, not shown "nan".
            return "undefined (fewer than 3 points, or success or accuracy the same in all)"
        return f"Pearson {pearson:.3f}, Spearman {spearman:.3f}"

    return (
        f"OOD reward accuracy vs success (IQL with a reward model{where}): "
        f"{pair('runs')} over {corr['n_runs']:.0f} runs; "
        f"{pair('means')} over {corr['n_means']:.0f} method means"
    )


def write_policy_report(
    rows: Sequence[Mapping[str, Any]], out_dir: Path, notes: Sequence[str], table: str
) -> dict[str, Path]:
    """OUT/results.{csv,md,png} and OUT/scatter.png of the policy table ``table``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {k: out_dir / f"results.{k}" for k in ("csv", "md", "png")}
    paths["scatter"] = out_dir / "scatter.png"
    columns = ["task", "method", "seed", "success", "mean_return", "ood_accuracy", "train_s"]
    columns += ["eval_s", *DIAGNOSTICS]
    with paths["csv"].open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            acc = r["ood_accuracy"]
            diagnostics = {k: f"{r[k]:.4f}" if k in r else "" for k in DIAGNOSTICS}
            writer.writerow(
                {**r, "ood_accuracy": "" if acc is None else f"{acc:.4f}", **diagnostics}
            )
    tasks = _task_order(rows)
    lines = [
        "| task | method | success (mean ± std) | per seed | OOD reward accuracy (mean ± std) |",
        "|---|---|---|---|---|",
    ]
    for task in tasks:
        for method in _method_order(rows):
            runs = [r for r in rows if r["method"] == method and r["task"] == task]
            if not runs:
                continue
            rates = [r["success"] for r in runs]
            accs = [r["ood_accuracy"] for r in runs if r["ood_accuracy"] is not None]
            acc = f"{np.mean(accs):.3f} ± {np.std(accs):.3f}" if accs else "–"
            lines.append(
                f"| {task} | {method} | {np.mean(rates):.3f} ± {np.std(rates):.3f} | "
                + ", ".join(f"{v:.2f}" for v in rates)
                + f" | {acc} |"
            )
    corr = correlations(rows)
    corr_lines = []
    if len(tasks) > 1:
        for task in tasks:
            line = _correlation_line(correlations([r for r in rows if r["task"] == task]), "")
            corr_lines.append(line.replace("model):", f"model, {task}):") + ".")
        corr_lines.append(_correlation_line(corr, ", every task").rstrip() + ". scatter.png")
    else:
        paper = f" (the paper: Pearson {PAPER_PEARSON})" if table == "policy-metaworld" else ""
        corr_lines.append(_correlation_line(corr, "") + f"{paper}. scatter.png")
    diag = [
        "Each IQL run's reward on the play data (training side; mean over seeds): the "
        "normalised reward's mean and std, and its Spearman correlation with the environment "
        "reward per transition and per segment return.",
        "",
        "| task | method | reward mean | reward std | Spearman with env, per step | per segment |",
        "|---|---|---|---|---|---|",
    ]
    for task in tasks:
        for method in _method_order(rows):
            runs = [
                r
                for r in rows
                if r["method"] == method and r["task"] == task and "reward_mean" in r
            ]
            if runs:
                diag.append(
                    f"| {task} | {method} | "
                    + " | ".join(f"{np.mean([r[k] for r in runs]):.3f}" for k in DIAGNOSTICS)
                    + " |"
                )
    text = [f"# Paper table: {table}", "", *notes, "", *lines, ""]
    for line in corr_lines:
        text += [line, ""]
    text += diag
    paths["md"].write_text("\n".join(text) + "\n")
    _plot_success(rows, paths["png"])
    _plot_scatter(rows, corr, paths["scatter"])
    return paths


def _plot_success(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods, tasks = _method_order(rows), _task_order(rows)
    fig, axes = plt.subplots(
        1, len(tasks), figsize=(max(5.0, 1.1 * len(methods)) * len(tasks), 3.5), squeeze=False
    )
    for ax, task in zip(axes[0], tasks, strict=True):
        rates = [
            [r["success"] for r in rows if r["method"] == m and r["task"] == task] for m in methods
        ]
        ax.bar(
            methods,
            [np.mean(v) if v else 0.0 for v in rates],
            yerr=[np.std(v) if v else 0.0 for v in rates],
            capsize=3,
        )
        ax.set_ylim(0, 1.05)
        ax.set_ylabel(f"success rate ({task})")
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
    tasks = _task_order(rows)
    markers = dict(zip(tasks, "osD^v", strict=False))
    colours = {m: f"C{i}" for i, m in enumerate(_method_order(rows))}
    for task in tasks:
        for method in _method_order(rows):
            runs = [
                r
                for r in rows
                if r["method"] == method and r["task"] == task and r["ood_accuracy"] is not None
            ]
            if runs:
                ax.scatter(
                    [r["ood_accuracy"] for r in runs],
                    [r["success"] for r in runs],
                    label=method if len(tasks) == 1 else f"{task} {method}",
                    color=colours[method],
                    marker=markers.get(task, "o"),
                )
    ax.set_xlabel("OOD reward accuracy (the task's validation pairs)")
    ax.set_ylabel("IQL success rate")
    ax.set_title(
        f"Pearson {corr['pearson_runs']:.2f}, Spearman {corr['spearman_runs']:.2f} "
        f"({corr['n_runs']:.0f} runs)",
        fontsize=9,
    )
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _notes(
    *,
    setting_line: str,
    budget: PolicyBudget,
    reward_description: str,
    seeds: Sequence[int],
    command: str,
    timing: str,
    partial: str = "",
) -> list[str]:
    """The report's lines above the table."""
    notes = [
        partial,
        f"Command: `{command}`" if command else "",
        f"Policy budget: {budget.description}. Reward models: {reward_description}.",
        f"Seeds: {list(seeds)} (reward model and policy seed; data seed 0); evaluation "
        "episodes seeded 1000 + seed, the same for every method; final policies, nothing "
        "selected on evaluation episodes.",
        setting_line,
        timing,
    ]
    return [n for n in notes if n]


def play_line(table: str, play: Mapping[str, Any], observation: str) -> str:
    """The report's line on the play data (``play``: task -> its meta entries)."""
    if table == "policy-metaworld":
        ((task, meta),) = play.items()
        composition = ", ".join(f"{k} {v}" for k, v in meta["composition"].items())
        return (
            f"Play data: {task}'s {meta['segments']} segments of T = {meta['segment_length']} "
            f"({composition} by source episode); policy observation {observation} (the "
            "reward models see the goal hidden)."
        )
    parts = []
    for task, meta in play.items():
        composition = ", ".join(
            f"{k} {v} ({meta['source_success'][k]:.0%} succeed)"
            for k, v in meta["composition"].items()
        )
        parts.append(
            f"{task}: {meta['segments']} episodes of T = {meta['segment_length']}, {composition}"
        )
    return (
        "Play data in the colour-swapped tasks (policies and reward models see the 52-d state; "
        "the environment reward is the larger cube's sparse success): " + "; ".join(parts) + "."
    )


def part_name(seeds: Sequence[int], methods: Sequence[str]) -> str:
    """The file name of one part of a split run (``--only-seed`` / ``--methods``)."""
    which = "all" if list(methods) == list(METHODS) else "-".join(methods)
    return f"seed-{'-'.join(str(s) for s in seeds)}-{which}.json"


PLAY_EPISODES = {"tiny": 2, "quick": 250, "paper": 250}
"""ManiSkill play episodes per source and task, per profile."""


def policy_setting(
    name: str,
    ctx: TableContext,
    *,
    observation: str,
    workers: int,
    tasks: Sequence[str] | None = None,
) -> PolicySetting:
    """Build (or load from the cache) what the table ``name`` trains on.

    ``tasks``: the ManiSkill policy tasks to run (default both, ``POLICY_TASKS``).
    """
    reward_budget = BUDGETS[ctx.profile]
    if name == "policy-metaworld":
        from recouple_core.simulators.metaworld.tasks import NOVEL_TASK

        if tasks is not None and list(tasks) != [NOVEL_TASK]:
            raise ValueError(f"tasks: {name} has one policy task, {NOVEL_TASK}")
        suite = metaworld_suite(ctx)
        play = play_transitions(
            suite.episodes[(NOVEL_TASK, "train")],
            NOVEL_TASK,
            segments=len(suite.play[NOVEL_TASK]),
            suite_seed=int(suite.manifest["seed"]),
            observation=observation,
        )
        return PolicySetting(
            name,
            "metaworld",
            lambda: (suite.train, concat_preferences([suite.val[t] for t in suite.val])),
            reward_budget.metaworld,
            {NOVEL_TASK: play},
            _budget(name, ctx.profile),
            observation,
        )
    if name == "policy-maniskill":
        from recouple_core.offline.relabel import minmax_normalise
        from recouple_core.simulators.maniskill import play as maniskill_play

        @functools.cache
        def pairs() -> tuple[Any, Any]:
            four = _maniskill_pairs(ctx, FOUR_TASK)
            return four.train, four.ood

        plays = {}
        chosen = list(maniskill_play.POLICY_TASKS if tasks is None else tasks)
        if not chosen or set(chosen) - set(maniskill_play.POLICY_TASKS):
            raise ValueError(
                f"tasks: expected some of {', '.join(maniskill_play.POLICY_TASKS)}, got {chosen}"
            )
        for task in (t for t in maniskill_play.POLICY_TASKS if t in chosen):
            data = maniskill_play.play_transitions(
                task,
                episodes_per_source=PLAY_EPISODES[ctx.profile],
                seed=0,
                cache_dir=ctx.cache_dir / "maniskill-play",
                workers=workers,
                progress=ctx.progress,
            )
            plays[task] = data.with_rewards(
                minmax_normalise(data.env_rewards), reward="environment, min-max"
            )
        return PolicySetting(
            name,
            "maniskill",
            pairs,
            reward_budget.maniskill,
            plays,
            _budget(name, ctx.profile),
            "state",
        )
    raise ValueError(f"unknown policy table {name!r}; known: {', '.join(POLICY_TABLES)}")


PLAY_KEYS = ("segments", "segment_length", "composition", "source_success")


def _play_meta(setting: PolicySetting) -> dict[str, Any]:
    return {
        task: {k: play.meta[k] for k in PLAY_KEYS if k in play.meta}
        for task, play in setting.plays.items()
    }


def _budget(
    table: str,
    profile: str,
    steps: int | None = None,
    hidden: Sequence[int] | None = None,
) -> PolicyBudget:
    """The policies' budget of ``table`` at ``profile``, with ``steps`` updates and ``hidden``
    widths instead of the profile's where given and different (the description says so)."""
    budget = (MANISKILL_POLICY_BUDGETS if table == "policy-maniskill" else POLICY_BUDGETS)[profile]
    steps = budget.steps if steps is None else int(steps)
    hidden = budget.hidden if hidden is None else tuple(int(h) for h in hidden)
    if (steps, hidden) == (budget.steps, budget.hidden):
        return budget
    return replace(
        budget,
        steps=steps,
        hidden=hidden,
        description=f"{budget.description}; overridden to {steps} IQL/BC updates at "
        f"{list(hidden)} (--policy-steps, --policy-hidden)",
    )


def _budget_tag(budget: PolicyBudget, default: PolicyBudget) -> str:
    """A policy directory's suffix for an overridden budget ('' for the profile's own)."""
    if (budget.steps, budget.hidden) == (default.steps, default.hidden):
        return ""
    return f"-{budget.steps}x{'-'.join(map(str, budget.hidden))}"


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
    tasks: Sequence[str] | None = None,
    policy_steps: int | None = None,
    policy_hidden: Sequence[int] | None = None,
) -> dict[str, Path]:
    """Build the data, train the reward models and the policies, write the report.

    The report is rewritten after every seed (a stopped run keeps its finished seeds, marked
    partial).

    Args:
        observation: What a Meta-World policy observes (ManiSkill policies: the state).
        methods: The rows to run (default :data:`METHODS`, all of them).
        tasks: The policy tasks to run (ManiSkill: pick and/or pull; default all).
        part: Run one part of a split table: write its rows, timings and settings to
            ``out_dir/parts/`` (:func:`part_name`) instead of the report, for
            :func:`merge_policy_parts` (several parts can run side by side).
        policy_steps: IQL/BC updates instead of the profile's (the reward models keep the
            profile's budget).
        policy_hidden: The policies' hidden widths instead of the profile's.
    """
    if name not in POLICY_TABLES:
        raise ValueError(f"unknown policy table {name!r}; known: {', '.join(POLICY_TABLES)}")
    methods = list(METHODS if methods is None else methods)
    unknown = sorted(set(methods) - set(METHODS))
    if unknown or not methods:
        raise ValueError(f"methods: unknown {unknown}; known: {', '.join(METHODS)}")
    methods = [m for m in METHODS if m in methods]
    reward_budget = BUDGETS[profile]
    ctx = TableContext(cache_dir, profile, reward_budget, progress, device)
    started = time.time()
    start = time.perf_counter()
    setting = policy_setting(name, ctx, observation=observation, workers=workers, tasks=tasks)
    budget = _budget(name, profile, policy_steps, policy_hidden)
    setting = replace(setting, budget=budget)
    data_seconds = time.perf_counter() - start
    play_meta = _play_meta(setting)
    tag = _budget_tag(budget, _budget(name, profile))
    policy_dir = policy_dir or cache_dir / "policies" / f"{name}-{profile}{tag}"
    total = len(methods) * len(seeds) * len(setting.plays)
    bar = tqdm(total=total, desc=f"{name} policies", disable=not progress)
    rows: list[dict[str, Any]] = []
    paths: dict[str, Path] = {}
    for done, seed in enumerate(seeds, 1):
        rows += run_seed(
            setting,
            seed,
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
                "policy_budget": {"steps": budget.steps, "hidden": list(budget.hidden)},
                "observation": setting.observation,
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
            setting_line=play_line(name, play_meta, setting.observation),
            budget=setting.budget,
            reward_description=reward_budget.description,
            seeds=seeds,
            command=command,
            timing=timing,
            partial=partial,
        )
        paths = write_policy_report(rows, out_dir, notes, name)
    bar.close()
    return paths


def _old_part(part: dict[str, Any]) -> dict[str, Any]:
    """A part written before the tables named their tasks: Meta-World's pick-place alone."""
    if "composition" not in part["play"]:
        return part
    from recouple_core.simulators.metaworld.tasks import NOVEL_TASK

    rows = [{"task": NOVEL_TASK, **r} for r in part["rows"]]
    return {**part, "play": {NOVEL_TASK: part["play"]}, "rows": rows}


def merge_policy_parts(out_dir: Path, *, command: str = "") -> dict[str, Path]:
    """The report of a split run: every ``out_dir/parts/*.json`` of :func:`run_policy_table`.

    Rows are ordered by seed, then task, then as :data:`METHODS`; a (task, method, seed) found
    in two parts is an error. The wall time is the span from the first part's start to the last
    part's end, with each part's own wall time, and says whether the parts ran side by side,
    partly so, or at different times (a span longer than their sum: not compute).
    """
    files = sorted((out_dir / "parts").glob("*.json"))
    if not files:
        raise FileNotFoundError(f"no {out_dir / 'parts'}/*.json to merge")
    parts = [_old_part(json.loads(f.read_text())) for f in files]

    def policy_budget(part: dict[str, Any]) -> tuple[int, tuple[int, ...]]:
        # A part from before the budget could be overridden ran the profile's own.
        own = part.get("policy_budget")
        if own is None:
            default = _budget(part["table"], part["profile"])
            return default.steps, default.hidden
        return int(own["steps"]), tuple(int(h) for h in own["hidden"])

    settings = {(p["table"], p["profile"], p["observation"], policy_budget(p)) for p in parts}
    if len(settings) != 1:
        raise ValueError(
            f"parts of different tables, profiles, observations or policy budgets: {settings}"
        )
    ((table, profile, observation, (steps, hidden)),) = settings
    budget = _budget(table, profile, steps, hidden)
    rows = [r for p in parts for r in p["rows"]]
    keys = [(r["task"], r["method"], r["seed"]) for r in rows]
    if len(set(keys)) != len(keys):
        raise ValueError(f"a (task, method, seed) appears in two parts: {sorted(keys)}")
    tasks = list(parts[0]["play"])
    rows.sort(key=lambda r: (r["seed"], tasks.index(r["task"]), METHODS.index(r["method"])))
    seeds = sorted({r["seed"] for r in rows})
    missing = [
        (t, m, s) for s in seeds for t in tasks for m in METHODS if (t, m, s) not in set(keys)
    ]
    unfinished = [f.name for f, p in zip(files, parts, strict=True) if not p["finished"]]
    partial = ""
    if missing or unfinished:
        where = (lambda t: "") if len(tasks) == 1 else (lambda t: f"{t} ")
        partial = "Partial: " + "; ".join(
            x
            for x in (
                "missing " + ", ".join(f"{where(t)}{m} seed {s}" for t, m, s in missing)
                if missing
                else "",
                "unfinished parts " + ", ".join(unfinished) if unfinished else "",
            )
            if x
        )
        partial += "."
    span = max(p["ended"] for p in parts) - min(p["started"] for p in parts)
    total, longest = sum(p["wall_s"] for p in parts), max(p["wall_s"] for p in parts)
    if span <= longest * 1.05:
        how = f"{len(parts)} parts side by side (their own wall times: "
    elif span <= total * 1.05:
        how = f"{len(parts)} parts, not all side by side (their own wall times: "
    else:  # gaps between them: made in different sessions, so the span is not compute
        how = f"{len(parts)} parts made at different times (theirs, {total / 60:.1f} min in all: "
    timing = (
        f"Wall time: {span / 60:.1f} min from the first part's start to the last part's end, "
        + how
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
        setting_line=play_line(table, parts[0]["play"], observation),
        budget=budget,
        reward_description=BUDGETS[profile].description,
        seeds=seeds,
        command=command,
        timing=timing,
        partial=partial,
    )
    if part_commands:
        notes.insert(1 if partial else 0, f"Parts: {part_commands}.")
    return write_policy_report(rows, out_dir, notes, table)
