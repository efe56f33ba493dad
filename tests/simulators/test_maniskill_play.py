"""ManiSkill play data and policy evaluation in the colour-swapped tasks (docs/offline_rl.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from recouple.cli import main
from recouple_core.offline.transitions import load_transitions
from recouple_core.policy.checkpoint import save_policy
from recouple_core.policy.networks import DeterministicActor
from recouple_core.seeding import seed_everything
from recouple_core.simulators.evaluation import episode_seeds
from recouple_core.simulators.maniskill import ScriptedOracle
from recouple_core.simulators.maniskill.collection import Group
from recouple_core.simulators.maniskill.play import (
    SOURCES,
    evaluate_policy,
    evaluation_env,
    play_episodes,
    play_seed,
    play_transitions,
    rollout,
)

pytestmark = [
    pytest.mark.sim,
    pytest.mark.filterwarnings("ignore:__array_wrap__ must accept:DeprecationWarning"),
]
LARGER = 0.025


def _larger_slot(state: np.ndarray) -> int:
    return 0 if np.isclose(state[35], LARGER) else 1


def test_play_episodes_are_swapped_seeded_and_rewarded_by_the_larger_cube() -> None:
    runs = {source: play_episodes("pull", source, range(2), seed=0) for source in SOURCES}
    for source, arrays in runs.items():
        assert arrays["obs"].shape == (2, 51, 52) and arrays["actions"].shape == (2, 50, 7)
        assert arrays["rewards"].shape == (2, 50)
        assert set(np.unique(arrays["rewards"])) <= {0.0, 1.0}
        assert np.all(np.abs(arrays["actions"]) <= 1.0)
        # the swapped colours: Pull's larger cube is red in training, blue here
        state = arrays["obs"][0, 0]
        slot = _larger_slot(state)
        rgba = state[36:40] if slot == 0 else state[48:52]
        assert np.allclose(rgba, [0.0, 0.0, 1.0, 1.0]), source
    # The oracle on the larger cube pulls it to the line; on the other cube it never does.
    assert runs["intended"]["rewards"].any(axis=1).all()
    assert not runs["other-cube"]["rewards"].any()
    assert not runs["random"]["rewards"][:, :5].any()
    # Noise changes the oracle's actions; each source has its own seeds.
    assert not np.allclose(runs["noisy"]["actions"], runs["intended"]["actions"])
    seeds = np.concatenate([r["seed"] for r in runs.values()])
    assert len(set(seeds.tolist())) == 8
    suite_seeds = {
        Group("pull", s, t).seed(0, i)
        for s in ("train", "val_ood")
        for t in ("larger", "smaller")
        for i in range(2)
    }
    assert not suite_seeds & set(seeds.tolist())
    # Seeded: the same first episode again, in another environment.
    again = play_episodes("pull", "noisy", [0], seed=0)
    assert np.array_equal(again["actions"][0], runs["noisy"]["actions"][0])
    assert again["seed"][0] == play_seed(0, "pull", "noisy", 0)


def test_play_transitions_record_their_composition_and_are_cached(tmp_path: Path) -> None:
    data = play_transitions("pick", episodes_per_source=1, cache_dir=tmp_path, workers=1)
    assert data.n_transitions == 4 * 50 and data.obs_dim == 52 and data.act_dim == 7
    assert data.meta["composition"] == {s: 1 for s in SOURCES}
    assert data.meta["source_success"]["intended"] == 1.0
    assert data.meta["source_success"]["other-cube"] == 0.0
    assert np.array_equal(data.rewards, data.env_rewards)
    # the transitions chain: each episode's next state is its following state
    for start, stop in data.episode_bounds():
        assert np.array_equal(data.obs[start + 1 : stop], data.next_obs[start : stop - 1])
    (_cached,) = tmp_path.glob("pick-play-*.npz")
    again = play_transitions("pick", episodes_per_source=1, cache_dir=tmp_path, workers=1)
    assert np.array_equal(again.obs, data.obs) and again.meta == data.meta
    with pytest.raises(ValueError, match="unknown ManiSkill task"):
        play_transitions("stack", episodes_per_source=1)
    with pytest.raises(ValueError, match="unknown play source"):
        play_episodes("pick", "expert", [0], seed=0)
    # another mix (a diagnosis's): its own cache file, its sources only, the same episode seeds
    mix = play_transitions(
        "pick", episodes_per_source=1, cache_dir=tmp_path, workers=1,
        sources=("noisy", "intended"), noise_std=0.05,
    )  # fmt: skip
    assert mix.meta["composition"] == {"intended": 1, "noisy": 1}  # in SOURCES order
    assert mix.meta["config"]["noise_std"] == 0.05 and len(list(tmp_path.glob("*.npz"))) == 2
    assert np.array_equal(mix.obs[:50], data.obs[:50])  # the intended episode, as before
    noisy = slice(2 * 50, 3 * 50)  # the noisy episode in the full mix
    assert np.abs(mix.actions[50:] - data.actions[noisy]).max() > 0  # less noise: other actions
    with pytest.raises(ValueError, match="sources: expected some of"):
        play_transitions("pick", episodes_per_source=1, sources=("expert",))


def test_evaluation_detects_success_and_does_not_depend_on_workers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    env = evaluation_env("pick")
    oracle = ScriptedOracle("pick")
    try:
        seed = int(episode_seeds(1000, 1)[0])
        oracle.reset()
        assert rollout(lambda obs: oracle.act(env.unwrapped), "pick", seed, 50, env=env)
        assert not rollout(lambda obs: np.zeros(7, np.float32), "pick", seed, 50)
    finally:
        env.close()
    seed_everything(0)
    actor = DeterministicActor(52, 7, (16, 16))
    path = save_policy(tmp_path / "policy", actor, algorithm="bc", extra={"observation": "state"})
    one = evaluate_policy(path, "pull", episodes=3, seed=5, workers=1, max_steps=8)
    two = evaluate_policy(path, "pull", episodes=3, seed=5, workers=2, max_steps=8)
    assert np.array_equal(one.seeds, two.seeds) and np.array_equal(one.seeds, episode_seeds(5, 3))
    assert np.array_equal(one.successes, two.successes)
    assert np.array_equal(one.returns, one.successes.astype(float))
    # the same through the command line
    args = "policy eval POLICY --maniskill pull --episodes 2 --seed 5 --workers 1 --json"
    status = main([str(path) if a == "POLICY" else a for a in args.split()])
    assert status == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == 2 and 0.0 <= out["success_rate"] <= 1.0
    wrong = save_policy(
        tmp_path / "wrong", DeterministicActor(39, 4, (8,)), algorithm="bc", extra={}
    )
    with pytest.raises(ValueError, match="52 → 7"):
        evaluate_policy(wrong, "pull", episodes=1)


def test_the_play_command_writes_a_transition_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "play.npz"
    args = f"policy play --maniskill pull --episodes-per-source 1 --workers 1 --quiet --out {out}"
    assert main(args.split()) == 0
    assert "200 transitions" in capsys.readouterr().out
    data = load_transitions(out)
    assert data.meta["composition"] == {s: 1 for s in SOURCES} and data.obs_dim == 52
    bad = f"policy play --maniskill stack --episodes-per-source 1 --out {out}"
    assert main(bad.split()) == 2
    assert "unknown ManiSkill task 'stack'" in capsys.readouterr().err
