"""Pairs per second of one training update, ours against a straightforward implementation.

The straightforward one is written the way the authors' release does it: every pair is a dict
fetched one at a time by a torch DataLoader (default collate), each segment goes through the full
MLP at every step, each step's embedding is projected onto ψ (docs/method.md §2 as written) and the
parts are summed afterwards, and segments A and B are encoded in two passes. Ours
keeps the data as tensors (a batch is an ``index_select``), looks the language embeddings up
from a table, sums the hidden layer over time before the last linear layer, and encodes A and B
in one pass. Both start from identical weights and see identical batches; the script checks that
they compute the same loss and the same gradients before timing.

Two more columns time the opt-in mixed precision (``TrainConfig(precision="bf16")``: bfloat16
autocast in the encoder's hidden layers) for ours, and the straightforward one with its whole
forward under bfloat16 autocast, so the gain of the layout and the gain of the number format can
be read apart. bf16 does not give the same numbers: the script measures how far its loss is
from the float32 one on the first batch (and fails above 2%).

    python bench/train_step.py [--updates 20] [--threads 1] [--out results/train_step.md]
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from recouple_core.config import TrainConfig
from recouple_core.dataset import PreferenceData
from recouple_core.encoders.language import HashingEncoder
from recouple_core.reward.losses import LOSSES
from recouple_core.training.data import PairTensors
from recouple_core.training.trainer import build_model, loss_step

SHAPES = {"Meta-World": (32, 39, 4), "ManiSkill": (4, 52, 7)}  # T, O, A
EMBED_DIM, BATCH = 384, 256


def make_data(steps: int, obs_dim: int, act_dim: int, n: int, seed: int) -> PreferenceData:
    rng = np.random.default_rng(seed)
    shape = (n, steps)
    return PreferenceData(
        obs_a=rng.normal(size=(*shape, obs_dim)).astype(np.float32),
        act_a=rng.uniform(-1, 1, (*shape, act_dim)).astype(np.float32),
        obs_b=rng.normal(size=(*shape, obs_dim)).astype(np.float32),
        act_b=rng.uniform(-1, 1, (*shape, act_dim)).astype(np.float32),
        label=rng.integers(0, 2, n).astype(np.float32),
        task_id=rng.integers(0, 3, n),
        task_texts=("push puck", "push puck past wall", "pick and place puck"),
        rationale=rng.choice(["pushes puck closer to goal", "lifts puck cleanly"], n),
    )


class DictPairs(Dataset):
    """The release's layout: one dict of arrays per pair, embeddings stored per item."""

    def __init__(self, data: PreferenceData, theta: np.ndarray, psi: np.ndarray) -> None:
        self.items = [
            {
                "obs_a": data.obs_a[i],
                "act_a": data.act_a[i],
                "obs_b": data.obs_b[i],
                "act_b": data.act_b[i],
                "label": data.label[i],
                "theta": theta[i],
                "psi": psi[i],
            }
            for i in range(data.n_pairs)
        ]

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict[str, Any]:
        return self.items[i]


def straightforward_values(
    mlp: nn.Module,
    mean: torch.Tensor,
    std: torch.Tensor,
    batch: dict[str, torch.Tensor],
    side: str,
) -> tuple[torch.Tensor, ...]:
    """docs/method.md §2 as written: full MLP per step, per-step projection onto ψ, then sums."""
    x = torch.cat([(batch[f"obs_{side}"] - mean) / std, batch[f"act_{side}"]], -1)
    emb = mlp(x)  # (B, T, D)
    theta, psi = batch["theta"][:, None], batch["psi"][:, None]  # (B, 1, D)
    emb_par = (emb * psi).sum(-1, keepdim=True) / (psi * psi).sum(-1, keepdim=True) * psi
    emb_perp = emb - emb_par
    aligned = (emb_par * theta).sum(-1).sum(1)  # Σ_t e∥_t·θ
    orthogonal = (emb_perp * theta).sum(-1).sum(1)  # Σ_t e⊥_t·θ
    return aligned + orthogonal, aligned, orthogonal


def straightforward_loss(
    method: str,
    mlp: nn.Module,
    mean: torch.Tensor,
    std: torch.Tensor,
    batch: dict[str, torch.Tensor],
) -> torch.Tensor:
    bce = nn.functional.binary_cross_entropy_with_logits
    ra, pa, oa = straightforward_values(mlp, mean, std, batch, "a")
    rb, pb, ob = straightforward_values(mlp, mean, std, batch, "b")
    y = batch["label"]
    ratio_a = pa.abs() / (pa.abs() + oa.abs() + 1e-8)
    ratio_b = pb.abs() / (pb.abs() + ob.abs() + 1e-8)
    ratio = torch.relu(ratio_a - 0.4).mean() + torch.relu(ratio_b - 0.4).mean()
    if method == "recouple-ec":
        return bce(pa - pb, y) + ((oa - ob) ** 2).mean() + 0.1 * ratio
    return bce(pa - pb, y) + bce((pa - pb) - (oa - ob), y) + bce(ra - rb, y) + 0.1 * ratio


def clone_as_sequential(model: nn.Module) -> nn.Sequential:
    enc = model.encoder
    return nn.Sequential(
        *[type(m)() if isinstance(m, nn.ReLU) else _copy_linear(m) for m in [*enc.trunk, enc.head]]
    )


def _copy_linear(m: nn.Module) -> nn.Linear:
    assert isinstance(m, nn.Linear)
    out = nn.Linear(m.in_features, m.out_features)
    out.load_state_dict(m.state_dict())
    return out


def forever(loader: DataLoader) -> Iterator[dict[str, torch.Tensor]]:
    while True:
        yield from loader


def run_shape(name: str, method: str, updates: int, seed: int) -> dict[str, Any]:
    steps, obs_dim, act_dim = SHAPES[name]
    data = make_data(steps, obs_dim, act_dim, n=BATCH * (updates + 4), seed=seed)
    encoder = HashingEncoder(EMBED_DIM)
    pairs = PairTensors(data, encoder)
    config = TrainConfig(method=method, seed=seed)
    torch.manual_seed(seed)
    ours = build_model(config, pairs, EMBED_DIM)
    ref = clone_as_sequential(ours)
    mean, std = ours.encoder.obs_mean.clone(), ours.encoder.obs_std.clone()
    theta = pairs.theta_table[pairs.task_idx].numpy()
    psi = pairs.psi_table[pairs.reason_idx].numpy()
    loader = DataLoader(DictPairs(data, theta, psi), batch_size=BATCH, shuffle=False)
    check_same_numbers(method, ours, ref, mean, std, pairs, next(iter(loader)))

    ours16, ref16 = copy.deepcopy(ours), copy.deepcopy(ref)
    ours16.encoder.set_precision("bf16")
    bf16_diff = bf16_loss_difference(method, ours, ours16, pairs)

    loss_fn = LOSSES[method]()

    def step_ours(model: nn.Module, opt: torch.optim.Optimizer, u: int) -> None:
        index = torch.arange(u * BATCH, (u + 1) * BATCH)
        out = loss_step(model, loss_fn, pairs.batch(index))
        opt.zero_grad()
        out.loss.backward()
        opt.step()

    def step_ref(model: nn.Module, opt: torch.optim.Optimizer, batch: dict, bf16: bool) -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = straightforward_loss(method, model, mean, std, batch)
        opt.zero_grad()
        loss.backward()
        opt.step()

    opts = [torch.optim.Adam(m.parameters(), lr=3e-4) for m in (ours, ref, ours16, ref16)]
    batches = forever(loader)
    times: list[list[float]] = [[], [], [], []]
    for u in range(updates):  # interleaved, so machine load affects all alike
        batch = next(batches)
        steps_now = (
            lambda u=u: step_ours(ours, opts[0], u),
            lambda b=batch: step_ref(ref, opts[1], b, False),
            lambda u=u: step_ours(ours16, opts[2], u),
            lambda b=batch: step_ref(ref16, opts[3], b, True),
        )
        for k, step in enumerate(steps_now):
            start = time.perf_counter()
            step()
            times[k].append(time.perf_counter() - start)
    pps = [BATCH / statistics.median(t[2:]) for t in times]
    return {
        "suite": name,
        "method": method,
        "T": steps,
        "ours": pps[0],
        "straightforward": pps[1],
        "ratio": pps[0] / pps[1],
        "ours_bf16": pps[2],
        "straightforward_bf16": pps[3],
        "ratio_bf16": pps[2] / pps[1],
        "ratio_both_bf16": pps[2] / pps[3],
        "bf16_diff": bf16_diff,
    }


def bf16_loss_difference(
    method: str, ours: nn.Module, ours16: nn.Module, pairs: PairTensors
) -> float:
    """How far bf16 is from float32 on the first batch (fails above 2%).

    The larger of the loss's relative difference and the segment returns' relative L2
    difference, ‖R_bf16 − R_fp32‖ / ‖R_fp32‖ (both models in training mode, as when training).
    """
    batch = pairs.batch(torch.arange(BATCH))
    with torch.no_grad():
        full = loss_step(ours, LOSSES[method](), batch)
        half = loss_step(ours16, LOSSES[method](), batch)
        r_full = ours.segment_values(batch.obs_a, batch.act_a, batch.theta).total
        r_half = ours16.segment_values(batch.obs_a, batch.act_a, batch.theta).total
    loss_diff = abs(float(half.loss) - float(full.loss)) / abs(float(full.loss))
    return_diff = float((r_half - r_full).norm() / r_full.norm())
    diff = max(loss_diff, return_diff)
    if diff > 0.02:
        raise AssertionError(f"bf16 is {diff:.1%} from float32 (loss or returns)")
    return diff


def check_same_numbers(
    method: str,
    ours: nn.Module,
    ref: nn.Module,
    mean: torch.Tensor,
    std: torch.Tensor,
    pairs: PairTensors,
    batch: dict[str, Any],
) -> None:
    """Same batch, same weights: the losses and the first layer's gradients must agree."""
    ours_loss = loss_step(ours, LOSSES[method](), pairs.batch(torch.arange(BATCH))).loss
    ref_loss = straightforward_loss(method, ref, mean, std, batch)
    ours_loss.backward()
    ref_loss.backward()
    torch.testing.assert_close(ours_loss, ref_loss, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(
        ours.encoder.trunk[0].weight.grad, ref[0].weight.grad, rtol=1e-3, atol=1e-5
    )
    ours.zero_grad()
    ref.zero_grad()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, help="also write the table to this Markdown file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = [
        run_shape(s, m, args.updates, args.seed)
        for s in SHAPES
        for m in ("recouple-ec", "recouple-ic")
    ]
    lines = [
        f"Training update, batch {BATCH}, D = {EMBED_DIM}, MLP [512, 512], "
        f"{args.threads} thread(s), median of {args.updates - 2} interleaved updates; "
        "same loss and gradients checked (float32).",
        "",
        "| suite | T | method | ours (pairs/s) | straightforward (pairs/s) | ratio |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['suite']} | {r['T']} | {r['method']} | {r['ours']:.0f} | "
        f"{r['straightforward']:.0f} | {r['ratio']:.2f}× |"
        for r in rows
    ]
    lines += [
        "",
        "Opt-in mixed precision (`--precision bf16`: bfloat16 autocast in the encoder's hidden "
        "layers while training). Not the same numbers: the last column is the larger of the loss's "
        "and the segment returns' relative difference from float32 on the first batch.",
        "",
        "| suite | T | method | ours bf16 (pairs/s) | vs straightforward float32 | "
        "straightforward bf16 (pairs/s) | ours bf16 vs it | difference from float32 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['suite']} | {r['T']} | {r['method']} | {r['ours_bf16']:.0f} | "
        f"{r['ratio_bf16']:.2f}× | {r['straightforward_bf16']:.0f} | "
        f"{r['ratio_both_bf16']:.2f}× | {r['bf16_diff']:.2%} |"
        for r in rows
    ]
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
