"""Milliseconds per IQL and BC update, ours against the layout they had before (issue 17).

The reference is the earlier layout of ``recouple_core.policy``, kept here: the two Q heads as
two separate networks, unfused Adam (torch's default on the CPU: a Python loop over the
parameters), and every update reading its losses back as Python floats. Ours stacks the heads
into one batched network (``TwinQ``), uses fused Adam, reads metrics only on the logged steps and
evaluates the updated V at s and s' in one pass. Both start from identical weights and see
identical batches and dropout masks; the script checks that their weights agree after a few
updates before timing.

Timing: rounds of ``--updates`` updates per learner, interleaved, so that machine load affects
all alike; the median over rounds of the wall time per update, and of the thread's CPU time
(less sensitive to other processes on a shared machine).

    python bench/policy_update.py [--updates 50] [--rounds 7] [--threads 1] \
        [--widths 256,512] [--out results/policy_update.md]
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from recouple_core.policy.bc import BC
from recouple_core.policy.config import BCConfig, IQLConfig
from recouple_core.policy.iql import IQL
from recouple_core.policy.losses import awr_weights, expectile_loss, q_target
from recouple_core.policy.networks import mlp
from recouple_core.policy.training import Batch

OBS_DIM, ACT_DIM = 39, 4  # Meta-World's state and action widths


class ReferenceIQL:
    """The earlier IQL layout: separate heads, unfused Adam, metrics read back every update.

    Built from ``ours`` (its weights copied), so both compute the same updates.
    """

    def __init__(self, ours: IQL) -> None:
        self.config = config = ours.config
        hidden = config.hidden
        self.heads = nn.ModuleList(mlp(OBS_DIM + ACT_DIM, 1, hidden) for _ in range(2))
        for k, head in enumerate(self.heads):
            linears = [m for m in head if isinstance(m, nn.Linear)]
            with torch.no_grad():
                for layer, w, b in zip(linears, ours.q.weights, ours.q.biases, strict=True):
                    layer.weight.copy_(w[k].T)
                    layer.bias.copy_(b[k, 0])
        self.target_heads = copy.deepcopy(self.heads).requires_grad_(False)
        self.value = copy.deepcopy(ours.value)
        self.actor = copy.deepcopy(ours.actor)
        self.q_opt = torch.optim.Adam(self.heads.parameters(), lr=config.lr)
        self.value_opt = torch.optim.Adam(self.value.parameters(), lr=config.lr)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.lr)
        self.actor_schedule = torch.optim.lr_scheduler.CosineAnnealingLR(
            self.actor_opt, T_max=config.steps
        )

    @staticmethod
    def _q(heads: nn.ModuleList, batch: Batch) -> torch.Tensor:
        x = torch.cat([batch.obs, batch.actions], dim=-1)
        return torch.stack([head(x).squeeze(-1) for head in heads])  # (2, B)

    def update(self, batch: Batch) -> dict[str, float]:
        """One update of V, the actor, Q and the target heads, as the earlier code did it."""
        c = self.config
        with torch.no_grad():
            target_q = self._q(self.target_heads, batch).min(0).values
        value = self.value(batch.obs)
        value_loss = expectile_loss(target_q - value, c.expectile)
        _step(self.value_opt, value_loss)
        metrics = {
            "value_loss": float(value_loss.detach()),
            "value_mean": float(value.detach().mean()),
        }
        with torch.no_grad():
            advantage = target_q - self.value(batch.obs)
            weight = awr_weights(advantage, c.beta, c.max_weight)
        actor_loss = (weight * (self.actor(batch.obs) - batch.actions).square().sum(-1)).mean()
        _step(self.actor_opt, actor_loss)
        self.actor_schedule.step()
        metrics.update(
            actor_loss=float(actor_loss.detach()),
            mean_weight=float(weight.mean()),
            advantage_std=float(advantage.std()),
        )
        with torch.no_grad():
            target = q_target(batch.rewards, self.value(batch.next_obs), c.discount)
        q_loss = (self._q(self.heads, batch) - target).square().sum(0).mean()
        _step(self.q_opt, q_loss)
        metrics["q_loss"] = float(q_loss.detach())
        with torch.no_grad():
            for t, o in zip(self.target_heads.parameters(), self.heads.parameters(), strict=True):
                t.lerp_(o, c.polyak)
        return metrics


class ReferenceBC:
    """The earlier BC: unfused Adam, the loss read back every update."""

    def __init__(self, ours: BC, lr: float) -> None:
        self.actor = copy.deepcopy(ours.actor)
        self.optimizer = torch.optim.Adam(self.actor.parameters(), lr=lr)

    def update(self, batch: Batch) -> dict[str, float]:
        """One Adam step on mean ‖π(s) − a‖²."""
        loss = (self.actor(batch.obs) - batch.actions).square().sum(-1).mean()
        _step(self.optimizer, loss)
        return {"bc_loss": float(loss.detach())}


def _step(optimizer: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()


def batches(n: int, size: int, seed: int) -> list[Batch]:
    """``n`` random Meta-World-shaped minibatches of ``size`` transitions."""
    rng = np.random.default_rng(seed)

    def t(*shape: int, low: float = -1.0) -> torch.Tensor:
        return torch.as_tensor(rng.uniform(low, 1.0, shape), dtype=torch.float32)

    return [
        Batch(t(size, OBS_DIM), t(size, ACT_DIM), t(size, low=0.0), t(size, OBS_DIM))
        for _ in range(n)
    ]


def check_same_updates(
    ours: Callable[[Batch], Any],
    ref: Callable[[Batch], Any],
    ours_actor: nn.Module,
    ref_actor: nn.Module,
    data: list[Batch],
) -> None:
    """Same weights, batches and dropout masks: the actors must agree after the updates."""
    for i, batch in enumerate(data):
        torch.manual_seed(i)
        ours(batch)
        torch.manual_seed(i)
        ref(batch)
    for a, b in zip(ours_actor.parameters(), ref_actor.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def time_interleaved(
    steps: dict[str, Callable[[Batch], Any]], data: list[Batch], updates: int, rounds: int
) -> dict[str, tuple[float, float]]:
    """Median over rounds of (wall ms, thread CPU ms) per update, each learner in turn."""
    wall: dict[str, list[float]] = {name: [] for name in steps}
    cpu: dict[str, list[float]] = {name: [] for name in steps}
    for r in range(rounds + 1):  # round 0 warms up
        for name, step in steps.items():
            start, start_cpu = time.perf_counter(), time.thread_time()
            for u in range(updates):
                step(data[u % len(data)])
            if r:
                wall[name].append((time.perf_counter() - start) / updates * 1e3)
                cpu[name].append((time.thread_time() - start_cpu) / updates * 1e3)
    return {n: (statistics.median(wall[n]), statistics.median(cpu[n])) for n in steps}


def run(algo: str, width: int, args: argparse.Namespace) -> dict[str, Any]:
    """Check and time one algorithm at hidden [width, width]."""
    hidden = (width, width)
    torch.manual_seed(args.seed)
    ours: IQL | BC
    ref: ReferenceIQL | ReferenceBC
    if algo == "iql":
        iql_config = IQLConfig(steps=10_000, hidden=hidden)
        ours, size = IQL(OBS_DIM, ACT_DIM, iql_config), iql_config.batch_size
        ref = ReferenceIQL(ours)
    else:
        bc_config = BCConfig(steps=10_000, hidden=hidden)
        ours, size = BC(OBS_DIM, ACT_DIM, bc_config), bc_config.batch_size
        ref = ReferenceBC(ours, bc_config.lr)
    data = batches(8, size, args.seed)
    check_same_updates(ours.update, ref.update, ours.actor, ref.actor, data[:4])
    times = time_interleaved(
        {"reference": ref.update, "ours": ours.update}, data, args.updates, args.rounds
    )
    return {"algo": algo, "hidden": width, "batch": size, **times}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--updates", type=int, default=50, help="updates per timed round")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--widths", default="256,512", help="hidden widths to time (each network [w, w])"
    )
    parser.add_argument("--out", type=Path, help="also write the table to this Markdown file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    widths = [int(w) for w in args.widths.split(",")]
    rows = [run(algo, width, args) for algo in ("iql", "bc") for width in widths]
    lines = [
        f"One update on the CPU, Meta-World shapes (O = {OBS_DIM}, A = {ACT_DIM}), "
        f"{args.threads} thread(s), torch {torch.__version__}; median over {args.rounds} "
        f"interleaved rounds of {args.updates} updates; the same weights after 4 updates "
        "checked first.",
        "",
        "| algorithm | hidden | batch | reference ms (wall / CPU) | ours ms (wall / CPU) | "
        "speed-up (wall / CPU) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        (ref_wall, ref_cpu), (our_wall, our_cpu) = r["reference"], r["ours"]
        lines.append(
            f"| {r['algo'].upper()} | [{r['hidden']}, {r['hidden']}] | {r['batch']} | "
            f"{ref_wall:.1f} / {ref_cpu:.1f} | {our_wall:.1f} / {our_cpu:.1f} | "
            f"{ref_wall / our_wall:.2f}× / {ref_cpu / our_cpu:.2f}× |"
        )
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
