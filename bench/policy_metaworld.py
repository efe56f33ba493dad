"""Offline RL on Meta-World's novel Pick-Place play data: IQL with the environment reward vs BC.

The issue's first check (docs/offline_rl.md): with the ground-truth reward, IQL must clearly
beat BC on the same play data, or comparing reward models through IQL means nothing.

Stages (each cached in OUT):

1. ``data``: pick-place's training trajectories at the paper's counts (400 noisy expert, 100
   random, 100 other-init, 100 sibling; the seeds of the Meta-World suite's collection), and
   4000 play segments of T = 32 drawn from them as the suite draws them, saved as
   ``OUT/play-env.npz`` with the environment reward min-max normalised to [0, 1].
2. ``train``: IQL on that reward and BC, per seed, at the budget given on the command line;
   each policy is evaluated on ``--episodes`` seeded episodes of 500 steps (success: any
   success within the episode), and OUT/results.json / results.md are written.

    python bench/policy_metaworld.py --out results/policy_metaworld/quick --steps 20000
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from recouple_core.offline.relabel import minmax_normalise
from recouple_core.offline.transitions import TransitionData, load_transitions
from recouple_core.policy.bc import train_bc
from recouple_core.policy.checkpoint import save_policy
from recouple_core.policy.config import BCConfig, IQLConfig
from recouple_core.policy.iql import train_iql
from recouple_core.seeding import seed_everything
from recouple_core.simulators.metaworld.collection import collect_jobs, plan_jobs
from recouple_core.simulators.metaworld.pairs import play_segments
from recouple_core.simulators.metaworld.policy_rollout import evaluate_policy
from recouple_core.simulators.metaworld.suite import PROFILES
from recouple_core.simulators.metaworld.tasks import NOVEL_TASK, TASKS, task_spec


def build_play_data(out: Path, seed: int) -> TransitionData:
    """Pick-place's play transitions with the environment reward (cached in OUT)."""
    path = out / "play-env.npz"
    if path.is_file():
        return load_transitions(path)
    start = time.time()
    jobs = plan_jobs([NOVEL_TASK], {"train": PROFILES["paper"].train}, seed)
    episodes, cpu = collect_jobs(jobs, workers=2)
    # The suite's own draw of the play segments (suite.py: stream 2 of the task).
    rng = np.random.default_rng([seed, list(TASKS).index(NOVEL_TASK), 2])
    play = play_segments(episodes[(NOVEL_TASK, "train")], 4000, rng)
    composition = dict(zip(*np.unique(play.policy, return_counts=True), strict=True))
    data = TransitionData.from_segments(
        play.obs,
        play.actions,
        play.next_obs,
        play.rewards,
        task_text=task_spec(NOVEL_TASK).text,
        meta={
            "task": NOVEL_TASK,
            "suite_seed": seed,
            "segments": 4000,
            "segment_length": int(play.obs.shape[1]),
            "composition": {str(k): int(v) for k, v in composition.items()},
            "collection_cpu_s": round(cpu, 1),
            "collection_wall_s": round(time.time() - start, 1),
        },
    )
    data = data.with_rewards(minmax_normalise(data.env_rewards), reward="environment, min-max")
    return load_transitions(data.save(path))


def train_and_evaluate(
    data: TransitionData, algo: str, seed: int, args: argparse.Namespace
) -> dict[str, float]:
    """One policy of ``algo`` and ``seed``: train, save, evaluate."""
    rng = seed_everything(seed)
    hidden = tuple(int(h) for h in args.hidden.split(","))
    start = time.time()
    if algo == "iql":
        iql, history = train_iql(data, IQLConfig(steps=args.steps, hidden=hidden), rng)
        actor = iql.actor
    else:
        bc, history = train_bc(data, BCConfig(steps=args.steps, hidden=hidden), rng)
        actor = bc.actor
    train_s = time.time() - start
    path = save_policy(
        args.out / f"{algo}-seed{seed}", actor, algorithm=algo, extra={"history": history}
    )
    result = evaluate_policy(path, NOVEL_TASK, episodes=args.episodes, seed=1000 + seed)
    return {
        "algo": algo,
        "seed": seed,
        "success": result.success_rate,
        "train_s": round(train_s, 1),
        "eval_s": round(result.wall_s, 1),
    }


def blind_expert_success(episodes: int, seed: int) -> dict[str, float]:
    """Success of the scripted expert when it sees the goal slots as the centre of the goal
    range: the ceiling of a policy that does everything right but cannot see the goal, as the
    play data's policies cannot (BENCHMARKS §2 zeroes the goal slots)."""
    from recouple_core.simulators.metaworld.episode import make_env, make_expert
    from recouple_core.simulators.metaworld.policy_rollout import episode_seeds, rollout

    expert = make_expert(NOVEL_TASK)
    probe = make_env(NOVEL_TASK, 0)
    centre = (probe.goal_space.low + probe.goal_space.high) / 2
    probe.close()

    def act(obs: np.ndarray) -> np.ndarray:
        return np.asarray(expert.get_action(np.concatenate([obs[:36], centre])), np.float32)

    seeds = episode_seeds(seed, episodes)
    blind = [rollout(act, NOVEL_TASK, int(s))[0] for s in seeds]
    return {"blind_expert_success": float(np.mean(blind)), "goal_centre": centre.tolist()}


def write_report(rows: list[dict[str, float]], out: Path, args: argparse.Namespace) -> None:
    """results.json and results.md: success rate mean ± std over seeds."""
    (out / "results.json").write_text(json.dumps(rows, indent=1))
    lines = ["| method | success (mean ± std) | per seed |", "|---|---|---|"]
    for algo, label in (("iql", "IQL, environment reward"), ("bc", "BC")):
        rates = [float(r["success"]) for r in rows if r["algo"] == algo]
        if not rates:
            continue
        lines.append(
            f"| {label} | {np.mean(rates):.3f} ± {np.std(rates):.3f} | "
            + ", ".join(f"{r:.2f}" for r in rates)
            + " |"
        )
    header = (
        f"Meta-World {NOVEL_TASK}, play data of OUT/play-env.npz; {args.steps} updates, "
        f"hidden {args.hidden}, {args.episodes} evaluation episodes per policy.\n\n"
    )
    (out / "results.md").write_text(header + "\n".join(lines) + "\n")
    print(header + "\n".join(lines))


def main() -> None:
    """Parse the arguments and run both stages."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--hidden", default="512,512")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--suite-seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--data-only", action="store_true", help="stop after the play data")
    parser.add_argument(
        "--blind-expert", action="store_true", help="only the goal-blind expert's success rate"
    )
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(args.threads)
    if args.blind_expert:
        result = blind_expert_success(args.episodes, 1000)
        (args.out / "blind_expert.json").write_text(json.dumps(result, indent=1))
        print(json.dumps(result))
        return
    data = build_play_data(args.out, args.suite_seed)
    print(json.dumps(dict(data.meta), indent=1))
    if args.data_only:
        return
    rows: list[dict[str, float]] = []
    for seed in range(args.seeds):
        for algo in ("iql", "bc"):
            rows.append(train_and_evaluate(data, algo, seed, args))
            write_report(rows, args.out, args)  # after every run: partial results survive


if __name__ == "__main__":
    main()
