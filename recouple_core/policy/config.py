"""Frozen, validated hyper-parameters of the offline RL learners (docs/method.md §7 defaults)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

# How IQL's actor turns advantages into weights (recouple_core.policy.losses.actor_weights):
# the release's clipped exp(β·adv), or binary filtering 1[adv > 0] against V ("filtered") or
# against the actor's own action ("crr"): documented deviations.
ACTOR_EXTRACTIONS = ("awr", "filtered", "crr")


def _check_common(config: IQLConfig | BCConfig) -> None:
    for name in ("steps", "batch_size"):
        if getattr(config, name) < 1:
            raise ValueError(f"{name} must be at least 1, got {getattr(config, name)}")
    if config.lr <= 0:
        raise ValueError(f"lr must be positive, got {config.lr}")
    if not config.hidden or min(config.hidden) < 1:
        raise ValueError(f"hidden must be non-empty positive widths, got {config.hidden}")
    if not 0.0 <= config.dropout < 1.0:
        raise ValueError(f"dropout must be in [0, 1), got {config.dropout}")


def _from_dict(cls: type[Any], data: dict[str, Any]) -> Any:
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown field(s) {', '.join(unknown)}")
    return cls(**{**data, "hidden": tuple(data.get("hidden", cls.hidden))})


@dataclass(frozen=True)
class IQLConfig:
    """Implicit Q-learning as the authors' release runs it.

    Attributes:
        steps: Gradient updates (the paper: 150k ManiSkill, 250k Meta-World).
        batch_size: Transitions per update.
        hidden: Hidden widths of every network (ReLU, orthogonal init).
        lr: Adam learning rate of the Q, V and actor networks.
        discount: γ of the Q target r + γ·V(s'); no terminal mask is applied.
        expectile: τ of the expectile regression of V toward min(Q1, Q2) of the target heads.
        beta: Inverse temperature of the advantage weights exp(β·adv).
        max_weight: The advantage weights are clipped at this value.
        polyak: Rate of the Polyak averaging of the target Q heads.
        dropout: Dropout after each hidden layer of the actor.
        cosine_actor_lr: Anneal the actor's learning rate to 0 over ``steps`` (cosine).
        actor_extraction: How the actor weighs the data's actions: ``awr`` (the release:
            min(exp(β·adv), ``max_weight``)) or ``filtered`` (1[adv > 0], normalised by the
            batch's share kept: behaviour cloning of the actions the critic rates above V;
            ``beta`` and ``max_weight`` unused; not the release's) or ``crr`` (the same with
            1[Q̄(s, a) > Q̄(s, π(s))]: the actions rated above the actor's own; CRR's binary
            weight, Wang et al. 2020; not the release's).
        device: Torch device.
    """

    steps: int = 150_000
    batch_size: int = 256
    hidden: tuple[int, ...] = (512, 512)
    lr: float = 3e-4
    discount: float = 0.99
    expectile: float = 0.7
    beta: float = 3.0
    max_weight: float = 100.0
    polyak: float = 0.005
    dropout: float = 0.1
    cosine_actor_lr: bool = True
    actor_extraction: str = "awr"
    device: str = "cpu"

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        _check_common(self)
        if self.actor_extraction not in ACTOR_EXTRACTIONS:
            raise ValueError(
                f"actor_extraction must be one of {', '.join(ACTOR_EXTRACTIONS)}, "
                f"got {self.actor_extraction!r}"
            )
        if not 0.0 <= self.discount < 1.0:
            raise ValueError(f"discount must be in [0, 1), got {self.discount}")
        if not 0.0 < self.expectile < 1.0:
            raise ValueError(f"expectile must be in (0, 1), got {self.expectile}")
        if self.beta < 0 or self.max_weight <= 0:
            raise ValueError(
                f"beta must be ≥ 0 and max_weight > 0, got {self.beta}, {self.max_weight}"
            )
        if not 0.0 < self.polyak <= 1.0:
            raise ValueError(f"polyak must be in (0, 1], got {self.polyak}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (round-trips through :meth:`from_dict`)."""
        return {**asdict(self), "hidden": list(self.hidden)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> IQLConfig:
        """Build from :meth:`to_dict` output.

        Raises:
            ValueError: On an unknown key or an invalid value.
        """
        config: IQLConfig = _from_dict(cls, data)
        return config


@dataclass(frozen=True)
class BCConfig:
    """Behaviour cloning: mean-squared error of a deterministic tanh actor to the data's actions.

    Attributes:
        steps: Gradient updates.
        batch_size: Transitions per update (the release: 1024).
        hidden: Hidden widths of the actor.
        lr: Adam learning rate (constant).
        dropout: Dropout after each hidden layer (0: none).
        device: Torch device.
    """

    steps: int = 150_000
    batch_size: int = 1024
    hidden: tuple[int, ...] = (512, 512)
    lr: float = 3e-4
    dropout: float = 0.0
    device: str = "cpu"

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        _check_common(self)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (round-trips through :meth:`from_dict`)."""
        return {**asdict(self), "hidden": list(self.hidden)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BCConfig:
        """Build from :meth:`to_dict` output.

        Raises:
            ValueError: On an unknown key or an invalid value.
        """
        config: BCConfig = _from_dict(cls, data)
        return config
