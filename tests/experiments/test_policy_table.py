"""The policy table end to end on a toy budget: its own code path, numbers from the runs."""

from __future__ import annotations

import csv
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path

import numpy as np
import pytest

from experiments.paper import policy_table
from experiments.paper.policy_table import correlations, merge_policy_parts, run_policy_table
from experiments.paper.tables import TableContext
from recouple_core.encoders.language import load_language_encoder
from recouple_core.simulators.metaworld import TrajectoryCounts

pytestmark = [
    pytest.mark.sim,
    pytest.mark.slow,
    # ManiSkill 3.0.1 calls np.isnan on torch tensors every step (NumPy 2 deprecation, not ours).
    pytest.mark.filterwarnings("ignore:__array_wrap__ must accept:DeprecationWarning"),
]

METHODS = ["bc", "iql-env", "iql-bt-multi", "iql-rfp", "iql-recouple-ec", "iql-recouple-ic"]


def _tiny_suite(self: TableContext, suite: str) -> dict[str, object]:
    """The tiny profile's suite with 60-step episodes, so that the test takes seconds."""
    counts = TrajectoryCounts(1, 1, 1, 1, max_steps=60)
    return {
        "train_counts": counts,
        "val_counts": counts,
        "train_pairs": 20,
        "val_pairs": 10,
        "play_per_task": 10,
    }


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_the_policy_table_trains_every_method_and_reports_its_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(TableContext, "overrides", _tiny_suite)
    encoder = load_language_encoder("hashing:16")
    kwargs = {"profile": "tiny", "cache_dir": tmp_path / "cache", "encoder": encoder}
    kwargs |= {"progress": False, "workers": 1}
    scored: list[object] = []
    trained: list[object] = []
    relabel, train_policy = policy_table.relabel, policy_table.train_policy

    def spy_relabel(scorer: object, data: object, **kw: object) -> object:
        out = relabel(scorer, data, **kw)  # type: ignore[arg-type]
        scored.append(out)
        return out

    def spy_train(data: object, *args: object, **kw: object) -> object:
        trained.append(data)
        return train_policy(data, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(policy_table, "relabel", spy_relabel)
    monkeypatch.setattr(policy_table, "train_policy", spy_train)
    paths = run_policy_table("policy-metaworld", seeds=[0], out_dir=tmp_path / "a", **kwargs)
    # The reward models score the observations they were trained on (goal slots zeroed); the
    # goal-visible policies learn from the same transitions with the goal in, and those rewards.
    assert len(scored) == 4 and len(trained) == 6
    for relabelled, data in zip(scored, trained[2:], strict=True):
        assert np.all(relabelled.obs[:, 36:39] == 0)  # type: ignore[attr-defined]
        assert np.any(data.obs[:, 36:39] != 0)  # type: ignore[attr-defined]
        assert np.array_equal(data.rewards, relabelled.rewards)  # type: ignore[attr-defined]
        assert np.array_equal(data.actions, relabelled.actions)  # type: ignore[attr-defined]
    monkeypatch.setattr(policy_table, "relabel", relabel)
    monkeypatch.setattr(policy_table, "train_policy", train_policy)
    assert {p.name for p in paths.values()} == {
        "results.csv",
        "results.md",
        "results.png",
        "scatter.png",
    }
    assert all(p.stat().st_size > 0 for p in paths.values())
    rows = _rows(paths["csv"])
    assert [r["method"] for r in rows] == METHODS and {r["seed"] for r in rows} == {"0"}
    for r in rows:
        assert 0.0 <= float(r["success"]) <= 1.0 and float(r["train_s"]) > 0
        # OOD reward accuracy exactly for the IQL runs on a reward model's relabelling
        assert (r["ood_accuracy"] == "") == (r["method"] in ("bc", "iql-env"))
        # the reward diagnostics for every IQL run; the environment's own reward ranks as itself
        assert (r["reward_mean"] == "") == (r["method"] == "bc")
    env = next(r for r in rows if r["method"] == "iql-env")
    assert float(env["step_spearman_env"]) == pytest.approx(1.0)
    assert float(env["segment_spearman_env"]) == pytest.approx(1.0)
    assert 0.0 <= float(env["reward_mean"]) <= 1.0
    md = paths["md"].read_text()
    assert all(f"| {m} |" in md for m in METHODS) and "Pearson" in md
    # Every policy was evaluated (in tiny, a curve point every 2 updates, the last the final).
    policies = tmp_path / "cache" / "policies" / "policy-metaworld-tiny"
    assert sorted(p.name for p in policies.iterdir() if not p.name.startswith(".")) == sorted(
        f"{m}-seed0" for m in METHODS
    )
    # Another seed trains other reward models and policies: other numbers, not a fixed table.
    other = run_policy_table("policy-metaworld", seeds=[1], out_dir=tmp_path / "b", **kwargs)
    again = _rows(other["csv"])
    assert [r["method"] for r in again] == METHODS and {r["seed"] for r in again} == {"1"}
    returns = [float(r["mean_return"]) for r in rows]
    assert returns != [float(r["mean_return"]) for r in again]
    accuracies = [r["ood_accuracy"] for r in rows if r["ood_accuracy"]]
    assert accuracies != [r["ood_accuracy"] for r in again if r["ood_accuracy"]]

    # Split into parts (as two processes side by side would run them) and merged: the same rows
    # as the run in one process, and the report of both seeds.
    split = tmp_path / "split"
    parts = [
        ([0], ["iql-rfp", "bc"]),
        ([0], ["iql-env", "iql-bt-multi", "iql-recouple-ec", "iql-recouple-ic"]),
        ([1], METHODS),
    ]
    for seeds, methods in parts:
        part = run_policy_table(
            "policy-metaworld", seeds=seeds, out_dir=split, methods=methods, part=True, **kwargs
        )
        assert part["part"].parent == split / "parts" and not (split / "results.md").exists()
    merged = merge_policy_parts(split, command="merged")
    together = _rows(merged["csv"])
    assert [(r["method"], r["seed"]) for r in together] == [(m, s) for s in "01" for m in METHODS]
    fields = ("success", "mean_return", "ood_accuracy")
    assert [[r[f] for f in fields] for r in together] == [
        [r[f] for f in fields] for r in rows + again
    ]
    md = merged["md"].read_text()
    # run one after another here: not reported as side by side
    assert "3 parts" in md and "3 parts side by side" not in md
    assert "Partial" not in md and "Command: `merged`" in md


def test_a_merge_names_what_is_missing_and_refuses_duplicates(tmp_path: Path) -> None:
    def part(
        name: str,
        rows: list[tuple[str, int]],
        finished: bool = True,
        budget: dict[str, object] | None = None,
    ) -> None:
        seed, method = rows[0][1], ",".join(m for m, _ in rows)
        record: dict[str, object] = {
            "table": "policy-metaworld",
            "profile": "tiny",
            "observation": "goal-visible",
            "finished": finished,
            "command": f"recouple bench paper --only-seed {seed} --methods {method} --out o",
            "play": {"segments": 10, "segment_length": 32, "composition": {"expert": 10}},
            "started": 0.0,
            "ended": 60.0,
            "wall_s": 60.0,
            "rows": [
                {"method": m, "seed": s, "success": 0.5, "mean_return": 1.0, "ood_accuracy": None}
                for m, s in rows
            ],
        }
        if budget is not None:
            record["policy_budget"] = budget
        (tmp_path / "parts").mkdir(exist_ok=True)
        (tmp_path / "parts" / name).write_text(json.dumps(record))

    with pytest.raises(FileNotFoundError):
        merge_policy_parts(tmp_path)
    part("a.json", [("bc", 0), ("iql-env", 0)])
    part("b.json", [("iql-rfp", 0)], finished=False)
    md = merge_policy_parts(tmp_path)["md"].read_text()
    assert (
        "Partial: missing iql-bt-multi seed 0, iql-recouple-ec seed 0, iql-recouple-ic seed 0" in md
    )
    assert "unfinished parts b.json" in md and "Wall time: 1.0 min" in md
    assert "2 parts side by side" in md  # both ran over the same minute
    later = json.loads((tmp_path / "parts" / "b.json").read_text())
    later.update(started=7200.0, ended=7260.0)  # another session's
    (tmp_path / "parts" / "b.json").write_text(json.dumps(later))
    md = merge_policy_parts(tmp_path)["md"].read_text()
    assert "Wall time: 121.0 min" in md and "2 parts made at different times" in md
    assert "2.0 min in all" in md
    assert "2 of `recouple bench paper --only-seed S --methods M --out o`" in md
    part("c.json", [("bc", 0)])
    with pytest.raises(ValueError, match="two parts"):
        merge_policy_parts(tmp_path)
    (tmp_path / "parts" / "c.json").unlink()
    # A part that names the profile's own budget merges with parts from before budgets were
    # recorded; one of another budget does not.
    part("d.json", [("iql-bt-multi", 0)], budget={"steps": 4, "hidden": [16, 16]})
    assert "overridden" not in merge_policy_parts(tmp_path)["md"].read_text()
    part("e.json", [("iql-recouple-ec", 0)], budget={"steps": 8, "hidden": [16, 16]})
    with pytest.raises(ValueError, match="policy budgets"):
        merge_policy_parts(tmp_path)
    for name in ("a.json", "b.json", "d.json"):
        (tmp_path / "parts" / name).unlink()
    assert (
        "overridden to 8 IQL/BC updates at [16, 16]"
        in merge_policy_parts(tmp_path)["md"].read_text()
    )


def test_an_overridden_policy_budget_keeps_the_rest_of_the_profile() -> None:
    tiny = policy_table._budget("policy-maniskill", "tiny")
    assert policy_table._budget("policy-maniskill", "tiny", tiny.steps, tiny.hidden) is tiny
    wider = policy_table._budget("policy-maniskill", "tiny", None, (32, 32))
    assert (wider.steps, wider.hidden, wider.episodes) == (tiny.steps, (32, 32), tiny.episodes)
    assert "overridden to 4 IQL/BC updates at [32, 32]" in wider.description
    assert policy_table._budget_tag(wider, tiny) == "-4x32-32"
    assert policy_table._budget_tag(tiny, tiny) == ""


def test_correlations_by_hand() -> None:
    rows = [
        {"method": m, "seed": s, "success": y, "ood_accuracy": x}
        for m, s, x, y in (
            ("a", 0, 0.5, 0.1),
            ("a", 1, 0.6, 0.2),
            ("b", 0, 0.7, 0.2),
            ("b", 1, 0.9, 0.6),
            ("c", 0, 0.8, 0.5),
            ("c", 1, 0.8, 0.3),
            ("bc", 0, None, 0.9),
        )
    ]
    corr = correlations(rows)
    x, y = np.array([0.5, 0.6, 0.7, 0.9, 0.8, 0.8]), np.array([0.1, 0.2, 0.2, 0.6, 0.5, 0.3])
    assert corr["pearson_runs"] == pytest.approx(np.corrcoef(x, y)[0, 1])
    assert corr["n_runs"] == 6 and corr["n_means"] == 3
    # method means (0.55, 0.15), (0.8, 0.4), (0.8, 0.4): two tie, Spearman of ranks
    assert corr["pearson_means"] == pytest.approx(1.0)
    assert corr["spearman_means"] == pytest.approx(1.0)
    few = correlations(rows[:2])
    assert np.isnan(few["pearson_runs"]) and few["n_runs"] == 2
    line = policy_table._correlation_line(corr, "")
    assert f"Pearson {corr['pearson_runs']:.3f}" in line and "over 6 runs" in line
    flat = correlations([{**r, "success": 0.0} for r in rows])  # every policy failed
    line = policy_table._correlation_line(flat, "")
    assert "nan" not in line and line.count("undefined") == 2


def test_the_maniskill_policy_table_relabels_both_swapped_tasks_with_one_model_a_seed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    encoder = load_language_encoder("hashing:16")
    fits: list[object] = []
    trained: list[tuple[str, object]] = []
    fit, train_policy = policy_table.fit, policy_table.train_policy

    def spy_fit(*args: object, **kw: object) -> object:
        fits.append(args[2])
        return fit(*args, **kw)  # type: ignore[arg-type]

    budgets: list[object] = []

    def spy_train(data: object, *args: object, **kw: object) -> object:
        trained.append((str(kw["task"]), data))
        budgets.append(args[2])
        assert kw["suite"] == "maniskill"
        return train_policy(data, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(policy_table, "fit", spy_fit)
    monkeypatch.setattr(policy_table, "train_policy", spy_train)
    common = {"profile": "tiny", "cache_dir": tmp_path / "cache", "encoder": encoder}
    common |= {"progress": False, "workers": 1}
    paths = run_policy_table("policy-maniskill", seeds=[0], out_dir=tmp_path / "out", **common)
    # one reward model per method and seed serves both tasks; 6 policies per task
    assert len(fits) == 4
    assert [t for t, _ in trained] == ["pick"] * 2 + ["pull"] * 2 + ["pick", "pull"] * 4
    play = {t: d for t, d in trained[:4:2]}
    for task, data in trained[4:]:
        # the model scores the state as it is: the same transitions, its own rewards
        assert np.array_equal(data.obs, play[task].obs)  # type: ignore[attr-defined]
        assert not np.array_equal(data.rewards, play[task].rewards)  # type: ignore[attr-defined]
        assert data.rewards.min() >= 0.0 and data.rewards.max() == 1.0  # type: ignore[attr-defined]
    assert play["pick"].meta["composition"] == {  # type: ignore[attr-defined]
        "intended": 2,
        "other-cube": 2,
        "noisy": 2,
        "random": 2,
    }
    rows = _rows(paths["csv"])
    assert [(r["task"], r["method"]) for r in rows] == [
        *((t, m) for t in ("pick", "pull") for m in METHODS[:2]),
        *((t, m) for m in METHODS[2:] for t in ("pick", "pull")),
    ]
    for r in rows:
        assert (r["ood_accuracy"] == "") == (r["method"] in ("bc", "iql-env"))
    # each task's accuracy is measured on its own validation pairs
    by_task = {t: [r["ood_accuracy"] for r in rows if r["task"] == t] for t in ("pick", "pull")}
    assert by_task["pick"] != by_task["pull"]
    md = paths["md"].read_text()
    assert "# Paper table: policy-maniskill" in md and "| pull | iql-recouple-ec |" in md
    assert "model, pick)" in md and "model, pull)" in md and "every task" in md
    assert "colour-swapped" in md and "intended 2 (" in md
    policies = tmp_path / "cache" / "policies" / "policy-maniskill-tiny"
    assert sorted(p.name for p in policies.iterdir() if not p.name.startswith(".")) == sorted(
        f"{t}-{m}-seed0" for t in ("pick", "pull") for m in METHODS
    )

    # A part of baselines alone needs the play data, not the reward models' suite.
    def no_suite(*args: object, **kw: object) -> object:
        raise AssertionError("the reward suite was built")

    monkeypatch.setattr(policy_table, "_maniskill_pairs", no_suite)
    part = run_policy_table(
        "policy-maniskill",
        seeds=[1],
        out_dir=tmp_path / "parts",
        methods=["bc"],
        part=True,
        **common,
    )
    record = json.loads(part["part"].read_text())
    assert [(r["task"], r["method"]) for r in record["rows"]] == [("pick", "bc"), ("pull", "bc")]
    assert record["policy_budget"] == {"steps": 4, "hidden": [16, 16]}  # the profile's own

    # Another policy budget: the policies train at it, into their own directory.
    budgets.clear()
    part = run_policy_table(
        "policy-maniskill",
        seeds=[2],
        out_dir=tmp_path / "parts-wider",
        methods=["bc"],
        part=True,
        tasks=["pull"],
        policy_steps=3,
        policy_hidden=(8,),
        **common,
    )
    record = json.loads(part["part"].read_text())
    assert record["policy_budget"] == {"steps": 3, "hidden": [8]}
    assert [(b.steps, b.hidden) for b in budgets] == [(3, (8,))]  # type: ignore[attr-defined]
    # (one task: the policy's name does not repeat it)
    assert (tmp_path / "cache" / "policies" / "policy-maniskill-tiny-3x8" / "bc-seed2").is_dir()


def test_unknown_policy_table(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown policy table"):
        policy_table.run_policy_table(
            "policy-robosuite",
            profile="tiny",
            seeds=[0],
            out_dir=tmp_path,
            cache_dir=tmp_path,
            encoder=load_language_encoder("hashing:16"),
        )
