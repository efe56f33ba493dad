"""The offline RL sub-commands of ``recouple``: ``relabel`` and ``policy train|eval``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from recouple_core.offline.relabel import load_scorer, relabel
from recouple_core.offline.transitions import TransitionData, load_transitions
from recouple_core.policy.bc import train_bc
from recouple_core.policy.checkpoint import Policy, load_policy, save_policy
from recouple_core.policy.config import ACTOR_EXTRACTIONS, BCConfig, IQLConfig
from recouple_core.policy.iql import train_iql
from recouple_core.policy.training import PeriodicEvaluation
from recouple_core.seeding import seed_everything


def register(subparsers: Any) -> None:
    """Add ``relabel`` and ``policy`` (``play``, ``train``, ``eval``) to the ``recouple``
    parser."""
    _add_relabel(subparsers)
    policy = subparsers.add_parser("policy", help="offline RL on (relabelled) play data")
    commands = policy.add_subparsers(dest="policy", required=True, metavar="ACTION")
    _add_play(commands)
    _add_train(commands)
    _add_eval(commands)


def _add_play(commands: Any) -> None:
    p = commands.add_parser(
        "play",
        help="ManiSkill play data of a colour-swapped task as a transition file",
        description="Oracle episodes of 50 steps in the colour-swapped ManiSkill TASK, the same "
        "number from each source: the oracle on the larger cube, on the smaller cube, with "
        "action noise, and random actions (docs/offline_rl.md). The reward is the larger "
        "cube's sparse success. Needs the [sim] extra.",
    )
    p.add_argument("--maniskill", metavar="TASK", required=True, help="pick, place, push or pull")
    p.add_argument("--out", type=Path, required=True, help="transition .npz file")
    p.add_argument("--episodes-per-source", type=int, default=250)
    p.add_argument("--seed", type=int, default=0, help="play data seed")
    p.add_argument("--workers", type=int, default=2, help="simulation processes")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=run_play)


def run_play(args: argparse.Namespace) -> int:
    """``recouple policy play``."""
    from recouple_core.simulators.maniskill.play import play_transitions

    try:
        data = play_transitions(
            args.maniskill,
            episodes_per_source=args.episodes_per_source,
            seed=args.seed,
            workers=args.workers,
            progress=not args.quiet,
        )
    except ValueError as exc:
        return _fail(str(exc))
    path = data.save(args.out)
    success = ", ".join(f"{k} {v:.0%}" for k, v in data.meta["source_success"].items())
    print(f"{path}: {data.n_transitions} transitions; episodes succeeding: {success}")
    return 0


def _add_relabel(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "relabel",
        help="replace a transition file's rewards by a reward model's",
        description="Each transition's reward becomes the checkpoint's per-step total reward "
        "for the task text, min-max normalised to [0, 1] over the file (docs/offline_rl.md).",
    )
    p.add_argument("checkpoint", type=Path, help="reward model checkpoint (recouple train)")
    p.add_argument("data", type=Path, help="transition .npz file")
    p.add_argument("--out", type=Path, required=True, help="relabelled transition .npz file")
    p.add_argument("--task", default="", help="task text (default: the file's own)")
    p.add_argument("--minari-id", help="also export as this local Minari dataset")
    p.add_argument("--cache-dir", type=Path, help="on-disk embedding cache directory")
    p.set_defaults(handler=run_relabel)


def _add_train(commands: Any) -> None:
    p = commands.add_parser(
        "train",
        help="train IQL or BC on a transition file",
        description="Writes the policy checkpoint to OUT (policy.safetensors, config.json with "
        "the configuration, data summary and logged losses). Defaults: the release's settings.",
    )
    p.add_argument("data", type=Path, help="transition .npz file")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--algo", choices=["iql", "bc"], default="iql")
    p.add_argument("--steps", type=int, help="gradient updates (default 150000)")
    p.add_argument("--batch-size", type=int, help="default: IQL 256, BC 1024")
    p.add_argument("--hidden", default="512,512", help="hidden widths, comma-separated")
    p.add_argument("--lr", type=float, default=3e-4)
    iql = IQLConfig()
    p.add_argument("--discount", type=float, default=iql.discount, help="IQL only")
    p.add_argument("--expectile", type=float, default=iql.expectile, help="IQL only")
    p.add_argument("--beta", type=float, default=iql.beta, help="IQL only: weights exp(β·adv)")
    p.add_argument(
        "--actor-extraction",
        choices=ACTOR_EXTRACTIONS,
        default=iql.actor_extraction,
        help="IQL only: awr (the release: min(exp(β·adv), 100)), filtered (1[adv > 0], "
        "behaviour cloning of the actions the critic rates above V) or crr (1[Q(s, a) > "
        "Q(s, π(s))]: above the actor's own action); the last two are not the release's",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--eval-metaworld",
        metavar="TASK",
        help="also evaluate the policy in Meta-World every --eval-every updates (a learning "
        "curve in config.json's 'evaluations'; the saved policy is the final one)",
    )
    p.add_argument(
        "--eval-maniskill",
        metavar="TASK",
        help="the same in the colour-swapped ManiSkill TASK (pick, place, push, pull; 50 steps)",
    )
    p.add_argument("--eval-every", type=int, default=2000, help="updates between evaluations")
    p.add_argument("--eval-episodes", type=int, default=20, help="episodes per evaluation")
    p.add_argument("--eval-seed", type=int, default=0, help="evaluation seed")
    p.add_argument("--workers", type=int, default=2, help="rollout processes")
    p.set_defaults(handler=run_train)


def _add_eval(commands: Any) -> None:
    p = commands.add_parser(
        "eval",
        help="a policy's success rate in Meta-World or ManiSkill, or its actions against a "
        "transition file",
        description="With --metaworld TASK: seeded rollouts of 500 steps (success: any success "
        "within the episode; the policy observes the goal as its training data did: hidden, as "
        "the play data is stored, unless it was trained on goal-visible data). With "
        "--maniskill TASK: seeded 50-step rollouts in the colour-swapped task (success: the "
        "larger cube meets the task's test at any step). With "
        "DATA: the mean squared action error to the data's actions, overall and on the "
        "transitions of the highest reward decile.",
    )
    p.add_argument("policy", type=Path, help="policy checkpoint (recouple policy train)")
    p.add_argument("data", type=Path, nargs="?", help="transition .npz file")
    p.add_argument("--metaworld", metavar="TASK", help="e.g. pick-place (needs the [sim] extra)")
    p.add_argument(
        "--maniskill", metavar="TASK", help="pick, place, push or pull, colours swapped ([sim])"
    )
    p.add_argument("--episodes", type=int, default=20, help="evaluation episodes")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed")
    p.add_argument("--workers", type=int, default=2, help="rollout processes")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(handler=run_eval)


def _fail(message: str) -> int:
    print(f"recouple: error: {message}", file=sys.stderr)
    return 2


def run_relabel(args: argparse.Namespace) -> int:
    """``recouple relabel``."""
    try:
        data = load_transitions(args.data)
        text = args.task or data.task_text
        scorer = load_scorer(args.checkpoint, text, cache_dir=args.cache_dir)
        out = relabel(scorer, data, task_text=text, source=str(args.checkpoint))
    except ValueError as exc:
        return _fail(str(exc))
    out.save(args.out)
    info = out.meta["relabelled"]
    print(f"relabelled {out.n_transitions} transitions for {text!r}: raw reward range ", end="")
    print(f"[{info['raw_min']:.4g}, {info['raw_max']:.4g}] -> [0, 1]; saved to {args.out}")
    if args.minari_id:
        from recouple_core.offline.minari_format import export_minari

        print(f"Minari dataset {args.minari_id}: {export_minari(out, args.minari_id)}")
    return 0


def _configs(args: argparse.Namespace) -> IQLConfig | BCConfig:
    common: dict[str, Any] = {
        "hidden": tuple(int(h) for h in args.hidden.split(",")),
        "lr": args.lr,
        "device": args.device,
    }
    for key in ("steps", "batch_size"):
        if getattr(args, key) is not None:
            common[key] = getattr(args, key)
    if args.algo == "bc":
        return BCConfig(**common)
    return IQLConfig(
        **common,
        discount=args.discount,
        expectile=args.expectile,
        beta=args.beta,
        actor_extraction=args.actor_extraction,
    )


def _periodic_evaluation(args: argparse.Namespace, observation: str) -> PeriodicEvaluation | None:
    """The ``--eval-metaworld`` learning curve's evaluator, or None without it.

    Raises:
        ValueError: On an unknown task or a bad count.
    """
    if args.eval_metaworld is None and args.eval_maniskill is None:
        return None
    if args.eval_metaworld is not None and args.eval_maniskill is not None:
        raise ValueError("give --eval-metaworld or --eval-maniskill, not both")
    if args.eval_episodes < 1:
        raise ValueError(f"eval_episodes must be at least 1, got {args.eval_episodes}")
    scratch = args.out.parent / f".{args.out.name}-snapshot"
    common = {"episodes": args.eval_episodes, "seed": args.eval_seed, "workers": args.workers}
    if args.eval_maniskill is not None:
        from recouple_core.simulators.maniskill.play import maniskill_evaluator

        evaluate = maniskill_evaluator(args.eval_maniskill, scratch, **common)
    else:
        from recouple_core.simulators.metaworld.policy_rollout import metaworld_evaluator

        evaluate = metaworld_evaluator(
            args.eval_metaworld, scratch, observation=observation, **common
        )
    return PeriodicEvaluation(args.eval_every, evaluate)


def run_train(args: argparse.Namespace) -> int:
    """``recouple policy train``."""
    try:
        config = _configs(args)
        data = load_transitions(args.data)
        observation = str(data.meta.get("observation", "goal-hidden"))
        evaluation = _periodic_evaluation(args, observation)
    except ValueError as exc:
        return _fail(str(exc))
    rng = seed_everything(args.seed)
    progress = not args.quiet
    if isinstance(config, IQLConfig):
        iql, history = train_iql(data, config, rng, progress=progress, evaluation=evaluation)
        actor = iql.actor
    else:
        bc, history = train_bc(data, config, rng, progress=progress, evaluation=evaluation)
        actor = bc.actor
    curve = evaluation.records if evaluation is not None else []
    extra = {
        "train": config.to_dict(),
        "seed": args.seed,
        "observation": observation,
        "data": _data_summary(args.data, data),
        "history": history,
        "evaluations": curve,
    }
    save_policy(args.out, actor, algorithm=args.algo, extra=extra)
    final = {k: round(v, 5) for k, v in history[-1].items()}
    print(f"{args.algo}: {json.dumps(final)}")
    for point in curve:
        print(
            f"  step {point['step']:.0f}: success {point['success_rate']:.3f}, "
            f"return {point['mean_return']:.1f}"
        )
    print(f"saved to {args.out}")
    return 0


def _data_summary(path: Path, data: TransitionData) -> dict[str, Any]:
    return {
        "path": str(path),
        "n_transitions": data.n_transitions,
        "n_episodes": len(data.episode_bounds()),
        "task_text": data.task_text,
        "relabelled": data.meta.get("relabelled"),
    }


def offline_metrics(policy: Policy, data: TransitionData) -> dict[str, float]:
    """Mean squared action error ‖π(s) − a‖² of ``policy`` on ``data``.

    Returns:
        ``action_mse`` over all transitions and ``action_mse_top_decile`` over those whose
        reward is at least the 90th percentile, with ``n_transitions``.
    """
    error = np.square(policy.act(data.obs) - data.actions).sum(-1)  # (M,)
    top = data.rewards >= np.quantile(data.rewards, 0.9)
    return {
        "n_transitions": float(data.n_transitions),
        "action_mse": float(error.mean()),
        "action_mse_top_decile": float(error[top].mean()),
    }


def _rollout_metrics(args: argparse.Namespace) -> dict[str, float]:
    common = {"episodes": args.episodes, "seed": args.seed, "workers": args.workers}
    if args.maniskill is not None:
        from recouple_core.simulators.maniskill.play import evaluate_policy as maniskill

        result = maniskill(args.policy, args.maniskill, **common)
    else:
        from recouple_core.simulators.metaworld.policy_rollout import evaluate_policy

        result = evaluate_policy(args.policy, args.metaworld, **common)
    return {
        "episodes": float(args.episodes),
        "success_rate": result.success_rate,
        "mean_return": float(result.returns.mean()),
    }


def run_eval(args: argparse.Namespace) -> int:
    """``recouple policy eval``."""
    if args.data is None and args.metaworld is None and args.maniskill is None:
        return _fail("give a transition file DATA, --metaworld TASK or --maniskill TASK")
    if args.metaworld is not None and args.maniskill is not None:
        return _fail("give --metaworld or --maniskill, not both")
    try:
        metrics: dict[str, float] = {}
        if args.data is not None:
            metrics.update(offline_metrics(load_policy(args.policy), load_transitions(args.data)))
        if args.metaworld is not None or args.maniskill is not None:
            metrics.update(_rollout_metrics(args))
    except ValueError as exc:
        return _fail(str(exc))
    if args.json:
        print(json.dumps(metrics))
        return 0
    print("| metric | value |\n|---|---|")
    for key, value in metrics.items():
        print(f"| {key} | {value:.4g} |")
    return 0
