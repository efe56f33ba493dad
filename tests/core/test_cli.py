"""Smoke tests of the command line, run as a user would (subprocesses, tiny budgets)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from recouple_core.testing import make_random_pairs


def recouple(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "recouple.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.fixture
def files(tmp_path: Path, rng: np.random.Generator) -> dict[str, Path]:
    train = make_random_pairs(rng, 64).save(tmp_path / "train.npz")
    val = make_random_pairs(rng, 32).save(tmp_path / "val.npz")
    np.savez(tmp_path / "traj.npz", obs=rng.normal(size=(5, 6)), act=rng.normal(size=(5, 2)))
    return {"train": train, "val": val, "traj": tmp_path / "traj.npz", "dir": tmp_path}


def test_train_eval_score(files: dict[str, Path]) -> None:
    out = files["dir"] / "run"
    done = recouple(
        "train",
        files["train"],
        "--val",
        files["val"],
        "--method",
        "ec",
        "--out",
        out,
        "--max-updates",
        "30",
        "--eval-every",
        "10",
        "--hidden",
        "16,16",
        "--encoder",
        "hashing:16",
        "--quiet",
    )
    assert done.returncode == 0, done.stderr
    assert (out / "model.safetensors").is_file() and (out / "final" / "config.json").is_file()
    assert len(json.loads((out / "history.json").read_text())) == 3
    ev = recouple("eval", out, files["val"], "--json")
    assert ev.returncode == 0, ev.stderr
    accs = json.loads(ev.stdout)
    assert set(accs) == {"t0", "t1"} and all(0 <= a <= 1 for a in accs.values())
    sc = recouple("score", out, files["traj"], "--task", "push the block", "--rationale", "moves")
    assert sc.returncode == 0, sc.stderr
    scores = json.loads(sc.stdout)
    assert len(scores["step_rewards"][0]) == 5
    assert scores["returns"][0] == pytest.approx(sum(scores["step_rewards"][0]), rel=1e-4)
    assert scores["aligned"][0] + scores["orthogonal"][0] == pytest.approx(
        scores["returns"][0], rel=1e-4, abs=1e-5
    )


def test_single_task_bt_trains_one_model_per_task(files: dict[str, Path]) -> None:
    out = files["dir"] / "bt"
    done = recouple(
        "train",
        files["train"],
        "--method",
        "bt",
        "--out",
        out,
        "--max-updates",
        "10",
        "--encoder",
        "hashing:16",
        "--quiet",
    )
    assert done.returncode == 0, done.stderr
    assert json.loads((out / "tasks.json").read_text()) == {
        "push the block": "t0",
        "lift the block": "t1",
    }
    ev = recouple("eval", out, files["val"], "--json")
    assert ev.returncode == 0 and set(json.loads(ev.stdout)) == {"t0", "t1"}


def test_bad_input_gives_a_clear_error(files: dict[str, Path]) -> None:
    bad = files["dir"] / "bad.npz"
    np.savez(bad, obs_a=np.zeros((2, 3, 4)))
    done = recouple("train", bad, "--out", files["dir"] / "x", "--encoder", "hashing:8")
    assert done.returncode == 2
    assert "missing field(s)" in done.stderr and "Traceback" not in done.stderr
    sc = recouple("score", files["dir"], files["traj"], "--task", "x")
    assert sc.returncode == 2 and "not a checkpoint" in sc.stderr
    unknown = recouple("train", files["train"], "--out", files["dir"], "--method", "nope")
    assert unknown.returncode == 2 and "invalid choice" in unknown.stderr
    for table in ("confound", "paper"):
        extra = ["--table", "metaworld"] if table == "paper" else []
        zero = recouple("bench", table, *extra, "--seeds", "0", "--out", files["dir"] / "b")
        assert zero.returncode == 2 and "--seeds: must be at least 1" in zero.stderr
    args = ("bench", "paper", "--out", files["dir"] / "b", "--data-profile", "fifth")
    image = recouple(*args, "--table", "maniskill-image")
    assert image.returncode == 2 and "Traceback" not in image.stderr
    assert "data_profile: table 'maniskill-image' has no data profile 'fifth'" in image.stderr
    assert "(known: paper, quick)" in image.stderr
    policy = recouple(*args[:4], "--table", "policy-metaworld", "--max-updates", "5")
    assert policy.returncode == 2 and "Traceback" not in policy.stderr
    assert "--max-updates and --data-profile do not apply to policy-metaworld" in policy.stderr
    out = ("bench", "paper", "--out", files["dir"] / "p")
    split = recouple(*out, "--table", "metaworld", "--only-seed", "0")
    assert split.returncode == 2 and "apply to the policy tables only" in split.stderr
    methods = recouple(*out, "--table", "policy-metaworld", "--methods", "bc,iql-nope")
    assert methods.returncode == 2 and "--methods: unknown iql-nope" in methods.stderr
    tasks = recouple(*out, "--table", "policy-maniskill", "--tasks", "pick,stack")
    assert tasks.returncode == 2 and "--tasks: expected some of pick, pull" in tasks.stderr
    tasks = recouple(*out, "--table", "policy-metaworld", "--tasks", "pick")
    assert tasks.returncode == 2 and "policy-maniskill only" in tasks.stderr
    merge = recouple(*out, "--table", "policy-metaworld", "--merge")
    assert merge.returncode == 2 and "to merge" in merge.stderr and "Traceback" not in merge.stderr
    wide = recouple(*out, "--table", "policy-maniskill", "--policy-hidden", "256,x")
    assert wide.returncode == 2 and "--policy-hidden: expected positive widths" in wide.stderr
    steps = recouple(*out, "--table", "maniskill", "--policy-steps", "60000")
    assert steps.returncode == 2 and "apply to the policy tables only" in steps.stderr
    merged = recouple(*out, "--table", "policy-maniskill", "--merge", "--policy-steps", "9")
    assert merged.returncode == 2 and "--merge takes the parts' own budget" in merged.stderr


def test_help_lists_the_commands() -> None:
    done = recouple("--help")
    assert done.returncode == 0
    for command in ("train", "eval", "score", "bench"):
        assert command in done.stdout


def test_bench_confound_tiny(tmp_path: Path) -> None:
    done = recouple(
        "bench",
        "confound",
        "--seeds",
        "1",
        "--out",
        tmp_path,
        "--max-updates",
        "5",
        "--n-train",
        "40",
        "--n-val",
        "20",
        "--encoder",
        "hashing:32",
    )
    assert done.returncode == 0, done.stderr
    with (tmp_path / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["method", "task", "split", "seed", "accuracy"]
    assert {r["method"] for r in rows} == {"bt", "bt-multi", "rfp", "recouple-ec", "recouple-ic"}
    assert {r["split"] for r in rows} == {"id", "ood"} and len(rows) == 5 * 4 * 2
    assert "± " in (tmp_path / "results.md").read_text()
    assert (tmp_path / "results.png").stat().st_size > 1000
