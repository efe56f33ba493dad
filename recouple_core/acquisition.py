"""Acquisition functions: which unlabelled pairs an ensemble of reward models learns most from.

Every function scores M candidate pairs from the returns that K ensemble members give their
two segments. Member k's preference for A over B is the Bradley-Terry probability
``P_k = σ(R_k(A) − R_k(B))`` (docs/method.md §3). Higher scores mean "ask this first".

- :func:`disagreement`: the std over members of P_k (PEBBLE, B-Pref's ``disagree``).
- :func:`information_gain`: BALD, ``H(mean_k P_k) − mean_k H(P_k)`` in nats: the mutual
  information between the label and the member, high where members are each confident but
  disagree.
- :func:`reason_gap`: the ReCouPLe-specific score (below).
- :func:`kcenter_greedy`: diversity over segment embeddings, applied to the best-scored part of
  a pool after either of the first two (B-Pref's ``kcenter_disagree`` / ``kcenter_entropy``).
- :func:`tie_probability` and :func:`untied`: any of the scores above, weighed by the chance that
  the answer orders the pair (below); :func:`tie_probability_by_margin` estimates that chance
  from the ensemble's return margin instead of the embedding.

The reason gap
--------------
ReCouPLe makes a preference rest on the part of the reward along the annotator's reason, R∥
(docs/method.md §2–3). Given a reason ψ (for a pair not yet labelled: a reason the project's
annotators give often), member k has a *reason-only* preference ``Q_k = σ(Δ∥_k)`` with
``Δ∥_k = R∥_k(A) − R∥_k(B)``, beside its total preference ``P_k = σ(Δ_k)``. The score is the
expected squared gap between one member's reason-only preference and the ensemble's total one,
``p̄ = mean_k P_k``::

    gap = mean_k (Q_k − p̄)²  =  (mean_k Q_k − p̄)²  +  var_k Q_k

It splits into two parts with a meaning each. The first, the squared bias, is large where the
model decides the pair by something other than the reason (the orthogonal part R⊥ carries the
preference): such a pair, labelled with its reason, is what the aligned loss corrects, so it
targets the confusion the method exists to remove. The second, the members' variance of the
reason-only preference, is their epistemic disagreement about the reason's reward (the
disagreement score restricted to R∥). A pair that the reason decides clearly and every member
agrees on scores 0.

Ties
----
Where annotators may answer "equal", every score above peaks where the members' Δ is near 0,
and so do the pairs that will be answered "equal" (ties carry no order and no reason). The
tie-aware scores weigh a score by the chance that the answer orders the pair,
``untied = score × (1 − p̂_tie)``, with p̂_tie estimated from the project's answered pairs in
one of two ways:

- :func:`tie_probability`: the share of ties among the 10 answered pairs nearest to the pair by
  their embedding differences |φ(A) − φ(B)|;
- :func:`tie_probability_by_margin`: the share of ties at the pair's return margin
  ``|mean_k Δ_k|``, fitted over the answered pairs as a function that falls as the margin
  grows (the shape of Rao-Kupper's and Davidson's tie models, without their parameters).

Either is exactly 0 when no answer is a tie, and the score is then the base score.
"""

from __future__ import annotations

import numpy as np


def _check_returns(returns_a: np.ndarray, returns_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(returns_a, dtype=np.float64)
    b = np.asarray(returns_b, dtype=np.float64)
    if a.ndim != 2 or a.shape != b.shape or a.shape[0] < 1:
        raise ValueError(f"returns must both be (K, M) with K >= 1, got {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("returns contain NaN or Inf")
    return a, b


def preference_probs(returns_a: np.ndarray, returns_b: np.ndarray) -> np.ndarray:
    """Each member's P_k(A ≻ B) = σ(R_k(A) − R_k(B)).

    Args:
        returns_a: (K, M) returns of the pairs' A segments under each of K members.
        returns_b: (K, M) the same for the B segments.

    Returns:
        (K, M) probabilities.

    Raises:
        ValueError: On shapes that differ or are not (K, M), or non-finite returns.

    >>> preference_probs(np.array([[0.0]]), np.array([[0.0]])).tolist()
    [[0.5]]
    """
    a, b = _check_returns(returns_a, returns_b)
    diff = a - b
    return np.asarray(0.5 * (1.0 + np.tanh(0.5 * diff)))  # σ(x), stable for large |x|


def disagreement(probs: np.ndarray) -> np.ndarray:
    """(M,) std over members (axis 0) of the (K, M) preference probabilities (ddof 0)."""
    return np.asarray(np.std(np.asarray(probs, dtype=np.float64), axis=0))


def _entropy(p: np.ndarray) -> np.ndarray:
    """Binary entropy in nats, 0 at p in {0, 1}."""
    p = np.clip(p, 0.0, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = -(p * np.log(p)) - ((1.0 - p) * np.log1p(-p))
    return np.asarray(np.nan_to_num(terms, nan=0.0))


def information_gain(probs: np.ndarray) -> np.ndarray:
    """(M,) BALD: H(mean_k P_k) − mean_k H(P_k), in nats, for (K, M) probabilities."""
    p = np.asarray(probs, dtype=np.float64)
    gain = _entropy(p.mean(axis=0)) - _entropy(p).mean(axis=0)
    return np.asarray(np.maximum(gain, 0.0))  # ≥ 0 by Jensen; clip rounding below 0


def reason_gap(
    returns_a: np.ndarray,
    returns_b: np.ndarray,
    aligned_a: np.ndarray,
    aligned_b: np.ndarray,
) -> np.ndarray:
    """The reason gap mean_k (σ(Δ∥_k) − mean_j σ(Δ_j))² of each pair (module docstring).

    Args:
        returns_a: (K, M) total returns R_k of the A segments.
        returns_b: (K, M) total returns of the B segments.
        aligned_a: (K, M) the parts R∥_k along the reason, of the A segments.
        aligned_b: (K, M) the same for the B segments.

    Returns:
        (M,) scores in [0, 1].
    """
    total = preference_probs(returns_a, returns_b).mean(axis=0)  # (M,)
    reason_only = preference_probs(aligned_a, aligned_b)  # (K, M)
    return np.asarray(((reason_only - total) ** 2).mean(axis=0))


TIE_NEIGHBOURS = 10
"""Answered pairs :func:`tie_probability` looks at: fixed before any benchmark ran."""


def pair_difference(features: np.ndarray) -> np.ndarray:
    """(M, D) |φ(A) − φ(B)| of (M, 2D) pair features (A's embedding, then B's, concatenated).

    Raises:
        ValueError: If the width is odd or the array is not 2-D.
    """
    x = np.asarray(features, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] % 2:
        raise ValueError(f"pair features must be (M, 2D), got {x.shape}")
    half = x.shape[1] // 2
    return np.asarray(np.abs(x[:, :half] - x[:, half:]))


def tie_probability(
    pool: np.ndarray, answered: np.ndarray, ties: np.ndarray, k: int = TIE_NEIGHBOURS
) -> np.ndarray:
    """(M,) the share of ties among each pool pair's ``k`` nearest answered pairs.

    Args:
        pool: (M, 2D) pair features of the pairs to score.
        answered: (L, 2D) pair features of the answered pairs (L may be 0).
        ties: (L,) whether each answered pair was answered "equal".
        k: Neighbours (fewer when fewer pairs are answered); distance ties go to the earlier
            row of ``answered``.

    Returns:
        Probabilities in [0, 1]; all 0 when nothing is answered.

    Raises:
        ValueError: On mismatched shapes or ``k < 1``.
    """
    query = pair_difference(pool)
    tied = np.asarray(ties, dtype=bool)
    if k < 1 or tied.ndim != 1 or len(tied) != len(answered):
        raise ValueError(f"need k >= 1 and one tie flag per answered pair, got k={k}, {tied.shape}")
    if len(tied) == 0:
        return np.zeros(len(query))
    known = pair_difference(answered)
    if known.shape[1] != query.shape[1]:
        raise ValueError(f"answered pairs are {known.shape[1]} wide, the pool {query.shape[1]}")
    k = min(k, len(tied))
    # |q − a|² by expansion: (M, L) memory, not (M, L, D).
    dist = (query**2).sum(1)[:, None] + (known**2).sum(1)[None, :] - 2.0 * query @ known.T
    nearest = np.argsort(dist, axis=1, kind="stable")[:, :k]
    return np.asarray(tied[nearest].mean(axis=1))


def return_margin(returns_a: np.ndarray, returns_b: np.ndarray) -> np.ndarray:
    """(M,) the ensemble's return margin ``|mean_k (R_k(A) − R_k(B))|`` of each pair.

    Raises:
        ValueError: As :func:`preference_probs`, on returns that are not both (K, M) or finite.
    """
    a, b = _check_returns(returns_a, returns_b)
    return np.asarray(np.abs((a - b).mean(axis=0)))


def _non_increasing(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The weighted least-squares non-increasing fit of ``values`` (pool adjacent violators)."""
    blocks: list[list[float]] = []  # [mean, weight, length]
    for v, w in zip(values.tolist(), weights.tolist(), strict=True):
        blocks.append([v, w, 1])
        while len(blocks) > 1 and blocks[-2][0] < blocks[-1][0]:
            v2, w2, n2 = blocks.pop()
            v1, w1, n1 = blocks.pop()
            blocks.append([(v1 * w1 + v2 * w2) / (w1 + w2), w1 + w2, n1 + n2])
    return np.repeat([b[0] for b in blocks], [int(b[2]) for b in blocks])


def tie_probability_by_margin(
    pool_margin: np.ndarray, answered_margin: np.ndarray, ties: np.ndarray
) -> np.ndarray:
    """(M,) the chance of an "equal" answer, as it falls with the model's return margin.

    Both tie models of paired comparison, Rao-Kupper's and Davidson's, make a tie the less
    likely the further apart the two rewards are. This assumes that shape and no more: the
    share of ties among the answered pairs is fitted as a non-increasing function of their
    margin (isotonic regression, pairs of equal margin pooled first), then read at each pool
    pair's margin, linearly between the fitted margins and flat beyond the ends. The margins
    are :func:`return_margin`'s, of the ensemble that scores the pool.

    The answered pairs were in the training set of that ensemble, so their ties sit at smaller
    margins than a fresh pair's tie would: the fit says where ties are likeliest, not how
    likely, and it was not corrected for that.

    Args:
        pool_margin: (M,) the margins of the pairs to score.
        answered_margin: (L,) the margins of the answered pairs (L may be 0).
        ties: (L,) whether each answered pair was answered "equal".

    Returns:
        Probabilities in [0, 1]; all 0 when nothing answered is a tie, all 1 when all are.

    Raises:
        ValueError: On arrays that are not 1-D, one tie flag per answered margin.

    >>> tie_probability_by_margin(np.array([0.5, 5.0]), np.array([0.0, 1.0, 4.0]),
    ...                           np.array([True, False, False])).tolist()
    [0.5, 0.0]
    """
    query = np.asarray(pool_margin, dtype=np.float64)
    known = np.asarray(answered_margin, dtype=np.float64)
    tied = np.asarray(ties, dtype=bool)
    if query.ndim != 1 or known.ndim != 1 or tied.shape != known.shape:
        raise ValueError(
            f"need 1-D margins and one tie flag per answered margin, got {known.shape} and "
            f"{tied.shape}"
        )
    if not (np.isfinite(query).all() and np.isfinite(known).all()):
        raise ValueError("margins contain NaN or Inf")
    if not tied.any():
        return np.zeros(len(query))
    margins, which = np.unique(known, return_inverse=True)
    counts = np.bincount(which, minlength=len(margins)).astype(np.float64)
    shares = np.bincount(which, weights=tied.astype(np.float64), minlength=len(margins)) / counts
    fitted = _non_increasing(shares, counts)
    return np.asarray(np.clip(np.interp(query, margins, fitted), 0.0, 1.0))


def untied(scores: np.ndarray, tie_prob: np.ndarray) -> np.ndarray:
    """(M,) ``scores × (1 − tie_prob)``: the score of an answer that orders the pair."""
    s, p = np.asarray(scores, dtype=np.float64), np.asarray(tie_prob, dtype=np.float64)
    if s.shape != p.shape:
        raise ValueError(f"scores {s.shape} and tie probabilities {p.shape} differ")
    return np.asarray(s * (1.0 - np.clip(p, 0.0, 1.0)))


def kcenter_greedy(features: np.ndarray, n: int, centers: np.ndarray | None = None) -> list[int]:
    """Pick ``n`` rows of ``features``, each the farthest from those picked and from ``centers``.

    Args:
        features: (M, D) candidate embeddings (e.g. both segments' embeddings concatenated).
        n: How many to pick (at most M).
        centers: (C, D) embeddings already covered (the labelled pairs'), or None.

    Returns:
        Indices into ``features`` in the order picked. Without ``centers`` the first pick is
        row 0 (callers order rows best-scored first); ties go to the lower index.

    Raises:
        ValueError: On a negative ``n`` or mismatched widths.
    """
    x = np.asarray(features, dtype=np.float64)
    if x.ndim != 2 or n < 0:
        raise ValueError(f"features must be (M, D) and n >= 0, got {x.shape} and {n}")
    n = min(n, len(x))
    if n == 0:
        return []
    nearest = np.full(len(x), np.inf)
    if centers is not None and len(centers):
        c = np.asarray(centers, dtype=np.float64)
        if c.ndim != 2 or c.shape[1] != x.shape[1]:
            raise ValueError(f"centers must be (C, {x.shape[1]}), got {c.shape}")
        for row in c:
            nearest = np.minimum(nearest, np.linalg.norm(x - row, axis=1))
    picked: list[int] = []
    for _ in range(n):
        i = 0 if np.isinf(nearest).all() else int(np.argmax(nearest))
        picked.append(i)
        nearest = np.minimum(nearest, np.linalg.norm(x - x[i], axis=1))
        nearest[picked] = -np.inf
    return picked


def select_top(scores: np.ndarray, n: int) -> list[int]:
    """Indices of the ``n`` highest scores, highest first (ties: the lower index first)."""
    s = np.asarray(scores, dtype=np.float64)
    order = np.argsort(-s, kind="stable")
    return [int(i) for i in order[: max(n, 0)]]
