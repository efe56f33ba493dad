"""``recouple bench paper --table NAME``: the paper's tables, ours beside theirs.

Every table trains each of its methods for each training seed on one data set (data seed 0:
the trajectories and pairs are shared across training seeds, the model initialisation and
batch order differ) with a fixed budget and the final weights: no selection or early stopping
on validation data. ``paper`` uses the paper's budgets (100k updates ManiSkill, 50k Meta-World:
for a GPU); ``quick`` cuts the budget so that a state table runs in about an hour on our 2-core
CPU (the Markdown report states the budget used). The image tables also shrink their data in
``quick`` (``metaworld-visual``: 64×64 frames, T = 8, ``metaworld.visual_suite.PROFILES``;
``maniskill-image``: T = 8 windows of the 128×128 episodes, ``maniskill.suite.IMAGE_FRAMES``)
and train with batch 32 under bfloat16 autocast where the device has native bf16 kernels, else
in float32 (``IMAGE_TRAINING``); their reports say so.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from experiments.paper.numbers import PAPER
from experiments.report import write_report
from recouple_core.config import TrainConfig
from recouple_core.dataset import PreferenceData, concat_preferences
from recouple_core.encoders.language import LanguageEncoder
from recouple_core.training.fit import evaluate, fit

ALL_METHODS = ("bt", "bt-multi", "rfp", "recouple-ec", "recouple-ic")
"""The methods of the paper's main tables: the per-task baseline and the four multi-task ones."""
MULTI_TASK_METHODS = ("bt-multi", "rfp", "recouple-ec", "recouple-ic")
"""The methods that train one model on every task (the tables without the per-task BT)."""
TWO_TASK, FOUR_TASK = ("pick", "place"), ("pick", "place", "push", "pull")


@dataclass(frozen=True)
class Budget:
    """Training budget of a profile: updates per model and suite (``visual``: the Meta-World
    visual-confound table; the image tables' batch and precision per profile are in
    ``IMAGE_TRAINING``)."""

    maniskill: int
    metaworld: int
    image: int
    description: str
    visual: int = 0


IMAGE_QUICK_UPDATES = 200
IMAGE_TRAINING: dict[str, dict[str, Any]] = {
    "tiny": {"batch_size": 8, "precision": "fp32"},
    "quick": {"batch_size": 32, "precision": "bf16"},
    "paper": {"batch_size": 256, "precision": "fp32"},
}
"""TrainConfig fields of the image tables per profile (beside their budgets)."""

BUDGETS = {
    "tiny": Budget(
        5, 5, 2, "tiny: a smoke test (5 updates, a few episodes), not a result", visual=2
    ),
    "quick": Budget(
        500,
        300,
        IMAGE_QUICK_UPDATES,
        "quick: 500 updates per model (ManiSkill state), 300 (Meta-World), "
        f"{IMAGE_QUICK_UPDATES} (images); MLP [512, 512]; batch 256 in the state tables, "
        "the image tables' batch and precision in their Training line",
        visual=IMAGE_QUICK_UPDATES,
    ),
    "paper": Budget(
        100_000,
        50_000,
        100_000,
        "paper: 100k updates (ManiSkill), 50k (Meta-World); batch 256; MLP [512, 512]",
        visual=50_000,
    ),
}


@dataclass(frozen=True)
class Experiment:
    """One (setting, data) cell group of a table and the methods trained on it."""

    setting: str
    train: PreferenceData
    splits: dict[str, PreferenceData]
    methods: Sequence[str]
    max_updates: int
    overrides: Mapping[str, Any] = field(default_factory=dict)
    """Extra ``TrainConfig`` fields of this experiment (batch size, precision, ...)."""
    notes: Sequence[str] = ()
    """Lines the report adds about this experiment's data and training."""


@dataclass(frozen=True)
class TableContext:
    """What a table builder needs: where data is cached, which profile, and the budget."""

    cache_dir: Path
    profile: str
    budget: Budget
    progress: bool
    device: str = "cpu"
    data_profile: str | None = None
    """The suites' data profile where it is not the profile's own (``--data-profile``: the
    ManiSkill state suite's ``episodes-100``, Meta-World's ``half-trajectories``)."""

    def suite_profile(self) -> str:
        """The data profile of the suites (``tiny`` shrinks ``quick``'s collection)."""
        if self.data_profile:
            return self.data_profile
        return "quick" if self.profile == "tiny" else self.profile

    def overrides(self, suite: str) -> dict[str, Any]:
        """Suite-size overrides for the ``tiny`` profile."""
        if self.profile != "tiny":
            return {}
        if suite == "maniskill":
            from recouple_core.simulators.maniskill.suite import Frames

            return {
                "train_episodes": 2,
                "val_episodes": 1,
                "val_pairs": 10,
                "train_pairs": 20,
                "frames": Frames(32, 4),  # image suites only
            }
        from recouple_core.simulators.metaworld import TrajectoryCounts

        return {
            "train_counts": TrajectoryCounts(1, 1, 1, 1),
            "val_counts": TrajectoryCounts(1, 1, 1, 1),
            "train_pairs": 20,
            "val_pairs": 10,
            "play_per_task": 10,
        }


def _maniskill(ctx: TableContext, tasks: Sequence[str], obs: str = "state", **kw: Any) -> Any:
    from recouple_core.simulators.maniskill import build_maniskill_suite

    return build_maniskill_suite(
        ctx.cache_dir / "maniskill",
        tasks=list(tasks),
        obs_mode=obs,
        profile=ctx.suite_profile(),
        seed=0,
        progress=ctx.progress,
        **{**ctx.overrides("maniskill"), **kw},
    )


@dataclass(frozen=True)
class Pairs:
    """Training pairs and validation splits of the requested tasks."""

    train: PreferenceData
    id: PreferenceData
    ood: PreferenceData

    def splits(self, *names: str) -> dict[str, PreferenceData]:
        """The named validation splits (``id``, ``ood``)."""
        return {n: getattr(self, n) for n in names}


def _maniskill_pairs(
    ctx: TableContext, tasks: Sequence[str], obs: str = "state", **kw: Any
) -> Pairs:
    """One collection of all four tasks serves every setting: its pairs, cut to ``tasks``.

    The pairs of a task do not depend on which other tasks were collected with it, so the
    2-task setting is the 4-task data restricted to Pick and Place.
    """
    suite = _maniskill(ctx, FOUR_TASK, obs, **kw)
    return Pairs(
        suite.train.select_tasks(tasks),
        concat_preferences([suite.val_id[t] for t in tasks]),
        concat_preferences([suite.val_ood[t] for t in tasks]),
    )


def maniskill_table(
    ctx: TableContext, methods: Sequence[str] = ALL_METHODS
) -> Iterator[Experiment]:
    """Table 1: 2-task (Pick, Place) and 4-task, ID and colour-swapped OOD."""
    for setting, tasks in (("2-task", TWO_TASK), ("4-task", FOUR_TASK)):
        pairs = _maniskill_pairs(ctx, tasks)
        yield Experiment(
            setting, pairs.train, pairs.splits("id", "ood"), methods, ctx.budget.maniskill
        )


def ablation_table(ctx: TableContext) -> Iterator[Experiment]:
    """The consistency/ratio ablation on the ManiSkill settings."""
    yield from maniskill_table(ctx, ("recouple-ec", "no-consistency", "no-consistency-no-ratio"))


def diversity_table(ctx: TableContext) -> Iterator[Experiment]:
    """One rationale against 16 paraphrases per task (2-task, OOD)."""
    for setting, para, methods in (
        ("original", False, ("bt", "recouple-ec", "recouple-ic")),
        ("diversified", True, ("recouple-ec", "recouple-ic")),
    ):
        pairs = _maniskill_pairs(ctx, TWO_TASK, paraphrases=para)
        yield Experiment(setting, pairs.train, pairs.splits("ood"), methods, ctx.budget.maniskill)


def sparsify(data: PreferenceData, fraction: float, seed: int) -> PreferenceData:
    """Keep the rationale on a random ``fraction`` of the pairs (the others get "")."""
    keep = np.random.default_rng(seed).random(data.n_pairs) < fraction
    return data.with_rationales(np.where(keep, data.rationale, ""))


def sparse_table(ctx: TableContext) -> Iterator[Experiment]:
    """Rationales on 25%, 50% and 100% of the pairs (2-task, OOD)."""
    pairs = _maniskill_pairs(ctx, TWO_TASK)
    for fraction in (0.25, 0.5, 1.0):
        yield Experiment(
            f"{fraction:.0%}",
            sparsify(pairs.train, fraction, 0),
            pairs.splits("ood"),
            ("recouple-ec", "recouple-ic"),
            ctx.budget.maniskill,
        )


def scaling_table(ctx: TableContext) -> Iterator[Experiment]:
    """200 to 2000 preference queries per task (2-task, OOD)."""
    for n in (200, 500, 1000, 2000):
        pairs = _maniskill_pairs(ctx, TWO_TASK, train_pairs=n)
        yield Experiment(
            str(n), pairs.train, pairs.splits("ood"), MULTI_TASK_METHODS, ctx.budget.maniskill
        )


def _image_training(ctx: TableContext) -> dict[str, Any]:
    """The image tables' ``TrainConfig`` overrides of the profile (``IMAGE_TRAINING``).

    A profile's ``bf16`` falls back to ``fp32`` where bfloat16 is not native on the device
    (:func:`~recouple_core.encoders.trajectory.bf16_is_native`): emulated, it is several times
    slower. The report's Training line names the precision used.
    """
    from recouple_core.encoders.trajectory import bf16_is_native

    training = {**IMAGE_TRAINING[ctx.profile], "scalar_hidden": (512, 512)}
    if training["precision"] == "bf16" and not bf16_is_native(ctx.device):
        training["precision"] = "fp32"
    return training


def _training_note(ctx: TableContext, updates: int, training: Mapping[str, Any]) -> str:
    fallback = training["precision"] != IMAGE_TRAINING[ctx.profile]["precision"]
    return (
        f"Training: {updates} updates per model, batch {training['batch_size']}, precision "
        f"{training['precision']}"
        + (f" (bf16 is not native on this {ctx.device})" if fallback else "")
        + ", image encoder of docs/method.md §1 on the frames above, BT's scalar MLP [512, 512]."
    )


def maniskill_image_table(ctx: TableContext) -> Iterator[Experiment]:
    """Image observations: 2-task (Pick, Push) and 4-task, colour-swapped OOD.

    The paper's frames are 128×128 and its segments whole 64-step episodes (``paper``);
    ``quick`` keeps the frames and cuts segments to T = 8 windows (``IMAGE_FRAMES``).
    """
    from recouple_core.simulators.maniskill.suite import IMAGE_FRAMES, PROFILES

    overrides = ctx.overrides("maniskill")
    frames = overrides.get("frames") or IMAGE_FRAMES[ctx.suite_profile()]
    episodes = overrides.get("train_episodes") or PROFILES[ctx.suite_profile(), "image"].train
    training = _image_training(ctx)
    notes = [
        f"Data ({ctx.profile}): base camera {frames.size}×{frames.size} RGB, segments "
        f"of T = {frames.length} steps from {episodes} 64-step oracle episodes per cube and task "
        '(the paper: T = 64, whole episodes); larger ≻ smaller, rationale "the cube is larger"; '
        "OOD swaps the colours.",
        _training_note(ctx, ctx.budget.image, training),
    ]
    for setting, tasks in (("2-task", ("pick", "push")), ("4-task", FOUR_TASK)):
        pairs = _maniskill_pairs(ctx, tasks, obs="image")
        yield Experiment(
            setting,
            pairs.train,
            pairs.splits("ood"),
            ALL_METHODS,
            ctx.budget.image,
            overrides=training,
            notes=notes if setting == "4-task" else (),
        )


def metaworld_suite(ctx: TableContext) -> Any:
    """The Meta-World suite of Table 2 (data seed 0), shared with ``policy-metaworld``."""
    from recouple_core.simulators.metaworld import build_metaworld_suite

    return build_metaworld_suite(
        ctx.cache_dir / "metaworld",
        profile=ctx.suite_profile(),
        seed=0,
        progress=ctx.progress,
        **ctx.overrides("metaworld"),
    )


def metaworld_table(ctx: TableContext) -> Iterator[Experiment]:
    """Table 2: three training tasks, reward accuracy on all four (pick-place is novel)."""
    suite = metaworld_suite(ctx)
    val = concat_preferences([suite.val[t] for t in suite.val])
    yield Experiment("", suite.train, {"val": val}, MULTI_TASK_METHODS, ctx.budget.metaworld)


def metaworld_visual_table(ctx: TableContext) -> Iterator[Experiment]:
    """Meta-World visual confound: Push and Push-Wall from a camera, floor colours swapped OOD."""
    from recouple_core.simulators.metaworld.visual import CAMERA, rationale_texts
    from recouple_core.simulators.metaworld.visual_suite import build_visual_suite

    suite = build_visual_suite(
        ctx.cache_dir / "metaworld-visual", profile=ctx.profile, seed=0, progress=ctx.progress
    )
    training = _image_training(ctx)
    checks = suite.manifest.get("checks", {})
    notes = [
        f"Data ({suite.profile.name}): {suite.profile.description}; camera {CAMERA}; preferred "
        "= expert σ 0.1, other = expert σ 1.0; floors (preferred/other) push blue/grey, "
        "push-wall grey/blue, swapped in ood; rationales: the shaped features without S ("
        + ", ".join(f"{t} {', '.join(rationale_texts(t))}" for t in ("push", "push-wall"))
        + ").",
        _training_note(ctx, ctx.budget.visual, training),
        "Preferred segment also has the larger env return: "
        + ", ".join(f"{k} {v:.0%}" for k, v in suite.manifest.get("return_agreement", {}).items())
        + ". Blue-pixel share preferred/other (first 50 pairs): "
        + ", ".join(
            f"{k} {c['blue_share_preferred']:.2f}/{c['blue_share_other']:.2f}"
            for k, c in checks.items()
        )
        + ".",
    ]
    yield Experiment(
        "",
        suite.train,
        {
            "id": concat_preferences(list(suite.val_id.values())),
            "ood": concat_preferences(list(suite.val_ood.values())),
        },
        ("bt", "bt-multi", "recouple-ec", "recouple-ic"),
        ctx.budget.visual,
        overrides=training,
        notes=notes,
    )


TABLES: dict[str, Callable[[TableContext], Iterator[Experiment]]] = {
    "maniskill": maniskill_table,
    "metaworld": metaworld_table,
    "ablation": ablation_table,
    "diversity": diversity_table,
    "sparse": sparse_table,
    "scaling": scaling_table,
    "maniskill-image": maniskill_image_table,
    "metaworld-visual": metaworld_visual_table,
}
MEAN_OVER_TASKS = {"ablation"}  # the paper reports these as means over tasks


def run_experiment(
    exp: Experiment, seeds: Sequence[int], encoder: LanguageEncoder, device: str, bar: Any
) -> list[dict[str, Any]]:
    """Train every method of ``exp`` for every seed; rows of per-task accuracies."""
    rows: list[dict[str, Any]] = []
    first_split = next(iter(exp.splits))
    for seed in seeds:
        for method in exp.methods:
            config = TrainConfig(
                method=method,
                max_updates=exp.max_updates,
                seed=seed,
                eval_every=exp.max_updates,
                select="final",
                device=device,
                **exp.overrides,
            )
            result = fit(
                exp.train, {first_split: exp.splits[first_split]}, config, encoder, progress=False
            )
            accuracies = evaluate(result, exp.splits, encoder)
            if not bar.disable:  # one line per model, so a long table shows how it is going
                bar.write(
                    f"{exp.setting or 'all'} {method} seed {seed}: "
                    + ", ".join(
                        f"{split} " + " ".join(f"{t} {a:.3f}" for t, a in per_task.items())
                        for split, per_task in accuracies.items()
                    ),
                    file=bar.fp,
                )
            for split, per_task in accuracies.items():
                rows += [
                    {
                        "setting": exp.setting,
                        "method": method,
                        "task": task,
                        "split": split,
                        "seed": seed,
                        "accuracy": acc,
                    }
                    for task, acc in per_task.items()
                ]
            bar.update()
    return rows


def mean_over_tasks(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Collapse per-task rows into one ``task = "mean"`` row per (setting, method, split, seed)."""
    groups: dict[tuple, list[float]] = {}
    for r in rows:
        groups.setdefault((r["setting"], r["method"], r["split"], r["seed"]), []).append(
            r["accuracy"]
        )
    return [
        {
            "setting": s,
            "method": m,
            "task": "mean",
            "split": sp,
            "seed": seed,
            "accuracy": float(np.mean(v)),
        }
        for (s, m, sp, seed), v in groups.items()
    ]


def pairs_line(experiments: Sequence[Experiment]) -> str:
    """The report's line of pair counts per setting and split."""
    return "Pairs: " + "; ".join(
        f"{e.setting or 'all'}: {e.train.n_pairs} train, "
        + ", ".join(f"{k} {v.n_pairs}" for k, v in e.splits.items())
        for e in experiments
    )


def write_table_report(
    name: str, rows: Sequence[dict[str, Any]], out_dir: Path, notes: Sequence[str]
) -> dict[str, Path]:
    """DIR/results.{csv,md,png} of table ``name`` (means over tasks where the paper has them)."""
    return write_report(
        mean_over_tasks(rows) if name in MEAN_OVER_TASKS else rows,
        out_dir,
        title=f"Paper table: {name}",
        notes=[n for n in notes if n],
        paper=PAPER.get(name),
    )


def data_profiles(name: str) -> dict[str, str]:
    """The data profiles that table ``name``'s suite knows (``run_table``'s ``data_profile``).

    Returns:
        ``{name or alias: profile}``: each profile under its own name and under its aliases.
    """
    if name == "metaworld-visual":
        return {}  # its own profiles are the budget's
    if name == "metaworld":
        from recouple_core.simulators.metaworld import suite as metaworld

        names = list(metaworld.PROFILES)
        aliases = metaworld.PROFILE_ALIASES
    else:
        from recouple_core.simulators.maniskill import suite as maniskill

        obs = "image" if name == "maniskill-image" else "state"
        names = [p for p, o in maniskill.PROFILES if o == obs]
        aliases = maniskill.PROFILE_ALIASES
    known = {p: p for p in names}
    return known | {alias: p for alias, p in aliases.items() if p in known}


def check_data_profile(name: str, data_profile: str | None) -> str | None:
    """The profile that ``data_profile`` names for table ``name`` (aliases resolved).

    Raises:
        ValueError: Naming the known profiles, where table ``name`` lacks ``data_profile``.
    """
    if data_profile is None:
        return None
    profiles = data_profiles(name)
    if data_profile not in profiles:
        known = ", ".join(profiles) or "none"
        raise ValueError(
            f"data_profile: table {name!r} has no data profile {data_profile!r} (known: {known})"
        )
    return profiles[data_profile]


def run_table(
    name: str,
    *,
    profile: str,
    seeds: Sequence[int],
    out_dir: Path,
    cache_dir: Path,
    encoder: LanguageEncoder,
    device: str = "cpu",
    max_updates: int | None = None,
    progress: bool = True,
    command: str = "",
    data_profile: str | None = None,
) -> dict[str, Path]:
    """Build the data, train, evaluate and write DIR/results.{csv,md,png} for one table.

    ``data_profile`` builds the suites' data of that profile instead of the profile's own
    (``TableContext.data_profile``); the training budget stays the profile's.
    """
    if name not in TABLES:
        raise ValueError(f"unknown table {name!r}; known: {', '.join(TABLES)}")
    data_profile = check_data_profile(name, data_profile)
    budget = BUDGETS[profile]
    if max_updates is not None:
        budget = replace(
            budget,
            maniskill=max_updates,
            metaworld=max_updates,
            image=max_updates,
            visual=max_updates,
            description=f"{budget.description}; overridden: {max_updates} updates",
        )
    ctx = TableContext(cache_dir, profile, budget, progress, device, data_profile)
    start = time.perf_counter()
    experiments = list(TABLES[name](ctx))
    data_seconds = time.perf_counter() - start
    total = sum(len(e.methods) for e in experiments) * len(seeds)
    bar = tqdm(total=total, desc=f"{name} models", disable=not progress)
    pairs = pairs_line(experiments)
    rows: list[dict[str, Any]] = []
    paths: dict[str, Path] = {}
    # Seeds outermost, and the report rewritten after each: a long table that is stopped
    # keeps a whole table for the seeds it finished, marked partial.
    for done, seed in enumerate(seeds, 1):
        rows += [r for e in experiments for r in run_experiment(e, [seed], encoder, device, bar)]
        seconds = time.perf_counter() - start
        notes = [
            f"Partial: seeds {list(seeds[:done])} of {list(seeds)} finished; this report is "
            "rewritten as each seed finishes."
            if done < len(seeds)
            else "",
            f"Command: `{command}`" if command else "",
            f"Profile: {budget.description}. Seeds: {list(seeds)} (training seeds; data seed 0).",
            f"Data profile: {data_profile} (the suites' data of that profile)."
            if data_profile
            else "",
            "Final weights at the fixed budget; no selection on validation data.",
            f"Wall time: {seconds / 60:.1f} min ({data_seconds / 60:.1f} min building/loading "
            "data).",
            pairs + ".",
            *(n for e in experiments for n in e.notes),
        ]
        paths = write_table_report(name, rows, out_dir, notes)
    bar.close()
    return paths
