"""IQL and BC: the objectives against hand-computed values, and a chain MDP they must solve."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from recouple_core.offline.transitions import TransitionData
from recouple_core.policy.bc import train_bc
from recouple_core.policy.checkpoint import load_policy, save_policy
from recouple_core.policy.config import BCConfig, IQLConfig
from recouple_core.policy.iql import IQL, train_iql
from recouple_core.policy.losses import awr_weights, expectile_loss, q_target
from recouple_core.policy.networks import TwinQ, mlp
from recouple_core.policy.training import Batch, PeriodicEvaluation
from recouple_core.seeding import seed_everything

CHAIN = 4  # states 0..3; the goal is the last


def test_expectile_loss_by_hand() -> None:
    diff = torch.tensor([2.0, -1.0, 0.5])
    # τ = 0.7 on positive differences, 1 − τ = 0.3 on negative ones.
    expected = (0.7 * 4.0 + 0.3 * 1.0 + 0.7 * 0.25) / 3
    assert float(expectile_loss(diff, 0.7)) == pytest.approx(expected)
    assert float(expectile_loss(diff, 0.5)) == pytest.approx(0.5 * float(diff.square().mean()))


def test_awr_weights_by_hand_and_clipped() -> None:
    adv = torch.tensor([0.0, 1.0, -1.0, 2.0])
    weights = awr_weights(adv, beta=3.0, max_weight=100.0).tolist()
    # exp(6) ≈ 403 is clipped at 100.
    assert weights == pytest.approx([1.0, math.exp(3.0), math.exp(-3.0), 100.0])


def test_q_target_has_no_terminal_mask() -> None:
    target = q_target(torch.tensor([1.0, 0.0]), torch.tensor([2.0, -4.0]), 0.99)
    assert target.tolist() == pytest.approx([1.0 + 0.99 * 2.0, -0.99 * 4.0])


def _constant_head(net: torch.nn.Sequential, value: float) -> None:
    last = net[-1]
    assert isinstance(last, torch.nn.Linear)
    with torch.no_grad():
        last.weight.zero_()
        last.bias.fill_(value)


def _constant_q(q: TwinQ, value: float) -> None:
    with torch.no_grad():
        q.weights[-1].zero_()
        q.biases[-1].fill_(value)


def _learner(q: float, v: float, **overrides: float) -> IQL:
    learner = IQL(3, 2, IQLConfig(steps=10, hidden=(8,), **overrides))  # type: ignore[arg-type]
    _constant_q(learner.q, q)
    _constant_q(learner.q_target, q)
    _constant_head(learner.value.net, v)
    return learner


def _batch(rng: np.random.Generator, n: int = 5) -> Batch:
    def t(*shape: int) -> torch.Tensor:
        return torch.as_tensor(rng.normal(size=shape), dtype=torch.float32)

    return Batch(t(n, 3), t(n, 2).clamp(-1, 1), t(n), t(n, 3))


def test_twin_q_equals_separate_heads(rng: np.random.Generator) -> None:
    seed_everything(0)
    heads = [mlp(5, 1, (16, 8)) for _ in range(2)]
    q = TwinQ(3, 2, (16, 8))
    q.load_heads(heads)
    batch = _batch(rng, n=7)
    x = torch.cat([batch.obs, batch.actions], dim=-1)
    expected = torch.stack([head(x).squeeze(-1) for head in heads])
    torch.testing.assert_close(q(batch.obs, batch.actions), expected)
    # The gradient of each head's stacked weights is that head's own.
    q(batch.obs, batch.actions).sum().backward()
    expected.sum().backward()
    for k, head in enumerate(heads):
        torch.testing.assert_close(q.weights[0].grad[k], head[0].weight.grad.T)
        torch.testing.assert_close(q.biases[-1].grad[k, 0], head[-1].bias.grad)
    # Initialised as two separate heads would be, from the same draws.
    seed_everything(1)
    fresh = TwinQ(3, 2, (16, 8))
    seed_everything(1)
    q.load_heads([mlp(5, 1, (16, 8)) for _ in range(2)])
    for a, b in zip(fresh.parameters(), q.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_iql_q_update_bootstraps_every_transition(rng: np.random.Generator) -> None:
    learner, batch = _learner(q=0.0, v=2.0, discount=0.9), _batch(rng)
    # Q ≡ 0 and V ≡ 2 before the step: each head's error is r + 0.9·2, summed over the heads.
    expected = 2 * float((batch.rewards + 0.9 * 2.0).square().mean())
    next_value = learner.value(batch.next_obs).detach()
    assert float(learner._update_q(batch, next_value)) == pytest.approx(expected, rel=1e-5)


def test_iql_value_update_is_an_expectile_of_the_target_heads(rng: np.random.Generator) -> None:
    learner, batch = _learner(q=1.0, v=3.0), _batch(rng)
    with torch.no_grad():
        learner.q_target.biases[-1][1].fill_(-1.0)  # min(1, -1) = -1
    loss, value = learner._update_value(batch, learner.target_q(batch))
    assert float(loss) == pytest.approx(0.3 * 16.0, rel=1e-5)
    assert float(value.mean()) == pytest.approx(3.0, rel=1e-5)  # before the step


@pytest.mark.parametrize(("q", "weight"), [(10.0, 100.0), (0.5, math.exp(1.5))])
def test_iql_actor_weights_are_clipped(rng: np.random.Generator, q: float, weight: float) -> None:
    learner, batch = _learner(q=q, v=0.0, dropout=0.0), _batch(rng)
    with torch.no_grad():
        error = (learner.actor(batch.obs) - batch.actions).square().sum(-1)
        advantage = learner.target_q(batch) - learner.value(batch.obs)
    loss, weights = learner._update_actor(batch, advantage)
    assert float(weights.mean()) == pytest.approx(weight, rel=1e-5)
    assert float(loss) == pytest.approx(weight * float(error.mean()), rel=1e-5)


def test_iql_update_reports_metrics_only_when_asked(rng: np.random.Generator) -> None:
    learner, batch = _learner(q=1.0, v=3.0, dropout=0.0), _batch(rng)
    assert learner.update(batch) == {}
    metrics = learner.update(batch, metrics=True)
    assert set(metrics) == {
        "value_loss",
        "value_mean",
        "actor_loss",
        "mean_weight",
        "advantage_std",
        "q_loss",
    }


def test_iql_polyak_and_cosine_schedule(rng: np.random.Generator) -> None:
    seed_everything(0)
    learner = IQL(3, 2, IQLConfig(steps=4, hidden=(8,)))
    before = [p.detach().clone() for p in learner.q_target.parameters()]
    learner.update(_batch(rng))
    for old, target, online in zip(
        before, learner.q_target.parameters(), learner.q.parameters(), strict=True
    ):
        torch.testing.assert_close(target, 0.995 * old + 0.005 * online)
    for _ in range(3):
        learner.update(_batch(rng))
    assert learner.actor_opt.param_groups[0]["lr"] == pytest.approx(0.0, abs=1e-12)
    assert learner.q_opt.param_groups[0]["lr"] == 3e-4


def test_networks_are_orthogonal_relu_mlps_and_the_actor_drops_out() -> None:
    seed_everything(0)
    learner = IQL(6, 3, IQLConfig(steps=1, hidden=(32, 32)))
    stacked_q = [
        [(w[k].T, b[k, 0]) for w, b in zip(learner.q.weights, learner.q.biases, strict=True)]
        for k in range(2)
    ]
    for net in (learner.value.net, learner.actor.net):
        linears = [m for m in net if isinstance(m, torch.nn.Linear)]
        assert [m.out_features for m in linears[:-1]] == [32, 32]
        assert sum(isinstance(m, torch.nn.ReLU) for m in net) == 2
        stacked_q.append([(m.weight, m.bias) for m in linears])
    for layers in stacked_q:
        assert [w.shape[0] for w, _ in layers[:-1]] == [32, 32]
        for weight, bias in layers:
            w = weight.detach()
            small = w @ w.T if w.shape[0] <= w.shape[1] else w.T @ w
            torch.testing.assert_close(small, torch.eye(min(w.shape)), atol=1e-5, rtol=0)
            assert not bias.any()
    drops = [m.p for m in learner.actor.net if isinstance(m, torch.nn.Dropout)]
    assert drops == [0.1, 0.1]
    obs = torch.ones(4, 6)
    learner.actor.train()
    assert not torch.equal(learner.actor(obs), learner.actor(obs))
    learner.actor.eval()
    actions = learner.actor(obs)
    assert torch.equal(actions, learner.actor(obs)) and actions.abs().max() < 1


def test_configs_validate_and_round_trip() -> None:
    config = IQLConfig(steps=5, hidden=[16, 16])  # type: ignore[arg-type]
    assert config.hidden == (16, 16)
    assert IQLConfig.from_dict(config.to_dict()) == config
    assert BCConfig.from_dict(BCConfig().to_dict()).batch_size == 1024
    for bad in ({"expectile": 1.0}, {"polyak": 0.0}, {"steps": 0}, {"dropout": 1.0}):
        with pytest.raises(ValueError):
            IQLConfig(**bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown field"):
        BCConfig.from_dict({"expectile": 0.7})


def chain_data(rng: np.random.Generator, n: int = 2000, p_right: float = 0.4) -> TransitionData:
    """A chain of one-hot states; action > 0 moves right; reward 1 on arriving at the goal.

    The behaviour moves right (+0.8) with probability 0.4 and left (−0.8) otherwise, so the
    data's mean action is −0.16: cloning it goes the wrong way in every state.
    """
    state = rng.integers(CHAIN, size=n)
    right = rng.random(n) < p_right
    nxt = np.clip(state + np.where(right, 1, -1), 0, CHAIN - 1)
    eye = np.eye(CHAIN, dtype=np.float32)
    reward = (nxt == CHAIN - 1).astype(np.float32)
    return TransitionData(
        eye[state], np.where(right, 0.8, -0.8)[:, None], reward, eye[nxt], np.arange(n)
    )


def test_iql_finds_the_optimal_action_where_bc_does_not(rng: np.random.Generator) -> None:
    seed_everything(0)
    data = chain_data(rng)
    # Smaller, faster settings than the release's, so that the test takes seconds.
    fast = {"hidden": (32, 32), "batch_size": 128, "lr": 3e-3}
    iql, _ = train_iql(
        data, IQLConfig(steps=400, discount=0.7, polyak=0.1, **fast), rng, progress=False
    )
    bc, _ = train_bc(data, BCConfig(steps=300, **fast), rng, progress=False)
    states = torch.eye(CHAIN)
    with torch.no_grad():
        iql_actions, bc_actions = iql.actor(states)[:, 0], bc.actor(states)[:, 0]
    assert (iql_actions > 0.05).all(), iql_actions
    assert (bc_actions < 0).all(), bc_actions
    assert bc_actions.mean().item() == pytest.approx(-0.16, abs=0.05)


def test_policy_checkpoint_round_trip(tmp_path: Path, rng: np.random.Generator) -> None:
    seed_everything(0)
    data = chain_data(rng, n=64)
    learner, history = train_bc(data, BCConfig(steps=3, hidden=(8,)), rng, progress=False)
    path = save_policy(tmp_path / "p", learner.actor, algorithm="bc", extra={"history": history})
    policy = load_policy(path)
    obs = np.eye(CHAIN, dtype=np.float32)
    with torch.no_grad():
        expected = learner.actor(torch.as_tensor(obs)).numpy()
    np.testing.assert_array_equal(policy.act(obs), expected)
    assert policy.act(obs[0]).shape == (1,)
    assert policy.config["algorithm"] == "bc" and len(policy.config["history"]) == 3
    with pytest.raises(ValueError, match="expected"):
        policy.act(np.zeros((2, 5)))
    with pytest.raises(ValueError, match="not a policy checkpoint"):
        load_policy(tmp_path)


def test_periodic_evaluation_sees_the_eval_mode_actor_and_changes_no_update(
    rng: np.random.Generator,
) -> None:
    data = chain_data(rng, n=64)
    config = IQLConfig(steps=7, hidden=(8,), batch_size=16)
    seen: list[tuple[bool, float]] = []

    def evaluate(actor: torch.nn.Module) -> dict[str, float]:
        seen.append((actor.training, float(next(actor.parameters()).detach().sum())))
        # An in-process evaluation builds a network (loading a checkpoint initialises one
        # first): it draws from torch's global generator, which dropout also draws from.
        torch.nn.Linear(4, 4)
        return {"success_rate": len(seen) / 10}

    evaluation = PeriodicEvaluation(3, evaluate)
    seed_everything(0)
    with_eval, _ = train_iql(
        data, config, np.random.default_rng(1), progress=False, evaluation=evaluation
    )
    seed_everything(0)
    without, _ = train_iql(data, config, np.random.default_rng(1), progress=False)
    # Steps 3, 6 and the last (7); the actor is in eval mode (no dropout) while evaluated.
    assert [r["step"] for r in evaluation.records] == [3.0, 6.0, 7.0]
    assert [r["success_rate"] for r in evaluation.records] == [0.1, 0.2, 0.3]
    assert [training for training, _ in seen] == [False, False, False]
    assert len({total for _, total in seen}) == 3  # the actor changed between evaluations
    for a, b in zip(with_eval.actor.parameters(), without.actor.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)  # evaluation changed no update
    with pytest.raises(ValueError, match="every must be at least 1"):
        PeriodicEvaluation(0, evaluate)


def test_periodic_evaluation_in_bc_echoes_its_records(
    rng: np.random.Generator, capsys: pytest.CaptureFixture[str]
) -> None:
    evaluation = PeriodicEvaluation(2, lambda actor: {"x": 1.0}, echo=True)
    train_bc(
        chain_data(rng, n=32),
        BCConfig(steps=4, hidden=(8,)),
        rng,
        progress=False,
        evaluation=evaluation,
    )
    assert [r["step"] for r in evaluation.records] == [2.0, 4.0]
    assert capsys.readouterr().out.splitlines() == ["step 2: x 1", "step 4: x 1"]
