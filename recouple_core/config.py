"""Frozen, validated configuration of methods and training runs."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from recouple_core.reward.losses import LOSSES, LossWeights


@dataclass(frozen=True)
class MethodSpec:
    """How a named method trains.

    Attributes:
        loss: Key of :data:`recouple_core.reward.losses.LOSSES`.
        conditioned: Language-conditioned multi-task model (False: scalar single-task BT).
        per_task: One model per task (the single-task BT baseline).
    """

    loss: str
    conditioned: bool = True
    per_task: bool = False


METHODS: dict[str, MethodSpec] = {
    "bt": MethodSpec("bt", conditioned=False, per_task=True),
    "bt-multi": MethodSpec("bt"),
    "rfp": MethodSpec("rfp"),
    "recouple-ec": MethodSpec("recouple-ec"),
    "recouple-ic": MethodSpec("recouple-ic"),
    "recouple-ic-released": MethodSpec("recouple-ic-released"),
    "no-consistency": MethodSpec("no-consistency"),
    "no-consistency-no-ratio": MethodSpec("no-consistency-no-ratio"),
}
PRECISIONS = ("fp32", "bf16")
ALIASES = {"ec": "recouple-ec", "ic": "recouple-ic", "ic-released": "recouple-ic-released"}
assert all(spec.loss in LOSSES for spec in METHODS.values())


def resolve_method(name: str) -> str:
    """Canonical method name for ``name`` or an alias (``ec``, ``ic``)."""
    canonical = ALIASES.get(name, name)
    if canonical not in METHODS:
        known = ", ".join([*METHODS, *ALIASES])
        raise ValueError(f"unknown method {name!r}; known: {known}")
    return canonical


@dataclass(frozen=True)
class TrainConfig:
    """One training run (docs/method.md §5 defaults).

    Attributes:
        method: A key of :data:`METHODS` (or alias).
        max_updates: Budget in gradient updates (the paper: 100k ManiSkill, 50k Meta-World).
        batch_size: Pairs per update.
        lr: Adam learning rate (constant, no weight decay).
        seed: Seeds torch, numpy and python at the start of the run.
        eval_every: Updates between validation passes.
        patience: Stop after this many validation passes without improvement (None: never).
        select: Which weights the run returns: ``best`` (by validation accuracy) or ``final``.
        hidden: Hidden widths of the multi-task encoder's MLP.
        scalar_hidden: Hidden widths of the single-task BT reward MLP.
        discount: γ of φ = Σ_t γ^t e_t (1.0: undiscounted, as the authors' release).
        normalize_obs: z-score state observations with training-set statistics.
        device: Torch device.
        precision: ``fp32`` (default, exact) or ``bf16``: the encoder's hidden layers (and
            convolutions) run under bfloat16 autocast while training; sums over time, the
            linear head, the decomposition and the losses stay float32, and so do the stored
            weights and inference. Opt-in: it changes the numbers slightly (see
            results/train_step.md for the speed and the measured difference).
        weights: ReCouPLe loss hyper-parameters.
    """

    method: str = "recouple-ic"
    max_updates: int = 2000
    batch_size: int = 256
    lr: float = 3e-4
    seed: int = 0
    eval_every: int = 100
    patience: int | None = None
    select: str = "best"
    hidden: tuple[int, ...] = (512, 512)
    scalar_hidden: tuple[int, ...] = (256, 256)
    discount: float = 1.0
    normalize_obs: bool = True
    device: str = "cpu"
    precision: str = "fp32"
    weights: LossWeights = field(default_factory=LossWeights)

    def __post_init__(self) -> None:
        object.__setattr__(self, "method", resolve_method(self.method))
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        object.__setattr__(self, "scalar_hidden", tuple(int(h) for h in self.scalar_hidden))
        if isinstance(self.weights, dict):
            object.__setattr__(self, "weights", LossWeights(**self.weights))
        for name in ("max_updates", "batch_size", "eval_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.lr <= 0:
            raise ValueError(f"lr must be positive, got {self.lr}")
        if self.patience is not None and self.patience < 1:
            raise ValueError(f"patience must be at least 1 or None, got {self.patience}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.select not in ("best", "final"):
            raise ValueError(f"select must be 'best' or 'final', got {self.select!r}")

    @property
    def spec(self) -> MethodSpec:
        """The method's :class:`MethodSpec`."""
        return METHODS[self.method]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (round-trips through :meth:`from_dict`)."""
        out = asdict(self)
        out["hidden"], out["scalar_hidden"] = list(self.hidden), list(self.scalar_hidden)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Build from :meth:`to_dict` output; unknown keys are an error."""
        data = dict(data)
        weights = data.pop("weights", {})
        try:
            return cls(**data, weights=LossWeights(**weights))
        except TypeError as exc:
            raise ValueError(f"TrainConfig: {exc}") from exc
