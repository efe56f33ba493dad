"""The paper-table runner trains every method per seed and says how each model did."""

from __future__ import annotations

import io
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from tqdm import tqdm

from experiments.paper import tables as paper
from experiments.paper.tables import (
    BUDGETS,
    Experiment,
    TableContext,
    _image_training,
    _training_note,
    run_experiment,
)
from recouple_core.encoders import trajectory
from recouple_core.encoders.language import load_language_encoder
from recouple_core.synthetic.confound import make_confound_suite


def test_run_experiment_rows_and_one_progress_line_per_model() -> None:
    suite = make_confound_suite(0, n_train=40, n_val=10, tasks=(0,))
    exp = Experiment("2-task", suite.train, {"ood": suite.val_ood}, ("bt-multi", "recouple-ec"), 3)
    stream = io.StringIO()
    with tqdm(total=4, file=stream) as bar:
        rows = run_experiment(exp, [0, 1], load_language_encoder("hashing:16"), "cpu", bar)
    assert {(r["method"], r["seed"]) for r in rows} == {(m, s) for m in exp.methods for s in (0, 1)}
    assert all(r["setting"] == "2-task" and r["split"] == "ood" for r in rows)
    lines = [line for line in stream.getvalue().splitlines() if line.startswith("2-task ")]
    assert len(lines) == 4, stream.getvalue()
    row = next(r for r in rows if (r["method"], r["seed"]) == ("recouple-ec", 1))
    assert f"2-task recouple-ec seed 1: ood {row['task']} {row['accuracy']:.3f}" in lines


def test_image_tables_fall_back_to_fp32_where_bf16_is_emulated(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ctx = TableContext(tmp_path, "quick", BUDGETS["quick"], progress=False, device="cpu")
    monkeypatch.setattr(trajectory, "bf16_is_native", lambda device: False)
    training = _image_training(ctx)
    assert training["precision"] == "fp32" and training["batch_size"] == 32
    assert "precision fp32 (bf16 is not native on this cpu)" in _training_note(ctx, 9, training)
    monkeypatch.setattr(trajectory, "bf16_is_native", lambda device: True)
    training = _image_training(ctx)
    assert training["precision"] == "bf16"
    assert "precision bf16," in _training_note(ctx, 9, training)


def test_bf16_is_native_follows_the_cpu_kernels() -> None:
    native = torch.ops.mkldnn._is_mkldnn_bf16_supported()
    assert trajectory.bf16_is_native("cpu") is bool(native)
    assert trajectory.bf16_is_native("meta") is False


def test_run_table_keeps_a_partial_report_for_the_seeds_it_finished(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    suite = make_confound_suite(0, n_train=40, n_val=10, tasks=(0, 1))

    def table(ctx: TableContext):
        for setting in ("2-task", "4-task"):
            yield Experiment(setting, suite.train, {"ood": suite.val_ood}, ("bt-multi",), 2)

    monkeypatch.setitem(paper.TABLES, "toy", table)
    calls: list[int] = []
    train = paper.run_experiment

    def stop_in_seed_2(exp, seeds, *args):  # type: ignore[no-untyped-def]
        calls.append(seeds[0])
        if seeds == [2]:
            raise KeyboardInterrupt
        return train(exp, seeds, *args)

    monkeypatch.setattr(paper, "run_experiment", stop_in_seed_2)
    run = dict(profile="quick", cache_dir=tmp_path, encoder=load_language_encoder("hashing:16"))
    with pytest.raises(KeyboardInterrupt):
        paper.run_table("toy", seeds=[1, 2], out_dir=tmp_path / "a", progress=False, **run)
    assert calls == [1, 1, 2]  # seeds outermost: both settings of seed 1 before seed 2
    csv = (tmp_path / "a" / "results.csv").read_text().splitlines()
    assert len(csv) == 1 + 2 * 2 and all(line.endswith(tuple("0123456789")) for line in csv[1:])
    assert {line.split(",")[0] for line in csv[1:]} == {"2-task", "4-task"}
    md = (tmp_path / "a" / "results.md").read_text()
    assert "Partial: seeds [1] of [1, 2] finished" in md

    monkeypatch.setattr(paper, "run_experiment", train)
    paper.run_table("toy", seeds=[1, 2], out_dir=tmp_path / "b", progress=False, **run)
    assert "Partial" not in (tmp_path / "b" / "results.md").read_text()
    full = (tmp_path / "b" / "results.csv").read_text().splitlines()
    assert len(full) == 1 + 2 * 2 * 2 and set(csv[1:]) <= set(full[1:])  # seed 1 unchanged


def test_a_data_profile_replaces_the_suites_profile_only_where_the_suite_has_it(
    tmp_path: Path,
) -> None:
    tiny = TableContext(tmp_path, "tiny", BUDGETS["tiny"], progress=False)
    assert tiny.suite_profile() == "quick"
    fewer = replace(tiny, profile="quick", data_profile="episodes-100")
    assert fewer.suite_profile() == "episodes-100" and fewer.budget == BUDGETS["tiny"]
    assert set(paper.data_profiles("maniskill")) == {"paper", "quick", "episodes-100", "fifth"}
    assert set(paper.data_profiles("metaworld")) == {"paper", "quick", "half-trajectories", "half"}
    assert set(paper.data_profiles("maniskill-image")) == {"paper", "quick"}
    # The old names that committed reports' commands use name the renamed profiles.
    assert paper.check_data_profile("sparse", "fifth") == "episodes-100"
    assert paper.check_data_profile("metaworld", "half") == "half-trajectories"
    assert paper.check_data_profile("metaworld", "paper") == "paper"
    for table, profile in (
        ("metaworld", "fifth"),
        ("maniskill", "half"),
        ("metaworld-visual", "quick"),
    ):
        with pytest.raises(ValueError, match=f"table '{table}' has no data profile '{profile}'"):
            paper.check_data_profile(table, profile)
    with pytest.raises(ValueError, match="data profile 'half'"):
        paper.run_table(
            "scaling",
            profile="tiny",
            seeds=[0],
            out_dir=tmp_path,
            cache_dir=tmp_path,
            encoder=load_language_encoder("hashing:8"),
            data_profile="half",
        )
