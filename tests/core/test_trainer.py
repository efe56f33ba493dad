"""The trainer: learning, seeding, sparse rationales, ties, selection (docs/method.md §5)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from recouple_core.config import TrainConfig
from recouple_core.encoders.language import load_language_encoder
from recouple_core.testing import make_random_pairs
from recouple_core.training.data import PairTensors
from recouple_core.training.evaluation import accuracy_by_task, correct_mask
from recouple_core.training.fit import evaluate, fit
from recouple_core.training.trainer import RewardTrainer

ENC = load_language_encoder("hashing:16")


def _train(method: str, data, *, updates: int = 60, seed: int = 0, **kw):  # type: ignore[no-untyped-def]
    cfg = TrainConfig(
        method=method,
        max_updates=updates,
        batch_size=16,
        seed=seed,
        eval_every=20,
        hidden=(32, 32),
        scalar_hidden=(32, 32),
        lr=3e-3,
        **kw,
    )
    pairs = PairTensors(data, ENC)
    return RewardTrainer(cfg, ENC.dim, progress=False).train(pairs, {"val": pairs})


@pytest.mark.parametrize(
    "method",
    ["bt-multi", "rfp", "recouple-ec", "recouple-ic", "recouple-ic-released", "no-consistency"],
)
def test_overfits_sixteen_pairs(method: str, rng: np.random.Generator) -> None:
    data = make_random_pairs(rng, 16)
    result = _train(method, data, updates=150)
    acc = accuracy_by_task(result.model, PairTensors(data, ENC))
    assert np.mean(list(acc.values())) >= 0.9


def test_same_seed_same_numbers_different_seed_different(rng: np.random.Generator) -> None:
    data = make_random_pairs(rng, 64)
    first, again, other = (_train("recouple-ec", data, seed=s) for s in (3, 3, 4))
    for key, value in first.model.state_dict().items():
        assert torch.equal(value, again.model.state_dict()[key]), key
    assert first.history == again.history
    assert not torch.equal(first.model.encoder.head.weight, other.model.encoder.head.weight)


def test_sparse_rationales_and_ties_train_without_nan(rng: np.random.Generator) -> None:
    data = make_random_pairs(rng, 64, rationale_fraction=0.25, tie_fraction=0.2)
    assert 0 < data.has_rationale.sum() < 64
    result = _train("recouple-ic", data)
    assert all(np.isfinite(h["loss"]) for h in result.history)
    assert all(torch.isfinite(p).all() for p in result.model.parameters())


def test_no_rationale_at_all_falls_back_to_bt(rng: np.random.Generator) -> None:
    data = make_random_pairs(rng, 32, rationale_fraction=0.0)
    ec = _train("recouple-ec", data, seed=1)
    bt = _train("bt-multi", data, seed=1)
    for key, value in ec.model.state_dict().items():
        torch.testing.assert_close(value, bt.model.state_dict()[key])


def test_selection_and_early_stopping_are_reported(rng: np.random.Generator) -> None:
    data = make_random_pairs(rng, 32)
    result = _train("bt-multi", data, updates=400, patience=2, select="best")
    assert result.stopped_early and result.final_update < 400
    assert result.selected == "best" and result.final_state is not None
    best = max(h["acc"] for h in result.history)
    assert result.metrics()["best"]["acc"] == best


def test_curve_rows_flatten_every_pass_split_and_task(rng: np.random.Generator) -> None:
    data = make_random_pairs(rng, 32, tasks=("a b", "c d"))
    result = _train("recouple-ec", data, updates=40)
    rows = result.curve_rows(["val"])
    assert [r["update"] for r in rows] == [20, 20, 40, 40]
    assert {r["task"] for r in rows} == {"t0", "t1"} and {r["split"] for r in rows} == {"val"}
    last = result.history[-1]["acc_val"]
    assert {r["task"]: r["accuracy"] for r in rows[2:]} == last


def test_per_task_bt_trains_one_scalar_model_per_task(rng: np.random.Generator) -> None:
    data = make_random_pairs(rng, 48, tasks=("a b", "c d", "e f"))
    cfg = TrainConfig(
        method="bt", max_updates=20, batch_size=16, eval_every=10, scalar_hidden=(16, 16)
    )
    result = fit(data, {"val": data}, cfg, ENC, progress=False)
    assert sorted(result.models) == ["t0", "t1", "t2"]
    assert all(not r.model.conditioned for r in result.models.values())
    accs = evaluate(result, {"val": data}, ENC)
    assert sorted(accs["val"]) == ["t0", "t1", "t2"]


def test_accuracy_excludes_ties_and_counts_equal_returns_wrong() -> None:
    ret_a = torch.tensor([1.0, 0.0, 2.0, 5.0])
    ret_b = torch.tensor([0.0, 1.0, 2.0, 0.0])
    label = torch.tensor([1.0, 0.0, 1.0, 0.5])
    correct, counted = correct_mask(ret_a, ret_b, label)
    assert counted.tolist() == [True, True, True, False]
    assert correct.tolist() == [True, True, False, False]


def test_bad_config_is_rejected() -> None:
    with pytest.raises(ValueError, match="unknown method"):
        TrainConfig(method="nope")
    with pytest.raises(ValueError, match="select"):
        TrainConfig(select="median")
    assert TrainConfig(method="ec").method == "recouple-ec"
    cfg = TrainConfig(method="ic", hidden=(8,))
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg


def test_bf16_precision_trains_like_fp32_and_is_seeded(rng: np.random.Generator) -> None:
    data = make_random_pairs(rng, 16)
    full = _train("recouple-ec", data, updates=150)
    half, again = (_train("recouple-ec", data, updates=150, precision="bf16") for _ in range(2))
    pairs = PairTensors(data, ENC)
    assert np.mean(list(accuracy_by_task(half.model, pairs).values())) >= 0.9
    for key, value in half.model.state_dict().items():
        assert torch.equal(value, again.model.state_dict()[key]), key
        assert value.dtype == full.model.state_dict()[key].dtype, key  # weights stay float32
    # bf16 really changed the arithmetic (not a silent no-op), but only slightly.
    w_full = full.model.encoder.head.weight.detach()
    w_half = half.model.encoder.head.weight.detach()
    assert not torch.equal(w_full, w_half)
    assert float((w_half - w_full).norm() / w_full.norm()) < 0.2


def test_bf16_runs_only_in_training_mode(rng: np.random.Generator) -> None:
    result = _train("recouple-ec", make_random_pairs(rng, 16), updates=5, precision="bf16")
    encoder = result.model.encoder
    obs, act = torch.randn(2, 4, encoder.obs_dim), torch.randn(2, 4, encoder.act_dim)
    encoder.train()
    trained = encoder.hidden(obs, act)
    encoder.eval()
    evaluated = encoder.hidden(obs, act)
    assert trained.dtype == evaluated.dtype == torch.float32
    encoder.set_precision("fp32")
    assert torch.equal(evaluated, encoder.hidden(obs, act))  # eval mode: exact float32
    assert not torch.equal(trained, evaluated)


def test_precision_is_validated() -> None:
    with pytest.raises(ValueError, match="precision"):
        TrainConfig(precision="fp8")
    cfg = TrainConfig(precision="bf16")
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
