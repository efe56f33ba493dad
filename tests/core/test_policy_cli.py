"""Smoke tests of ``recouple relabel`` and ``recouple policy``: one run as a user would (a
subprocess), the rest through ``recouple.cli.main`` in this process (importing torch costs seconds).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from recouple.cli import main
from recouple_core.checkpoint import save_checkpoint
from recouple_core.encoders.language import HashingEncoder
from recouple_core.encoders.trajectory import StateEncoder
from recouple_core.inference import RewardScorer
from recouple_core.offline.relabel import minmax_normalise
from recouple_core.offline.transitions import TransitionData, load_transitions
from recouple_core.policy.checkpoint import load_policy, save_policy
from recouple_core.policy.networks import DeterministicActor
from recouple_core.reward.model import RewardModel
from recouple_core.seeding import seed_everything

TASK = "pick up the puck"


def recouple(*args: str | Path, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "recouple.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, **env},
    )


@pytest.fixture
def files(tmp_path: Path, rng: np.random.Generator) -> dict[str, Path]:
    states = rng.normal(size=(8, 11, 4)).astype(np.float32)
    data = TransitionData.from_segments(
        states[:, :-1],
        rng.uniform(-1, 1, size=(8, 10, 2)),
        states[:, 1:],
        rng.normal(size=(8, 10)),
        task_text=TASK,
    )
    seed_everything(0)
    model = RewardModel(StateEncoder(4, 2, 16, hidden=(8,)))
    save_checkpoint(tmp_path / "reward", model, encoder_spec="hashing:16", encoder_dim=16)
    return {
        "data": data.save(tmp_path / "play.npz"),
        "reward": tmp_path / "reward",
        "dir": tmp_path,
    }


def run(capsys: pytest.CaptureFixture[str], *args: str | Path) -> tuple[int, str, str]:
    """``recouple ARGS`` in this process: (exit status, stdout, stderr)."""
    try:
        status = main([str(a) for a in args])
    except SystemExit as exc:  # argparse errors
        status = int(exc.code or 0)
    out = capsys.readouterr()
    return status, out.out, out.err


def test_relabel_train_eval(files: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    out = files["dir"] / "relabelled.npz"
    minari = str(files["dir"] / "minari")
    args = ("--out", out, "--minari-id", "recouple/play-v0")
    done = recouple("relabel", files["reward"], files["data"], *args, MINARI_DATASETS_PATH=minari)
    assert done.returncode == 0, done.stderr
    assert "relabelled 80 transitions" in done.stdout
    assert (Path(minari) / "recouple" / "play-v0" / "data" / "metadata.json").is_file()
    relabelled, original = load_transitions(out), load_transitions(files["data"])
    seed_everything(0)
    model = RewardModel(StateEncoder(4, 2, 16, hidden=(8,)))
    raw = RewardScorer(model, HashingEncoder(16)).score(
        original.obs[None], original.actions[None], TASK
    )
    np.testing.assert_allclose(relabelled.rewards, minmax_normalise(raw.step_rewards[0]), atol=1e-6)
    for algo, steps in (("iql", 6), ("bc", 4)):
        policy = files["dir"] / algo
        args = ("--algo", algo, "--steps", steps, "--hidden", "8", "--batch-size", "16")
        status, _, err = run(capsys, "policy", "train", out, "--out", policy, *args, "--quiet")
        assert status == 0, err
        config = load_policy(policy).config
        assert config["algorithm"] == algo and config["train"]["steps"] == steps
        assert config["history"][-1]["step"] == steps and config["data"]["n_episodes"] == 8
        status, printed, err = run(capsys, "policy", "eval", policy, out, "--json")
        assert status == 0, err
        metrics = json.loads(printed)
        assert metrics["n_transitions"] == 80 and metrics["action_mse"] > 0
    policy = files["dir"] / "iql-filtered"
    args = ("--steps", 3, "--hidden", "8", "--actor-extraction", "filtered", "--quiet")
    status, _, err = run(capsys, "policy", "train", out, "--out", policy, *args)
    assert status == 0, err
    assert load_policy(policy).config["train"]["actor_extraction"] == "filtered"
    status, _, err = run(capsys, "policy", "train", out, "--out", policy, "--actor-extraction", "x")
    assert status == 2 and "invalid choice" in err


def test_bad_input_gives_a_clear_error(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    status, _, err = run(
        capsys, "relabel", files["dir"], files["data"], "--out", files["dir"] / "x"
    )
    assert status == 2 and "not a checkpoint" in err and "Traceback" not in err
    status, _, err = run(
        capsys, "policy", "train", files["data"], "--out", files["dir"], "--steps", "0"
    )
    assert status == 2 and "steps must be at least 1" in err
    status, _, err = run(capsys, "policy", "eval", files["dir"], files["data"])
    assert status == 2 and "not a policy checkpoint" in err
    status, _, err = run(
        capsys, "policy", "train", files["data"], "--out", files["dir"], "--algo", "sac"
    )
    assert status == 2 and "invalid choice" in err
    status, _, err = run(capsys, "policy", "eval", files["dir"] / "bc")
    assert status == 2 and "give a transition file DATA, --metaworld TASK or --maniskill" in err
    policy = files["dir"] / "p"
    save_policy(policy, DeterministicActor(4, 2, (8,)), algorithm="bc", extra={})
    status, _, err = run(capsys, "policy", "eval", policy, "--metaworld", "pick-place")
    assert status == 2 and "Meta-World needs 39 → 4" in err
    status, _, err = run(capsys, "policy", "eval", policy, "--metaworld", "open-door")
    assert status == 2 and "unknown Meta-World task 'open-door'" in err
    status, _, err = run(capsys, "policy", "eval", policy, "--maniskill", "pick")
    assert status == 2 and "the ManiSkill state needs 52 → 7" in err
    status, _, err = run(capsys, "policy", "eval", policy, "--maniskill", "stack")
    assert status == 2 and "unknown ManiSkill task 'stack'" in err
    both = ("--maniskill", "pick", "--metaworld", "pick-place")
    status, _, err = run(capsys, "policy", "eval", policy, *both)
    assert status == 2 and "not both" in err
    status, helped, _ = run(capsys, "--help")
    assert status == 0 and "policy" in helped and "relabel" in helped


def test_train_with_a_bad_periodic_evaluation_is_a_clear_error(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    base = ("policy", "train", files["data"], "--out", files["dir"] / "p", "--steps", "2")
    status, _, err = run(capsys, *base, "--eval-metaworld", "pick-place", "--eval-every", "0")
    assert status == 2 and "every must be at least 1" in err and "Traceback" not in err
    status, _, err = run(capsys, *base, "--eval-metaworld", "open-door")
    assert status == 2 and "unknown Meta-World task 'open-door'" in err
    status, _, err = run(capsys, *base, "--eval-metaworld", "pick-place", "--eval-episodes", "0")
    assert status == 2 and "eval_episodes must be at least 1" in err
    status, _, err = run(capsys, *base, "--eval-maniskill", "stack")
    assert status == 2 and "unknown ManiSkill task 'stack'" in err
    assert not (files["dir"] / "p").exists()
