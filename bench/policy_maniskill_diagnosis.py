"""Why IQL with the environment reward does not beat BC on the swapped ManiSkill tasks.

The policy table's first check (``recouple bench paper --table policy-maniskill``) needs IQL
with the environment reward to beat BC on the same play data; at the quick budget it does not
(results/policy_maniskill/findings.md). This script separates the two explanations:

- **imitation itself is too weak at this budget and width**: then BC on the intended oracle's
  episodes alone (the best any reweighting of the data can do by imitation) is low too;
- **IQL does not find the good actions in the mix**: then BC on the intended episodes, or on
  the episodes that succeed (filtered BC, "%BC": it reads the environment reward, as IQL does),
  is well above IQL.

Variants, each trained by the table's own code (``train_policy``, quick budget unless
``--steps``/``--hidden``) on the task's play data (docs/offline_rl.md):

- ``bc-all``: BC on all 1000 episodes (the table's BC);
- ``bc-intended``: BC on the 250 episodes of the oracle on the larger cube;
- ``bc-success``: BC on the episodes whose environment return is above 0 (any source);
- ``iql-env``: IQL with the environment reward, min-max normalised (the table's check);
- ``bc-oracles`` and ``iql-env-oracles``: BC and IQL (environment reward) on the two oracles'
  episodes only (the larger cube's and the smaller cube's, 500 episodes, no noisy or random
  actions): the play data's composition as the lever, with the choice between the cubes (what
  the reward must decide) left in;
- ``iql-env-sparse``: the same with the IQL paper's settings for its sparse-reward goal-reaching
  tasks (AntMaze: expectile 0.9, inverse temperature 10) instead of the release's (0.7, 3),
  chosen from that paper, not from any result here;
- ``iql-env-filtered`` and ``iql-env-oracles-filtered``: ``iql-env`` and ``iql-env-oracles``
  with the actor extracted by binary advantage filtering (``IQLConfig.actor_extraction =
  "filtered"``: weight 1[adv > 0], CRR's indicator, normalised by the batch's share kept)
  instead of the release's exp(β·adv): a deviation from the release, which selects the actions
  the critic rates above V instead of weighting them by the exponential's upper tail;
- ``iql-env-crr`` and ``iql-env-oracles-crr``: the same with CRR's advantage estimate as the
  filter (``actor_extraction = "crr"``: weight 1[Q̄(s, a) > Q̄(s, π(s))], the actor's own
  action as the baseline instead of V, so that both sides of the comparison come from the same
  network at the same state);
- ``bc-top25``: BC on the quarter of the episodes with the highest return of the data's reward
  column (here the environment's; "%BC", Chen et al. 2021, Decision Transformer; the episodes
  tied at the threshold are all kept): filtering by return, which a relabelled reward can
  drive as well;
- ``iql-env-select``: the release's IQL exactly as ``iql-env`` trains it (the same critic),
  acting at evaluation by choosing, at each state, among the data actions of the
  ``SELECT_K`` = 32 play transitions of the nearest states (Euclidean on the raw observation,
  over all play transitions) and the actor's own action, the one of the highest
  min_k Q_k(s, a) of the target heads (the Q that V is fitted to and that the critic tables
  use): IDQL's selection (Hansen-Estruch et al. 2023) with the data's neighbours as the
  behaviour model's samples (``recouple_core.policy.select``), a deviation from the release;
- ``knn-bc``: its control, the same candidates without the critic: the nearest state's action
  (no training; the seed changes only the evaluation episodes);
- ``iql-env-gmm-select``: the release's IQL exactly as ``iql-env`` trains it (the same critic),
  and a behaviour model fitted beside it, a mixture of ``COMPONENTS`` = 5 Gaussians by maximum
  likelihood on all the play data's actions (``recouple_core.policy.mixture``, BC's budget and
  widths, the same seed); it acts by the component mean of the highest min_k Q_k(s, a) of the
  target heads: IDQL's selection with the mixture's modes (noise-free) as the candidates, a
  deviation from the release;
- ``gmm-bc``: its control, the same mixture (the same seed gives the same weights) acting by
  its most probable component's mean, no critic.

M = 5 was fixed before any run: one component per play source and one spare. K = 32 was fixed
before any run: with four sources of equal share, 32 neighbours hold an
intended-oracle action unless the neighbourhood is nearly source-pure (at random shares,
(3/4)^32 < 10^-3), and it stays well under one episode's 50 steps, so the neighbours can come
from several episodes at a similar phase. The selecting variants are evaluated in this process
(as one worker evaluates), and report the share of steps taking the actor's own action and the
picked data actions' sources.

For the IQL variants, what the trained critic makes of the play data (no episode is rolled
out for it): per source, the mean advantage Q̄(s, a) − V(s) of its transitions, the mean of
the actor's weights (exp(β·adv) clipped at 100; with filtering 1[adv > 0] over the play data's
share with adv > 0, the whole data standing for the batch), the share of its transitions at
the clip (AWR only), the share with adv > 0 (what filtering keeps), and the share where the
target heads rate the data's action above a uniform random one at the same state (one fixed
draw per transition; the random source's share is 0.5 by symmetry, a control), and the share
where they rate it above the final actor's own action (what ``crr`` keeps at the end).
If the intended oracle's transitions do not weigh more than the other cube's, the actor is
told nothing that BC on all the data is not.

Every policy is evaluated on ``--episodes`` episodes seeded ``DIAGNOSIS_SEED + seed``: other
episodes than the table's (``EVAL_SEED + seed``), so that nothing reported in the table is
chosen on what this measures. Writes OUT/diagnosis.csv and OUT/diagnosis.md.

    python bench/policy_maniskill_diagnosis.py --tasks pull --seeds 1 --data-dir /work/data \\
        --out results/policy_maniskill/diagnosis
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from experiments.paper.policy import train_policy
from experiments.paper.policy_table import PLAY_EPISODES, policy_setting
from experiments.paper.tables import BUDGETS, TableContext
from recouple_core.offline.transitions import TransitionData

DIAGNOSIS_SEED = 5000
VARIANTS = (
    "bc-all",
    "bc-intended",
    "bc-success",
    "iql-env",
    "iql-env-sparse",
    "bc-oracles",
    "iql-env-oracles",
    "iql-env-filtered",
    "iql-env-oracles-filtered",
    "bc-top25",
    "iql-env-crr",
    "iql-env-oracles-crr",
    "iql-env-select",
    "knn-bc",
    "iql-env-gmm-select",
    "gmm-bc",
)
SELECTING = ("iql-env-select", "knn-bc", "iql-env-gmm-select", "gmm-bc")
CRITIC = ("adv", "weight", "clipped", "positive", "beatsuniform", "beatspolicy", "picked", "modes")
SELECT_K = 32  # iql-env-select, knn-bc: neighbours per state (fixed before any run)
COMPONENTS = 5  # iql-env-gmm-select, gmm-bc: mixture components (fixed before any run)
TOP_FRACTION = 0.25  # bc-top25
SPARSE = {"expectile": 0.9, "beta": 10.0}  # IQL (Kostrikov et al., 2022), AntMaze


def episodes_where(data: TransitionData, keep: np.ndarray) -> TransitionData:
    """The transitions of the episodes (in file order) for which ``keep`` is true."""
    bounds = data.episode_bounds()
    per = data.meta["composition"]
    sources = np.repeat(np.array(list(per)), list(per.values()))
    kept = [str(s) for s, k in zip(sources, keep, strict=True) if k]
    rows = np.concatenate([np.arange(a, b) for (a, b), k in zip(bounds, keep, strict=True) if k])
    env = data.env_rewards[rows] if len(data.env_rewards) else data.env_rewards
    return replace(
        data,
        obs=data.obs[rows],
        actions=data.actions[rows],
        rewards=data.rewards[rows],
        next_obs=data.next_obs[rows],
        episode=data.episode[rows],
        env_rewards=env,
        meta={**data.meta, "episodes_kept": int(keep.sum()), "episode_sources": kept},
    )


def variant_data(data: TransitionData, variant: str) -> TransitionData:
    """The play data the variant trains on."""
    per = data.meta["composition"]
    sources = np.repeat(np.array(list(per)), list(per.values()))
    returns = np.array([data.env_rewards[a:b].sum() for a, b in data.episode_bounds()])
    if variant == "bc-intended":
        return episodes_where(data, sources == "intended")
    if variant == "bc-success":
        return episodes_where(data, returns > 0)
    if variant == "bc-top25":  # the learner's reward column, not necessarily the environment's
        learned = np.array([data.rewards[a:b].sum() for a, b in data.episode_bounds()])
        return episodes_where(data, learned >= np.quantile(learned, 1.0 - TOP_FRACTION))
    if variant in (
        "bc-oracles",
        "iql-env-oracles",
        "iql-env-oracles-filtered",
        "iql-env-oracles-crr",
    ):
        return episodes_where(data, np.isin(sources, ["intended", "other-cube"]))
    if variant in (
        "bc-all",
        "iql-env",
        "iql-env-sparse",
        "iql-env-filtered",
        "iql-env-crr",
        *SELECTING,
    ):
        return data
    raise ValueError(f"unknown variant {variant!r}; known: {', '.join(VARIANTS)}")


def iql_overrides(
    variant: str, beta: float | None, max_weight: float | None = None
) -> dict[str, Any] | None:
    """The IQL config's changes for ``variant`` (the ``--beta`` and ``--max-weight`` options)."""
    if not variant.startswith("iql") or variant in SELECTING:
        return None  # the selecting variants: the release's IQL, selection at execution only
    out: dict[str, Any] = dict(SPARSE) if variant == "iql-env-sparse" else {}
    if variant.endswith("-filtered"):
        out["actor_extraction"] = "filtered"
    if variant.endswith("-crr"):
        out["actor_extraction"] = "crr"
    if beta is not None:
        out["beta"] = beta
    if max_weight is not None:
        out["max_weight"] = max_weight
    return out or None


def critic_by_source(data: TransitionData) -> Any:
    """An ``inspect`` for :func:`train_policy`: the trained IQL's advantages and weights on
    ``data``'s transitions, by play source."""
    from recouple_core.policy.losses import actor_weights

    per = data.meta["composition"]
    bounds = data.episode_bounds()
    sources = np.repeat(np.array(list(per)), list(per.values()))
    if "episode_sources" in data.meta:  # a subset of the play data's episodes
        sources = np.array(data.meta["episode_sources"])
    steps = np.repeat(sources, [b - a for a, b in bounds])

    @torch.no_grad()
    def inspect(iql: Any) -> dict[str, Any]:
        obs, act = torch.as_tensor(data.obs), torch.as_tensor(data.actions)
        q_data = iql.q_target(obs, act).min(0).values
        adv = q_data - iql.value(obs)
        # CRR's advantage: the final actor's own action (eval mode) as the baseline.
        adv_policy = q_data - iql.q_target(obs, iql.actor(obs)).min(0).values
        c = iql.config
        used = adv_policy if c.actor_extraction == "crr" else adv
        weight = actor_weights(used, c.actor_extraction, c.beta, c.max_weight).numpy()
        beats_policy = (adv_policy > 0).numpy()
        adv_np = adv.numpy()
        # The critic's ranking of the data's action against a uniform one at the same state (one
        # fixed draw per transition; not torch's global generator): 0.5 knows nothing of it.
        uniform = torch.rand(act.shape, generator=torch.Generator().manual_seed(0)) * 2 - 1
        beats = (q_data > iql.q_target(obs, uniform).min(0).values).numpy()
        out: dict[str, Any] = {}
        for source in dict.fromkeys(sources.tolist()):
            mask = steps == source
            out[f"adv_{source}"] = round(float(adv_np[mask].mean()), 3)
            out[f"weight_{source}"] = round(float(weight[mask].mean()), 2)
            if c.actor_extraction == "awr":
                out[f"clipped_{source}"] = round(float((weight[mask] >= c.max_weight).mean()), 3)
            out[f"positive_{source}"] = round(float((adv_np[mask] > 0).mean()), 3)
            out[f"beatsuniform_{source}"] = round(float(beats[mask].mean()), 3)
            out[f"beatspolicy_{source}"] = round(float(beats_policy[mask].mean()), 3)
        return out

    return inspect


def critic_cell(runs: list[dict[str, Any]], source: str) -> str:
    """One source's critic entries, mean over ``runs`` (seeds): adv / weight / clipped /
    positive / beatsuniform / beatspolicy, ``–`` for an entry the runs lack (no clip with
    filtering; a source not trained on; runs from before the entry)."""
    if f"adv_{source}" not in runs[0]:
        return "–"
    digits = {
        "adv": 2, "weight": 1, "clipped": 2, "positive": 2, "beatsuniform": 2, "beatspolicy": 2
    }  # fmt: skip
    return " / ".join(
        f"{np.mean([r[f'{k}_{source}'] for r in runs]):.{d}f}"
        if f"{k}_{source}" in runs[0]
        else "–"
        for k, d in digits.items()
    )


def step_sources(data: TransitionData) -> np.ndarray:
    """Each transition's play source (its episode's)."""
    per = data.meta["composition"]
    sources = np.repeat(np.array(list(per)), list(per.values()))
    if "episode_sources" in data.meta:  # a subset of the play data's episodes
        sources = np.array(data.meta["episode_sources"])
    return np.repeat(sources, [b - a for a, b in data.episode_bounds()])


def selection_stats(
    choices: np.ndarray, index: np.ndarray, sources: np.ndarray, k: int
) -> dict[str, float]:
    """What a :class:`CandidateSelector` picked over an evaluation: the share of steps taking
    the actor's own action (position ``k``), and of the others, each play source's share and
    the mean neighbour rank (0: the nearest state's)."""
    data = choices < k
    out = {"picked_actor": round(float((~data).mean()), 3)}
    picked = index[np.flatnonzero(data), choices[data]]
    for source in dict.fromkeys(sources.tolist()):
        share = float((sources[picked] == source).mean()) if len(picked) else 0.0
        out[f"picked_{source}"] = round(share, 3)
    out["picked_rank"] = round(float(choices[data].mean()), 2) if data.any() else float("nan")
    return out


def fit_mixture(data: TransitionData, seed: int, budget: Any) -> tuple[Any, float]:
    """The behaviour mixture of ``iql-env-gmm-select`` and ``gmm-bc``: ``COMPONENTS``
    Gaussians fitted to all of ``data``'s actions at BC's budget, seeded as :func:`fit_policy`
    seeds (so both variants get the same weights); returns its actor and training seconds."""
    from recouple_core.policy.config import BCConfig
    from recouple_core.policy.mixture import train_mixture_bc
    from recouple_core.seeding import seed_everything

    rng = seed_everything(seed)
    start = time.time()
    config = BCConfig(steps=budget.steps, hidden=budget.hidden)
    learner, _ = train_mixture_bc(data, config, COMPONENTS, rng, progress=True)
    return learner.actor, time.time() - start


def mode_stats(choices: np.ndarray, top: np.ndarray, components: int) -> dict[str, float]:
    """What a :class:`ModeSelector` took over an evaluation: the share of steps taking the most
    probable component, and each component's share of the steps."""
    out = {"modes_top": round(float((choices == top).mean()), 3)}
    for m in range(components):
        out[f"modes_{m}"] = round(float((choices == m).mean()), 3)
    return out


def run_selection(
    data: TransitionData, variant: str, seed: int, budget: Any, out: Path, task: str
) -> dict[str, Any]:
    """A selecting variant, evaluated in this process on the diagnosis episodes as
    :func:`train_policy` evaluates with one worker: ``iql-env-select`` (the release's IQL as
    ``iql-env`` trains it, acting by its critic's choice among the K nearest states' data
    actions and its actor's own), ``knn-bc`` (the nearest state's action, no training),
    ``iql-env-gmm-select`` (the same critic's choice among a behaviour mixture's component
    means) or ``gmm-bc`` (the most probable component's mean)."""
    from experiments.paper.policy import fit_policy
    from recouple_core.policy.mixture import ModeSelector
    from recouple_core.policy.select import CandidateSelector, Selecting, min_q
    from recouple_core.simulators.evaluation import episode_seeds
    from recouple_core.simulators.maniskill import play as maniskill

    result: dict[str, Any] = {"train_s": 0.0}
    critic = None
    if variant.startswith("iql"):
        learner, _, train_s = fit_policy(data, "iql", seed, budget, out, progress=True)
        result = {"train_s": round(train_s, 1), **critic_by_source(data)(learner)}
        critic = min_q(learner.q_target)
    selector: Selecting
    if variant in ("iql-env-gmm-select", "gmm-bc"):
        mixture, mixture_s = fit_mixture(data, seed, budget)
        result["train_s"] = round(result["train_s"] + mixture_s, 1)
        selector = ModeSelector(mixture, critic)
    elif variant == "iql-env-select":
        selector = CandidateSelector(
            data.obs, data.actions, SELECT_K, critic=critic, actor=learner.actor
        )
    else:
        selector = CandidateSelector(data.obs, data.actions, SELECT_K)
    choices: list[np.ndarray] = []
    index: list[np.ndarray] = []

    def act(obs: np.ndarray) -> np.ndarray:
        action, choice, near = selector.select(obs[None])
        choices.append(choice)
        index.append(near)
        return action[0]

    start = time.time()
    seeds = episode_seeds(DIAGNOSIS_SEED + seed, budget.episodes)
    wins = [maniskill.rollout(act, task, int(s), budget.max_steps) for s in seeds]
    if isinstance(selector, ModeSelector):  # ``index`` holds the most probable component
        stats = mode_stats(np.concatenate(choices), np.concatenate(index), COMPONENTS)
    else:
        stats = selection_stats(
            np.concatenate(choices), np.concatenate(index), step_sources(data), SELECT_K
        )
    return {
        **result, "success": float(np.mean(wins)), "eval_s": round(time.time() - start, 1),
        **stats,
    }  # fmt: skip


def other_mix(task: str, args: argparse.Namespace) -> TransitionData:
    """The task's play data with ``--play-sources`` / ``--play-noise`` instead of the table's
    mix (the same episode seeds per source), its environment reward min-max normalised as the
    table's is."""
    from recouple_core.offline.relabel import minmax_normalise
    from recouple_core.simulators.maniskill import play

    data = play.play_transitions(
        task,
        episodes_per_source=PLAY_EPISODES["quick"],
        seed=0,
        cache_dir=args.data_dir / "maniskill-play",
        workers=args.workers,
        progress=True,
        sources=args.play_sources.split(",") if args.play_sources else play.SOURCES,
        noise_std=play.NOISE_STD if args.play_noise is None else args.play_noise,
    )
    return data.with_rewards(minmax_normalise(data.env_rewards), reward="environment, min-max")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--tasks", default="pull")
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument(
        "--first-seed", type=int, default=0, help="seeds first-seed .. first-seed + seeds - 1"
    )
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--episodes", type=int, default=40, help="evaluation episodes")
    parser.add_argument("--steps", type=int, help="updates (default: the quick budget's)")
    parser.add_argument("--hidden", help="widths, e.g. 256,256 (default: the quick budget's)")
    parser.add_argument("--beta", type=float, help="IQL variants' β (default: the release's 3)")
    parser.add_argument(
        "--max-weight", type=float, help="IQL variants' weight clip (default: the release's 100)"
    )
    parser.add_argument(
        "--play-sources",
        help="another play mix: these sources only, e.g. intended,other-cube,noisy",
    )
    parser.add_argument("--play-noise", type=float, help="another play mix: the noisy source's std")
    parser.add_argument("--data-dir", type=Path, default=Path(".recouple/benchmarks"))
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    ctx = TableContext(args.data_dir, "quick", BUDGETS["quick"], True)
    setting = policy_setting(
        "policy-maniskill", ctx, observation="state", workers=args.workers,
        tasks=args.tasks.split(","),
    )  # fmt: skip
    plays = dict(setting.plays)
    if args.play_sources or args.play_noise is not None:
        plays = {task: other_mix(task, args) for task in plays}
    budget = replace(setting.budget, episodes=args.episodes)
    if args.steps:
        budget = replace(budget, steps=args.steps)
    if args.hidden:
        budget = replace(budget, hidden=tuple(int(h) for h in args.hidden.split(",")))
    rows: list[dict[str, Any]] = []
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        for task, play in plays.items():
            for variant in args.variants.split(","):
                data = variant_data(play, variant)
                for seed in range(args.first_seed, args.first_seed + args.seeds):
                    out = Path(tmp) / f"{task}-{variant}-{seed}.pt"
                    iql = variant.startswith("iql")
                    if variant in SELECTING:
                        result = run_selection(data, variant, seed, budget, out, task)
                    else:
                        result = train_policy(
                            data, variant.split("-")[0], seed, budget, out,
                            task=task, workers=args.workers, progress=True, suite="maniskill",
                            eval_seed=DIAGNOSIS_SEED + seed,
                            overrides=iql_overrides(variant, args.beta, args.max_weight),
                            inspect=critic_by_source(data) if iql else None,
                        )  # fmt: skip
                    row = {
                        "task": task,
                        "variant": variant,
                        "seed": seed,
                        "episodes_trained": len(data.episode_bounds()),
                        "success": result["success"],
                        "train_s": result["train_s"],
                        **{k: v for k, v in result.items() if k.split("_")[0] in CRITIC},
                    }
                    rows.append(row)
                    print(row, flush=True)
                    with (args.out / "diagnosis.csv").open("w", newline="") as fh:
                        names = list(dict.fromkeys(k for r in rows for k in r))
                        writer = csv.DictWriter(fh, fieldnames=names, restval="")
                        writer.writeheader()
                        writer.writerows(rows)
    lines = [
        "# Why IQL with the environment reward does not beat BC (ManiSkill, swapped tasks)",
        "",
        f"Command: `python {' '.join(sys.argv)}` ({(time.time() - start) / 60:.1f} min). "
        f"{budget.steps} updates at {list(budget.hidden)}"
        + (f", IQL β {args.beta:g}" if args.beta is not None else "")
        + (f", IQL weight clip {args.max_weight:g}" if args.max_weight is not None else "")
        + (f", play sources {args.play_sources}" if args.play_sources else "")
        + (f", play noise std {args.play_noise:g}" if args.play_noise is not None else "")
        + "; each policy evaluated on "
        f"{args.episodes} episodes seeded {DIAGNOSIS_SEED} + seed (not the table's episodes).",
        "",
        "| task | variant | episodes trained on | success (mean ± std over seeds) | per seed |",
        "|---|---|---|---|---|",
    ]
    for task in setting.plays:
        for variant in args.variants.split(","):
            runs = [r for r in rows if r["task"] == task and r["variant"] == variant]
            success = np.array([r["success"] for r in runs])
            lines.append(
                f"| {task} | {variant} | {runs[0]['episodes_trained']} | "
                f"{success.mean():.3f} ± {success.std():.3f} | "
                + ", ".join(f"{s:.3f}" for s in success)
                + " |"
            )
    critic = [r for r in rows if "adv_intended" in r]
    if critic:
        sources = list(dict.fromkeys(k[4:] for r in critic for k in r if k.startswith("adv_")))
        lines += [
            "",
            "What the trained critics make of the play data (mean over seeds): mean advantage "
            "/ mean weight / share of transitions at the clip (AWR only) / share with "
            "advantage > 0 (what filtering keeps) / share where Q̄(s, a) > Q̄(s, u) for a "
            "uniform action u at the same state (0.5: the critic does not tell the data's "
            "action from a random one) / share where Q̄(s, a) > Q̄(s, π(s)) for the final "
            "actor π (what crr keeps at the end), by play source.",
            "",
            "| task | variant | " + " | ".join(sources) + " |",
            "|---|---|" + "---|" * len(sources),
        ]
        for task in setting.plays:
            for variant in args.variants.split(","):
                runs = [r for r in critic if r["task"] == task and r["variant"] == variant]
                if runs:
                    cells = [critic_cell(runs, s) for s in sources]
                    lines.append(f"| {task} | {variant} | " + " | ".join(cells) + " |")
    picks = [r for r in rows if "picked_actor" in r]
    if picks:
        sources = [k[7:] for k in picks[0] if k.startswith("picked_") and k[7:] != "rank"]
        lines += [
            "",
            f"What the selecting variants picked among the {SELECT_K} nearest play states' "
            "actions (and, for iql-env-select, the actor's own; its critic is min of the two "
            "target Q heads) over the evaluation's steps (mean over seeds): the share of steps "
            "taking the actor's action, then of the data actions picked, each play source's "
            "share, and the mean neighbour rank (0: the nearest state's).",
            "",
            "| task | variant | " + " | ".join(sources) + " | rank |",
            "|---|---|" + "---|" * (len(sources) + 1),
        ]
        for task in setting.plays:
            for variant in args.variants.split(","):
                runs = [r for r in picks if r["task"] == task and r["variant"] == variant]
                if runs:
                    cells = [f"{np.mean([r[f'picked_{s}'] for r in runs]):.3f}" for s in sources]
                    rank = np.mean([r["picked_rank"] for r in runs])
                    lines.append(
                        f"| {task} | {variant} | " + " | ".join(cells) + f" | {rank:.1f} |"
                    )
    modes = [r for r in rows if "modes_top" in r]
    if modes:
        lines += [
            "",
            f"What the mixture variants took over the evaluation's steps (mean over seeds; "
            f"{COMPONENTS} components, numbered as the network orders them, so only within a "
            "run's seed are the numbers the same components): the share of steps taking the "
            "most probable component's mean, and each component's share.",
            "",
            "| task | variant | most probable | "
            + " | ".join(str(m) for m in range(COMPONENTS)) + " |",
            "|---|---|---|" + "---|" * COMPONENTS,
        ]  # fmt: skip
        for task in setting.plays:
            for variant in args.variants.split(","):
                runs = [r for r in modes if r["task"] == task and r["variant"] == variant]
                if runs:
                    keys = ["top", *map(str, range(COMPONENTS))]
                    cells = [f"{np.mean([r[f'modes_{k}'] for r in runs]):.3f}" for k in keys]
                    lines.append(f"| {task} | {variant} | " + " | ".join(cells) + " |")
    (args.out / "diagnosis.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
