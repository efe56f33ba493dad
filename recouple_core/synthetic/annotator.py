"""Simulated annotators: B-Pref teachers that also give a rationale.

A :class:`SimulatedAnnotator` compares two segments from their ground truth (per-step reward and,
on Meta-World, per-step reward features) and returns a :class:`Judgement`: a choice among "a",
"b", "equal" and "skip" and a free-text rationale. It holds no dataset code, so the same object
labels pairs for the benchmark builders and, later, through the service's HTTP API.

The preference knobs follow B-Pref (Lee et al. 2021, docs/benchmarks.md §3), applied in B-Pref's
order:

1. skip: both undiscounted returns below ``skip_threshold``;
2. the label from the myopically discounted returns R^γ = Σ_t γ^(T-1-t) r_t (the last step has
   weight 1): argmax when ``beta`` is None, otherwise Bradley-Terry,
   P(a ≻ b) = σ(β (R^γ_a − R^γ_b));
3. a mistake flips the label with probability ``mistake_rate``;
4. equal: undiscounted returns closer than ``equal_threshold``; with ``beta=None`` an exact tie
   of R^γ is "equal" too (argmax has no answer for it).

A rationale is given for "a" and "b" only, with probability ``rationale_fraction``; it explains
the chosen segment against the other. The two rationale rules of the paper are
:class:`FeatureRationale` (Meta-World) and :class:`FixedRationale` (ManiSkill).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

Choice = Literal["a", "b", "equal", "skip"]
_LABELS: Mapping[str, float | None] = {"a": 1.0, "b": 0.0, "equal": 0.5, "skip": None}


@dataclass(frozen=True)
class SegmentTruth:
    """The ground truth of one segment that a simulated annotator may look at.

    Args:
        rewards: (T,) ground-truth per-step reward.
        features: Feature code -> (T,) per-step feature values (Meta-World); empty otherwise.

    Raises:
        ValueError: If ``rewards`` is not one-dimensional or a feature's shape differs from it.
    """

    rewards: np.ndarray
    features: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        rewards = np.asarray(self.rewards, dtype=np.float64)
        if rewards.ndim != 1:
            raise ValueError(f"rewards must have shape (T,), got {rewards.shape}")
        features = {k: np.asarray(v, dtype=np.float64) for k, v in self.features.items()}
        for code, values in features.items():
            if values.shape != rewards.shape:
                raise ValueError(
                    f"feature {code!r} has shape {values.shape}, rewards {rewards.shape}"
                )
        object.__setattr__(self, "rewards", rewards)
        object.__setattr__(self, "features", features)

    def discounted_return(self, gamma: float = 1.0) -> float:
        """Σ_t γ^(T-1-t) r_t: the most recent step has weight 1 (B-Pref's myopia)."""
        weights = gamma ** np.arange(len(self.rewards) - 1, -1, -1, dtype=np.float64)
        return float(weights @ self.rewards)


@dataclass(frozen=True)
class Judgement:
    """An annotator's answer to one pair.

    Args:
        choice: "a" (A ≻ B), "b" (B ≻ A), "equal" or "skip".
        rationale: Why the chosen segment is better; "" when none.
    """

    choice: Choice
    rationale: str

    @property
    def label(self) -> float | None:
        """1.0 for "a", 0.0 for "b", 0.5 for "equal", None for "skip"."""
        return _LABELS[self.choice]


class RationaleGenerator(Protocol):
    """Writes the reason why ``preferred`` is better than ``other``."""

    def __call__(
        self, preferred: SegmentTruth, other: SegmentTruth, rng: np.random.Generator
    ) -> str:
        """Return the rationale text."""
        ...


class FeatureRationale:
    """The Meta-World rule: a reason drawn from the softmax of per-feature advantages.

    Δ_j = Σ_t F_j(preferred) − Σ_t F_j(other) for each feature code j of ``texts`` (in its
    order); the reason j is drawn with probability softmax(Δ / temperature)_j. Temperature 0
    takes the largest advantage, ties broken uniformly at random.

    Args:
        texts: Feature code -> rationale text; the codes must be present in the segments.
        temperature: Softmax temperature (>= 0).

    Raises:
        ValueError: If ``texts`` is empty or the temperature is negative.

    >>> gen = FeatureRationale({"G": "grips", "S": "succeeds"}, temperature=0)
    >>> a = SegmentTruth(np.ones(2), {"G": np.ones(2), "S": np.zeros(2)})
    >>> b = SegmentTruth(np.zeros(2), {"G": np.zeros(2), "S": np.zeros(2)})
    >>> gen(a, b, np.random.default_rng(0))
    'grips'
    """

    def __init__(self, texts: Mapping[str, str], temperature: float = 1.0) -> None:
        if not texts:
            raise ValueError("FeatureRationale needs at least one feature text")
        if temperature < 0:
            raise ValueError(f"temperature must be >= 0, got {temperature}")
        self.codes = tuple(texts)
        self.texts = dict(texts)
        self.temperature = float(temperature)

    def advantages(self, preferred: SegmentTruth, other: SegmentTruth) -> np.ndarray:
        """(J,) Δ_j in the order of the codes.

        Raises:
            ValueError: If a segment lacks one of the codes.
        """
        missing = [c for c in self.codes if c not in preferred.features or c not in other.features]
        if missing:
            raise ValueError(f"segments lack the feature(s) {missing}")
        return np.array(
            [float(preferred.features[c].sum() - other.features[c].sum()) for c in self.codes]
        )

    def probabilities(self, advantages: np.ndarray) -> np.ndarray:
        """(J,) probability of each reason given the advantages."""
        adv = np.asarray(advantages, dtype=np.float64)
        if self.temperature == 0:
            best = adv == adv.max()
            return best / best.sum()
        logits = adv / self.temperature
        weights = np.exp(logits - logits.max())
        return weights / weights.sum()

    def __call__(
        self, preferred: SegmentTruth, other: SegmentTruth, rng: np.random.Generator
    ) -> str:
        """Draw the reason's text."""
        probs = self.probabilities(self.advantages(preferred, other))
        return self.texts[self.codes[int(rng.choice(len(self.codes), p=probs))]]


class FixedRationale:
    """The ManiSkill rule: always the same reason, or one of its paraphrases drawn uniformly.

    Args:
        texts: One text, or a paraphrase set.

    Raises:
        ValueError: If ``texts`` is empty or contains an empty string.

    >>> FixedRationale(["the cube is larger"])(SegmentTruth(np.ones(1)), SegmentTruth(np.zeros(1)),
    ...                                        np.random.default_rng(0))
    'the cube is larger'
    """

    def __init__(self, texts: Sequence[str]) -> None:
        if isinstance(texts, str):
            texts = [texts]
        if not texts or not all(texts):
            raise ValueError("FixedRationale needs one or more non-empty texts")
        self.texts = tuple(texts)

    def __call__(
        self, preferred: SegmentTruth, other: SegmentTruth, rng: np.random.Generator
    ) -> str:
        """The text, or a uniformly drawn paraphrase."""
        if len(self.texts) == 1:
            return self.texts[0]
        return self.texts[int(rng.integers(len(self.texts)))]


class SimulatedAnnotator:
    """A B-Pref teacher with an optional rationale generator (module docstring for the rules).

    Args:
        beta: Rationality; None labels by argmax, > 0 draws from Bradley-Terry.
        mistake_rate: Probability of flipping the label (ε), in [0, 1].
        gamma: Myopia γ in (0, 1]; the return weights step t by γ^(T-1-t).
        skip_threshold: Skip the pair when both undiscounted returns are below it.
        equal_threshold: Answer "equal" when the undiscounted returns differ by less than it.
        rationale: Writes the reason for "a" / "b" answers; None gives no reasons.
        rationale_fraction: Probability that an "a" / "b" answer carries a reason, in [0, 1].

    Raises:
        ValueError: On a parameter out of its range.

    >>> teacher = SimulatedAnnotator(rationale=FixedRationale(["the cube is larger"]))
    >>> j = teacher.judge(SegmentTruth(np.ones(4)), SegmentTruth(np.zeros(4)),
    ...                   np.random.default_rng(0))
    >>> (j.choice, j.rationale, j.label)
    ('a', 'the cube is larger', 1.0)
    """

    def __init__(
        self,
        *,
        beta: float | None = None,
        mistake_rate: float = 0.0,
        gamma: float = 1.0,
        skip_threshold: float | None = None,
        equal_threshold: float | None = None,
        rationale: RationaleGenerator | None = None,
        rationale_fraction: float = 1.0,
    ) -> None:
        if beta is not None and not beta > 0:
            raise ValueError(f"beta must be None or > 0, got {beta}")
        if not 0.0 <= mistake_rate <= 1.0:
            raise ValueError(f"mistake_rate must be in [0, 1], got {mistake_rate}")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma}")
        if equal_threshold is not None and equal_threshold < 0:
            raise ValueError(f"equal_threshold must be >= 0, got {equal_threshold}")
        if not 0.0 <= rationale_fraction <= 1.0:
            raise ValueError(f"rationale_fraction must be in [0, 1], got {rationale_fraction}")
        self.beta = beta
        self.mistake_rate = float(mistake_rate)
        self.gamma = float(gamma)
        self.skip_threshold = skip_threshold
        self.equal_threshold = equal_threshold
        self.rationale = rationale
        self.rationale_fraction = float(rationale_fraction)

    def judge(self, a: SegmentTruth, b: SegmentTruth, rng: np.random.Generator) -> Judgement:
        """Compare segment A with segment B.

        Args:
            a: Ground truth of segment A.
            b: Ground truth of segment B (same length as A).
            rng: Source of every random draw (label, mistake, rationale).

        Returns:
            The choice and the rationale ("" for "equal", "skip" and reason-less answers).

        Raises:
            ValueError: If the segments differ in length.
        """
        if len(a.rewards) != len(b.rewards):
            raise ValueError(f"segments differ in length: {len(a.rewards)} vs {len(b.rewards)}")
        ret_a, ret_b = float(a.rewards.sum()), float(b.rewards.sum())
        if self.skip_threshold is not None and max(ret_a, ret_b) < self.skip_threshold:
            return Judgement("skip", "")
        choice = self._choose(a.discounted_return(self.gamma), b.discounted_return(self.gamma), rng)
        if choice != "equal" and self.mistake_rate > 0 and rng.random() < self.mistake_rate:
            choice = "b" if choice == "a" else "a"
        if self.equal_threshold is not None and abs(ret_a - ret_b) < self.equal_threshold:
            choice = "equal"
        if choice == "equal":
            return Judgement("equal", "")
        return Judgement(choice, self._reason(choice, a, b, rng))

    def _choose(self, ret_a: float, ret_b: float, rng: np.random.Generator) -> Choice:
        if self.beta is None:
            if ret_a == ret_b:
                return "equal"
            return "a" if ret_a > ret_b else "b"
        logit = float(np.clip(self.beta * (ret_a - ret_b), -500.0, 500.0))
        return "a" if rng.random() < 1.0 / (1.0 + np.exp(-logit)) else "b"

    def _reason(
        self, choice: Choice, a: SegmentTruth, b: SegmentTruth, rng: np.random.Generator
    ) -> str:
        if self.rationale is None:
            return ""
        if self.rationale_fraction < 1.0 and rng.random() >= self.rationale_fraction:
            return ""
        preferred, other = (a, b) if choice == "a" else (b, a)
        return self.rationale(preferred, other, rng)
