"""Play data and policy evaluation in the colour-swapped ManiSkill tasks (docs/offline_rl.md).

The paper's downstream ManiSkill experiment trains a policy offline on each task's
colour-swapped (out-of-distribution) play data, relabelled by a reward model, and evaluates it
in the swapped environment. The authors' play data came from SAC agents; ours comes from the
scripted oracles of :mod:`~recouple_core.simulators.maniskill.oracles`, at four levels of
optimality (:data:`SOURCES`), the same number of 50-step episodes of each:

- ``intended``: the oracle on the larger cube (the task);
- ``other-cube``: the oracle on the smaller cube (what a colour-confounded reward prefers in the
  swapped colours: the smaller cube there has the larger cube's training colour);
- ``noisy``: the oracle on the larger cube with Gaussian action noise (std :data:`NOISE_STD`,
  clipped to [-1, 1]);
- ``random``: uniform actions in [-1, 1]^7.

Every episode is a full 50-step episode in the swapped variant. A source's episodes are
simulated in chunks of :data:`CHUNK`, each chunk in one fresh environment, so the data do not
depend on the number of workers (an episode depends on the episodes its environment ran before
it, so the chunks are fixed). The environment reward of a
step is ManiSkill's sparse reward for the larger cube: 1 when it meets the task's success test
after the step, else 0 (in the ``other-cube`` episodes, collected in the environment whose
target is the smaller cube, that is ``info["other_success"]``). Episode seeds are hashes of
(seed, task, source, index), apart from the suite's collection seeds; evaluation seeds derive
from (evaluation seed, :data:`EVAL_STREAM`, episode index).

An evaluation episode runs the policy for 50 steps from a seeded reset in the swapped
environment and succeeds if the larger cube meets the success test at any step (the release's
"any success within the episode").
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from recouple_core.offline.transitions import TransitionData, load_transitions
from recouple_core.policy.checkpoint import load_policy, save_policy
from recouple_core.policy.networks import DeterministicActor
from recouple_core.simulators.evaluation import (
    EvalResult,
    episode_seeds,
    map_with_policy,
    worker_policy,
)
from recouple_core.simulators.maniskill.collection import (
    STATE_EPISODE_STEPS,
    _init_worker,
    package_versions,
)
from recouple_core.simulators.maniskill.oracles import ScriptedOracle, make_env
from recouple_core.simulators.maniskill.texts import TASK_TEXTS

SOURCES = ("intended", "other-cube", "noisy", "random")
POLICY_TASKS = ("pick", "pull")
"""The swapped tasks of the paper's ManiSkill policy claim."""
NOISE_STD = 0.4
PLAY_VERSION = 1  # bump when the play data's episodes change: cached files go stale
OBS_DIM, ACT_DIM = 52, 7
CHUNK = 25  # episodes per fresh environment (and per job of a worker)


def play_seed(seed: int, task: str, source: str, index: int) -> int:
    """Seed of play episode ``index`` of ``source`` in ``task``: disjoint from the suite's."""
    digest = hashlib.sha256(f"play/{seed}/{task}/{source}/{index}".encode()).digest()
    return int.from_bytes(digest[:4], "little") >> 1


def _actions(
    source: str, oracle: ScriptedOracle, env: Any, rng: np.random.Generator, noise_std: float
) -> Any:
    if source == "random":
        return rng.uniform(-1.0, 1.0, ACT_DIM).astype(np.float32)
    action = oracle.act(env.unwrapped)
    if source == "noisy":
        action = np.clip(action + rng.normal(0.0, noise_std, ACT_DIM), -1.0, 1.0)
    return np.asarray(action, dtype=np.float32)


def _state(obs: Any) -> np.ndarray:
    return np.asarray(obs[0].cpu().numpy(), dtype=np.float32)


def play_episodes(
    task: str,
    source: str,
    indices: Sequence[int],
    seed: int,
    steps: int = STATE_EPISODE_STEPS,
    noise_std: float = NOISE_STD,
) -> dict[str, np.ndarray]:
    """Roll ``source`` out for the given episode indices in one fresh swapped environment
    (``noise_std``: the ``noisy`` source's action noise).

    Returns:
        ``obs`` (n, steps + 1, 52), ``actions`` (n, steps, 7), ``rewards`` (n, steps) (the
        larger cube's success after each step), ``seed`` (n,).
    """
    if source not in SOURCES:
        raise ValueError(f"unknown play source {source!r}; known: {', '.join(SOURCES)}")
    target = "smaller" if source == "other-cube" else "larger"
    larger_key = "other_success" if target == "smaller" else "success"
    env = make_env(task, target, swap_colors=True, episode_steps=steps)
    oracle = ScriptedOracle(task)
    seeds = [play_seed(seed, task, source, i) for i in indices]
    obs_out, act_out, rew_out = [], [], []
    try:
        for s in seeds:
            rng = np.random.default_rng(s)
            obs, _ = env.reset(seed=s)
            oracle.reset()
            states, actions, rewards = [_state(obs)], [], []
            for _ in range(steps):
                action = _actions(source, oracle, env, rng, noise_std)
                obs, _, _, _, info = env.step(action)
                states.append(_state(obs))
                actions.append(action)
                rewards.append(float(info[larger_key][0]))
            obs_out.append(np.stack(states))
            act_out.append(np.stack(actions))
            rew_out.append(np.asarray(rewards, dtype=np.float32))
    finally:
        env.close()
    return {
        "obs": np.stack(obs_out),
        "actions": np.stack(act_out),
        "rewards": np.stack(rew_out),
        "seed": np.array(seeds, dtype=np.int64),
    }


PlayJob = tuple[str, str, tuple[int, ...], int, float]


def _play_job(job: PlayJob) -> tuple[PlayJob, dict[str, np.ndarray]]:
    task, source, indices, seed, noise_std = job
    return job, play_episodes(task, source, indices, seed, noise_std=noise_std)


def _pool_map(fn: Callable[[Any], Any], jobs: Sequence[Any], workers: int) -> Iterator[Any]:
    """``fn`` over ``jobs`` in ``workers`` spawned processes (SAPIEN hangs in a forked child)."""
    if workers <= 1:
        _init_worker()
        yield from map(fn, jobs)
        return
    with mp.get_context("spawn").Pool(workers, initializer=_init_worker) as pool:
        yield from pool.imap_unordered(fn, jobs)


def play_config(
    task: str,
    episodes_per_source: int,
    seed: int,
    sources: Sequence[str] = SOURCES,
    noise_std: float = NOISE_STD,
) -> dict[str, Any]:
    """What decides a task's play data: a changed value means new episodes."""
    return {
        "kind": "maniskill-play",
        "version": PLAY_VERSION,
        "task": task,
        "episodes_per_source": episodes_per_source,
        "seed": seed,
        "sources": list(sources),
        "noise_std": noise_std,
        "episode_steps": STATE_EPISODE_STEPS,
        "packages": package_versions(),
    }


def play_transitions(
    task: str,
    *,
    episodes_per_source: int,
    seed: int = 0,
    cache_dir: Path | None = None,
    workers: int = 2,
    progress: bool = False,
    sources: Sequence[str] = SOURCES,
    noise_std: float = NOISE_STD,
) -> TransitionData:
    """``task``'s swapped play data as transitions (environment reward, not normalised).

    The mix is :data:`SOURCES` with action noise :data:`NOISE_STD` unless ``sources`` (a subset,
    in :data:`SOURCES` order) or ``noise_std`` say otherwise (a diagnosis's other mixes).
    ``meta`` holds the composition (episodes per source), each source's success rate (an
    episode succeeds when the larger cube meets the test at any step), the collection's wall
    time and the config. With ``cache_dir`` the data are kept in a file named by a hash of the
    config and loaded from there next time.
    """
    from tqdm.auto import tqdm

    if task not in TASK_TEXTS:
        raise ValueError(f"unknown ManiSkill task {task!r}; known: {', '.join(TASK_TEXTS)}")
    if episodes_per_source < 1:
        raise ValueError(f"episodes_per_source must be >= 1, got {episodes_per_source}")
    unknown = set(sources) - set(SOURCES)
    if unknown or not sources:
        raise ValueError(f"sources: expected some of {', '.join(SOURCES)}, got {list(sources)}")
    sources = [s for s in SOURCES if s in sources]
    config = play_config(task, episodes_per_source, seed, sources, noise_std)
    digest = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:10]
    path = None if cache_dir is None else Path(cache_dir) / f"{task}-play-{digest}.npz"
    if path is not None and path.is_file():
        return load_transitions(path)
    jobs: list[PlayJob] = [
        (task, source, tuple(range(i, min(i + CHUNK, episodes_per_source))), seed, noise_std)
        for source in sources
        for i in range(0, episodes_per_source, CHUNK)
    ]
    start = time.perf_counter()
    done: dict[tuple[str, int], dict[str, np.ndarray]] = {}
    bar = tqdm(
        total=len(sources) * episodes_per_source,
        desc=f"ManiSkill {task} play episodes",
        unit="ep",
        disable=not progress,
    )
    with bar:
        for (_, source, indices, _, _), arrays in _pool_map(_play_job, jobs, workers):
            done[source, indices[0]] = arrays
            bar.update(len(indices))
    wall = time.perf_counter() - start
    parts = [done[key] for key in sorted(done, key=lambda k: (sources.index(k[0]), k[1]))]
    obs = np.concatenate([p["obs"] for p in parts])
    rewards = np.concatenate([p["rewards"] for p in parts])
    by_episode = np.repeat(np.array(sources), episodes_per_source)
    success = {s: float((rewards[by_episode == s] > 0).any(axis=1).mean()) for s in sources}
    data = TransitionData.from_segments(
        obs[:, :-1],
        np.concatenate([p["actions"] for p in parts]),
        obs[:, 1:],
        rewards,
        task_text=TASK_TEXTS[task],
        meta={
            "task": task,
            "suite": "maniskill",
            "split": "swapped colours (OOD)",
            "segments": len(obs),
            "segment_length": int(rewards.shape[1]),
            "composition": {s: episodes_per_source for s in sources},
            "source_success": success,
            "collection_wall_s": round(wall, 1),
            "workers": workers,
            "config": config,
            "observation": "state",
            "reward": "environment: sparse success of the larger cube",
        },
    )
    if path is not None:
        data.save(path)
    return data


def rollout(
    act: Callable[[np.ndarray], np.ndarray], task: str, seed: int, steps: int, env: Any = None
) -> bool:
    """One evaluation episode of ``act`` in the swapped ``task`` from ``reset(seed)``: whether
    the larger cube met the success test at any step.

    The episode runs in a fresh environment (:func:`evaluation_env`) unless ``env`` is given: an
    episode depends on what its environment simulated before (measured: the same seed gives
    other actions from the second step on after an earlier episode), so a fresh one per episode
    keeps the result independent of how episodes are shared among workers.
    """
    own = env is None
    env = evaluation_env(task, steps) if own else env
    try:
        obs, _ = env.reset(seed=seed)
        for _ in range(steps):
            action = np.clip(act(_state(obs)), -1.0, 1.0).astype(np.float32)
            obs, _, _, _, info = env.step(action)
            if bool(info["success"][0]):
                return True
        return False
    finally:
        if own:
            env.close()


def evaluation_env(task: str, steps: int = STATE_EPISODE_STEPS) -> Any:
    """The swapped ``task`` with the larger cube as target: where policies are evaluated."""
    return make_env(task, "larger", swap_colors=True, episode_steps=steps)


def _eval_job(job: tuple[str, int, int]) -> bool:
    task, seed, steps = job
    return rollout(worker_policy().act, task, seed, steps)


def evaluate_policy(
    path: str | Path,
    task: str,
    *,
    episodes: int = 20,
    seed: int = 0,
    workers: int = 2,
    max_steps: int = STATE_EPISODE_STEPS,
) -> EvalResult:
    """Success rate of a policy checkpoint in the swapped ``task`` over seeded episodes.

    Episode ``i`` starts from a seed derived from (``seed``, i), so the result does not depend
    on ``workers``. ``returns`` are 1 for a success, 0 otherwise (the sparse reward's view).

    Raises:
        ValueError: For an unknown task or a policy not of the state's widths (52 → 7).
    """
    if task not in TASK_TEXTS:
        raise ValueError(f"unknown ManiSkill task {task!r}; known: {', '.join(TASK_TEXTS)}")
    actor = load_policy(path).actor
    if (actor.obs_dim, actor.act_dim) != (OBS_DIM, ACT_DIM):
        raise ValueError(
            f"{path}: the policy maps {actor.obs_dim} → {actor.act_dim}, the ManiSkill state "
            f"needs {OBS_DIM} → {ACT_DIM}"
        )
    start = time.time()
    seeds = episode_seeds(seed, episodes)
    jobs = [(task, int(s), max_steps) for s in seeds]
    outcomes = map_with_policy(path, _eval_job, jobs, workers)
    successes = np.array(outcomes, dtype=bool)
    return EvalResult(
        successes=successes,
        returns=successes.astype(np.float64),
        seeds=seeds,
        wall_s=time.time() - start,
    )


def maniskill_evaluator(
    task: str,
    scratch: str | Path,
    *,
    episodes: int = 20,
    seed: int = 0,
    workers: int = 2,
    max_steps: int = STATE_EPISODE_STEPS,
) -> Callable[[DeterministicActor], dict[str, float]]:
    """An ``evaluate`` for :class:`recouple_core.policy.training.PeriodicEvaluation`: the actor
    saved to ``scratch`` and evaluated on the same seeded episodes at each call.

    Raises:
        ValueError: For an unknown task.
    """
    if task not in TASK_TEXTS:
        raise ValueError(f"unknown ManiSkill task {task!r}; known: {', '.join(TASK_TEXTS)}")

    def evaluate(actor: DeterministicActor) -> dict[str, float]:
        path = save_policy(scratch, actor, algorithm="snapshot", extra={"observation": "state"})
        result = evaluate_policy(
            path, task, episodes=episodes, seed=seed, workers=workers, max_steps=max_steps
        )
        return {"success_rate": result.success_rate, "mean_return": float(result.returns.mean())}

    return evaluate
