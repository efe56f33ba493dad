"""The device kit's policy jobs end to end on the tiny profile: pack here, train without
simulators, evaluate here, the table's rewards and report."""

from __future__ import annotations

import csv
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from experiments.device_kit.policy_jobs import policy_jobs
from experiments.device_kit.policy_pack import (
    load_play,
    load_policy_kit,
    load_rewards,
    pack_policy_kit,
)
from experiments.device_kit.policy_run import evaluate_policy_run
from experiments.paper.policy import MANISKILL_POLICY_BUDGETS, fit_policy
from experiments.paper.policy_table import METHODS, policy_setting, reward_models
from experiments.paper.tables import BUDGETS, TableContext
from recouple_core.encoders.language import load_language_encoder
from recouple_core.offline.relabel import relabel
from recouple_core.policy import load_policy
from tests.experiments.test_device_kit import run_kit_cli

pytestmark = [
    pytest.mark.sim,
    pytest.mark.slow,
    # ManiSkill 3.0.1 calls np.isnan on torch tensors every step (NumPy 2 deprecation, not ours).
    pytest.mark.filterwarnings("ignore:__array_wrap__ must accept:DeprecationWarning"),
]


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_policy_kit_trains_the_tables_policies_without_simulators(tmp_path: Path) -> None:
    encoder = load_language_encoder("hashing:16")
    cache, kit_dir, run_dir = tmp_path / "cache", tmp_path / "kit", tmp_path / "run"
    kit = pack_policy_kit(
        kit_dir, encoder, profile="tiny", seeds=[0, 1], cache_dir=cache, workers=1, progress=False
    )
    assert load_policy_kit(kit_dir) == kit and 0 < kit["bytes"] < 64 * 2**20
    assert len(kit["jobs"]) == 2 * 2 * len(METHODS)  # tasks × seeds × rows
    assert len(list((kit_dir / "rewards").glob("*.npz"))) == 2 * (1 + 4 * 2)  # env, models

    # The kit's play data and rewards are the table's (its own setting and relabelling).
    ctx = TableContext(cache, "tiny", BUDGETS["tiny"], False)
    setting = policy_setting("policy-maniskill", ctx, observation="state", workers=1)
    scorer, accuracies = reward_models(setting, "recouple-ec", 1, encoder, "cpu")
    relabelled = {}
    for task, play in setting.plays.items():
        packed = load_play(kit_dir / kit["play"][task]["file"])
        for key in ("obs", "actions", "next_obs", "episode", "env_rewards"):
            np.testing.assert_array_equal(getattr(packed, key), getattr(play, key))
        expected = relabel(scorer, play, source="recouple-ec seed 1").rewards
        relabelled[task] = play.with_rewards(expected)
        (entry,) = (
            j
            for j in kit["jobs"]
            if (j["task"], j["method"], j["seed"]) == (task, "iql-recouple-ec", 1)
        )
        rewards, _ = load_rewards(kit_dir / entry["rewards"])
        np.testing.assert_array_equal(rewards, expected)
        assert entry["ood_accuracy"] == accuracies[task]

    jobs = policy_jobs(kit)
    assert [j.name for j in jobs[:4]] == [
        "policy-maniskill/pick/iql-recouple-ec/seed 0",
        "policy-maniskill/pull/iql-recouple-ec/seed 0",
        "policy-maniskill/pick/iql-bt-multi/seed 0",
        "policy-maniskill/pull/iql-bt-multi/seed 0",
    ]
    assert [j.method for j in jobs[8:12]] == ["iql-env"] * 2 + ["iql-recouple-ic"] * 2
    assert {j.seed for j in jobs[12:]} == {1}

    args = ["policy-run", str(kit_dir), "--out", str(run_dir), "--device", "cpu"]
    args += ["--workers", "2", "--probe-updates", "2", "--max-updates", "5"]
    args += ["--deadline-min", "15"]
    run_kit_cli(args)
    assert {j["status"] for j in _rows(run_dir / "jobs.csv")} == {"done"}
    summary = (run_dir / "summary.md").read_text()
    assert "24 planned, 24 done, 0 left out" in summary
    assert "| iql hidden=16×16 batch=256 | 2, 6 |" in summary
    checkpoints = sorted(p for p in (run_dir / "policies").iterdir())
    assert len(checkpoints) == 24  # the probes' checkpoints are not kept
    for path in checkpoints:
        policy = load_policy(path)
        assert policy.config["train"]["steps"] == 5
        assert policy.act(np.zeros(policy.actor.obs_dim, np.float32)).shape == (7,)
    # A job's actor is the one the table's training gives on the table's data (same device).
    budget = replace(MANISKILL_POLICY_BUDGETS["tiny"], steps=5)
    _, local, _ = fit_policy(relabelled["pick"], "iql", 1, budget, tmp_path / "local")
    remote = load_file(
        str(run_dir / "policies" / "pick-iql-recouple-ec-seed1" / "policy.safetensors")
    )
    for name, tensor in load_file(str(local / "policy.safetensors")).items():
        assert torch.equal(tensor, remote[name]), name

    paths = evaluate_policy_run(run_dir, tmp_path / "report", workers=1, episodes=2, max_steps=5)
    rows = _rows(paths["csv"])
    assert {(r["task"], r["method"], r["seed"]) for r in rows} == {
        (t, m, str(s)) for t in ("pick", "pull") for m in METHODS for s in (0, 1)
    }
    for r in rows:
        assert (r["ood_accuracy"] == "") == (r["method"] in ("bc", "iql-env"))
        assert 0.0 <= float(r["success"]) <= 1.0
    md = paths["md"].read_text()
    assert "# Paper table: policy-maniskill" in md and "Policies trained on the device" in md
    assert "2 episodes of at most 5 steps" in md and "overridden: 5 updates" in md
    assert paths["scatter"].stat().st_size > 0 and paths["png"].stat().st_size > 0
