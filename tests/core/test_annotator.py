"""The simulated annotators: B-Pref knobs and the two rationale rules."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import torch

from recouple_core.synthetic.annotator import (
    FeatureRationale,
    FixedRationale,
    Judgement,
    SegmentTruth,
    SimulatedAnnotator,
)


def chisquare_pvalue(observed: list[int], expected: np.ndarray | None = None) -> float:
    """Pearson's chi-square test p-value (scipy is not a core dependency; torch has gammaincc)."""
    obs = np.asarray(observed, dtype=float)
    exp = np.full(len(obs), obs.mean()) if expected is None else np.asarray(expected, dtype=float)
    stat = float(((obs - exp) ** 2 / exp).sum())
    dof = len(obs) - 1
    return float(torch.special.gammaincc(torch.tensor(dof / 2.0), torch.tensor(stat / 2.0)))


def binom_pvalue(k: int, n: int, p: float) -> float:
    """Two-sided test of a binomial count, as a chi-square test with one degree of freedom."""
    return chisquare_pvalue([k, n - k], np.array([n * p, n * (1 - p)]))


CODES = {"G": "grips", "T": "touches", "I": "in place", "S": "succeeds"}


def seg(rewards: list[float], **features: list[float]) -> SegmentTruth:
    return SegmentTruth(
        np.asarray(rewards, dtype=float), {k: np.asarray(v) for k, v in features.items()}
    )


def choices(
    teacher: SimulatedAnnotator, a: SegmentTruth, b: SegmentTruth, n: int, seed: int = 0
) -> Counter[str]:
    rng = np.random.default_rng(seed)
    return Counter(teacher.judge(a, b, rng).choice for _ in range(n))


def test_labels_of_choices() -> None:
    assert [Judgement(c, "").label for c in ("a", "b", "equal", "skip")] == [1.0, 0.0, 0.5, None]


def test_argmax_prefers_larger_return_without_randomness() -> None:
    teacher = SimulatedAnnotator()
    hi, lo = seg([1.0, 0.2]), seg([0.5, 0.6])
    assert choices(teacher, hi, lo, 50) == {"a": 50}
    assert choices(teacher, lo, hi, 50) == {"b": 50}
    assert (
        teacher.judge(seg([1.0, 0.0]), seg([0.0, 1.0]), np.random.default_rng(0)).choice == "equal"
    )


def test_mistake_rate_one_flips_and_half_is_half() -> None:
    hi, lo = seg([2.0]), seg([1.0])
    assert choices(SimulatedAnnotator(mistake_rate=1.0), hi, lo, 50) == {"b": 50}
    counts = choices(SimulatedAnnotator(mistake_rate=0.3), hi, lo, 4000)
    assert binom_pvalue(counts["b"], 4000, 0.3) > 1e-3


def test_bradley_terry_matches_sigmoid() -> None:
    beta, a, b = 0.7, seg([1.0, 1.0]), seg([0.5, 0.5])
    p_a = 1.0 / (1.0 + np.exp(-beta * 1.0))
    counts = choices(SimulatedAnnotator(beta=beta), a, b, 5000)
    assert binom_pvalue(counts["a"], 5000, p_a) > 1e-3
    assert choices(SimulatedAnnotator(beta=1e3), a, b, 200) == {"a": 200}


def test_gamma_weights_recent_steps() -> None:
    early, late = seg([3.0, 0.0, 0.0]), seg([0.0, 0.0, 2.0])
    assert SimulatedAnnotator().judge(early, late, np.random.default_rng(0)).choice == "a"
    myopic = SimulatedAnnotator(gamma=0.5)  # early: 3·0.25 = 0.75 < late: 2
    assert myopic.judge(early, late, np.random.default_rng(0)).choice == "b"
    assert late.discounted_return(0.5) == 2.0 and early.discounted_return(0.5) == 0.75


def test_skip_and_equal_thresholds() -> None:
    rng = np.random.default_rng(0)
    teacher = SimulatedAnnotator(
        skip_threshold=1.0, equal_threshold=0.5, rationale=FixedRationale(["x"])
    )
    assert teacher.judge(seg([0.9]), seg([0.2]), rng) == Judgement("skip", "")
    assert teacher.judge(seg([1.2]), seg([0.8]), rng) == Judgement("equal", "")
    assert teacher.judge(seg([1.2]), seg([0.6]), rng) == Judgement("a", "x")
    # equal overrides a mistake, as in B-Pref
    flipper = SimulatedAnnotator(mistake_rate=1.0, equal_threshold=0.5)
    assert flipper.judge(seg([1.2]), seg([0.8]), rng).choice == "equal"


def test_rationale_fraction() -> None:
    teacher = SimulatedAnnotator(rationale=FixedRationale(["because"]), rationale_fraction=0.25)
    rng = np.random.default_rng(1)
    given = [teacher.judge(seg([1.0]), seg([0.0]), rng).rationale for _ in range(4000)]
    assert set(given) == {"", "because"}
    assert binom_pvalue(given.count("because"), 4000, 0.25) > 1e-3
    none = SimulatedAnnotator(rationale=FixedRationale(["because"]), rationale_fraction=0.0)
    assert none.judge(seg([1.0]), seg([0.0]), rng).rationale == ""


def test_fixed_rationale_paraphrases_uniform() -> None:
    texts = ["the cube is larger", "cube is bigger", "object is larger"]
    teacher = SimulatedAnnotator(rationale=FixedRationale(texts))
    rng = np.random.default_rng(2)
    counts = Counter(
        teacher.judge(seg([1.0] * 4), seg([0.0] * 4), rng).rationale for _ in range(3000)
    )
    assert chisquare_pvalue([counts[t] for t in texts]) > 1e-3
    # the ManiSkill usage: ones for the larger cube's segment, zeros for the smaller
    one = SimulatedAnnotator(rationale=FixedRationale(["the cube is larger"]))
    assert one.judge(seg([0.0] * 4), seg([1.0] * 4), rng) == Judgement("b", "the cube is larger")


def test_feature_rationale_matches_softmax() -> None:
    preferred = seg([0.0] * 2, G=[1.0, 0.5], T=[1.0, 0.0], I=[0.25, 0.25], S=[0.0, 0.0])
    other = seg([0.0] * 2, G=[0.0, 0.0], T=[0.0, 0.0], I=[0.0, 0.0], S=[0.0, 1.0])
    gen = FeatureRationale(CODES, temperature=0.8)
    adv = gen.advantages(preferred, other)
    np.testing.assert_allclose(adv, [1.5, 1.0, 0.5, -1.0])
    expected = np.exp(adv / 0.8) / np.exp(adv / 0.8).sum()
    rng = np.random.default_rng(3)
    n = 6000
    counts = Counter(gen(preferred, other, rng) for _ in range(n))
    observed = [counts[text] for text in CODES.values()]
    assert chisquare_pvalue(observed, expected * n) > 1e-3
    # and a wrong distribution (temperature 1) is rejected by the same test
    wrong = np.exp(adv) / np.exp(adv).sum()
    assert chisquare_pvalue(observed, wrong * n) < 1e-3


def test_feature_rationale_ties_and_greedy() -> None:
    a = seg([0.0], G=[1.0], T=[1.0], I=[0.0], S=[0.0])
    b = seg([0.0], G=[0.0], T=[0.0], I=[0.0], S=[0.0])
    greedy = FeatureRationale(CODES, temperature=0.0)
    np.testing.assert_allclose(greedy.probabilities(greedy.advantages(a, b)), [0.5, 0.5, 0, 0])
    rng = np.random.default_rng(4)
    counts = Counter(greedy(a, b, rng) for _ in range(2000))
    assert set(counts) == {"grips", "touches"}
    assert binom_pvalue(counts["grips"], 2000, 0.5) > 1e-3
    flat = FeatureRationale(CODES).probabilities(np.zeros(4))
    np.testing.assert_allclose(flat, 0.25)


def test_rationale_explains_the_chosen_segment() -> None:
    a = seg([1.0], G=[1.0], T=[0.0], I=[0.0], S=[0.0])
    b = seg([2.0], G=[0.0], T=[0.0], I=[0.0], S=[2.0])
    teacher = SimulatedAnnotator(rationale=FeatureRationale(CODES, temperature=0.0))
    assert teacher.judge(a, b, np.random.default_rng(0)) == Judgement("b", "succeeds")
    flipped = SimulatedAnnotator(
        mistake_rate=1.0, rationale=FeatureRationale(CODES, temperature=0.0)
    )
    assert flipped.judge(a, b, np.random.default_rng(0)) == Judgement("a", "grips")


def test_invalid_arguments() -> None:
    with pytest.raises(ValueError, match="beta"):
        SimulatedAnnotator(beta=0.0)
    with pytest.raises(ValueError, match="gamma"):
        SimulatedAnnotator(gamma=0.0)
    with pytest.raises(ValueError, match="mistake_rate"):
        SimulatedAnnotator(mistake_rate=1.5)
    with pytest.raises(ValueError, match="length"):
        SimulatedAnnotator().judge(seg([1.0]), seg([1.0, 2.0]), np.random.default_rng(0))
    with pytest.raises(ValueError, match="lack"):
        FeatureRationale(CODES)(seg([1.0], G=[1.0]), seg([0.0], G=[0.0]), np.random.default_rng(0))
    with pytest.raises(ValueError, match="shape"):
        SegmentTruth(np.ones(3), {"G": np.ones(2)})
    with pytest.raises(ValueError):
        FixedRationale([])
