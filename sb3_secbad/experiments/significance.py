"""Exact tests for the claims a results page makes, with Holm's correction over the page.

A claim compares two samples of seed-level scores ("``secbad_ppo`` above ``varibad_ppo`` on
AntDir"). Its test is the exact one-sided permutation test of the Mann-Whitney statistic
``U = #{x_i > y_j} + 1/2 #{x_i = y_j}``: under the null every split of the pooled scores into
the two sides is equally likely, and the p-value is the share of splits whose ``U`` is at least the
observed one (3 seeds against 3: complete separation is p = 1/20 = 0.05; 5 against 5: 1/252). A
claim over envs is the stratified version: the statistic is the mean over envs of each env's
``U / (n m)`` (the share of seed pairs won on that env), the labels are permuted within each env
independently, and the exact null distribution is the convolution of the per-env ones.

The tests are exact and enumerate splits (``itertools.combinations``, one row per split) rather
than call ``scipy.stats.permutation_test``, because the stratified test needs each env's whole null
distribution, not only its p-value; the single-env p-values agree with scipy's exact Mann-Whitney
test where there are no ties (tested).

A comparison of two settings on the same units (two evaluation-time options of one trained model,
on the same seeded episodes) is a paired claim: :func:`paired_claim` flips each unit's two
measurements under the null (``scipy.stats.permutation_test`` with paired samples), exactly where
the flips can be enumerated. Its verdict is conditional on those units: it says nothing of other
trained seeds.

Holm's step-down correction is applied over the list of claims a page makes, separately for each
direction ("holds": the claimed direction; "reversed": the other), so that each direction's
family-wise error rate is at most ``alpha``.
"""

import itertools
import math
from typing import Callable, Dict, List, Sequence, Tuple

import numpy as np
from scipy import stats

#: the family-wise error rate of a page's claims, per direction
ALPHA = 0.05
#: the most splits one env's exact null distribution enumerates (C(24, 12) is 2.7 million)
MAX_SPLITS = 3_000_000


def _as_sample(values: Sequence[float], name: str) -> np.ndarray:
    sample = np.asarray(values, dtype=float).ravel()
    if sample.size == 0:
        raise ValueError(f"{name}: expected at least one score, got none")
    if not np.all(np.isfinite(sample)):
        raise ValueError(f"{name}: expected finite scores, got {sample.tolist()}")
    return sample


def pairwise_wins(x: Sequence[float], y: Sequence[float]) -> float:
    """The Mann-Whitney statistic: the number of pairs ``(x_i, y_j)`` with ``x_i > y_j``, ties counting 1/2."""
    x, y = _as_sample(x, "x"), _as_sample(y, "y")
    difference = x[:, None] - y[None, :]
    return float((difference > 0).sum() + 0.5 * (difference == 0).sum())


def null_distribution(x: Sequence[float], y: Sequence[float]) -> Tuple[np.ndarray, np.ndarray]:
    """The exact null distribution of :func:`pairwise_wins` given the pooled scores: every split of
    them into ``len(x)`` and ``len(y)`` equally likely.

    :return: the distinct values of ``U`` (ascending) and their probabilities
    """
    x, y = _as_sample(x, "x"), _as_sample(y, "y")
    pooled, n_x = np.concatenate([x, y]), x.size
    n_splits = math.comb(pooled.size, n_x)
    if n_splits > MAX_SPLITS:
        raise ValueError(
            f"x, y: an exact test of {n_x} against {y.size} scores enumerates {n_splits} splits, more than {MAX_SPLITS}"
        )
    wins = (pooled[:, None] > pooled[None, :]) + 0.5 * (pooled[:, None] == pooled[None, :])
    np.fill_diagonal(wins, 0.0)
    chosen = np.zeros((n_splits, pooled.size))
    rows = np.repeat(np.arange(n_splits), n_x)
    chosen[rows, np.fromiter(itertools.chain.from_iterable(itertools.combinations(range(pooled.size), n_x)), int)] = 1.0
    # U of a split: the wins of its chosen scores over the others
    statistic = ((chosen @ wins) * (1.0 - chosen)).sum(axis=1)
    values, counts = np.unique(np.round(statistic * 2).astype(np.int64), return_counts=True)
    return values / 2.0, counts / n_splits


def _tail(values: np.ndarray, probabilities: np.ndarray, observed: float, alternative: str) -> float:
    tolerance = 1e-9
    if alternative == "greater":
        return min(1.0, float(probabilities[values >= observed - tolerance].sum()))
    if alternative == "less":
        return min(1.0, float(probabilities[values <= observed + tolerance].sum()))
    raise ValueError(f"alternative: expected 'greater' or 'less', got {alternative!r}")


def _one_stratum(x: Sequence[float], y: Sequence[float]) -> Tuple[np.ndarray, np.ndarray, float]:
    """The null distribution of ``U`` (values, probabilities) and the observed ``U``."""
    values, probabilities = null_distribution(x, y)
    return values, probabilities, pairwise_wins(x, y)


def mann_whitney_p(x: Sequence[float], y: Sequence[float], alternative: str = "greater") -> float:
    """The exact one-sided permutation p-value of "x above y" (``greater``) or "x below y" (``less``)."""
    return _tail(*_one_stratum(x, y), alternative)


def _stratified(strata: Sequence[Tuple[Sequence[float], Sequence[float]]]) -> Tuple[np.ndarray, np.ndarray, float]:
    """The null distribution of the sum over strata of ``U / (n m)`` and its observed value, on a
    grid of 1e-9 (shares are ratios of small integers: exact to far below that), as integers."""
    if not strata:
        raise ValueError("strata: expected at least one (x, y) pair, got none")
    scale = 10**9
    total: Dict[int, float] = {0: 1.0}
    observed = 0
    for x, y in strata:
        pairs = len(x) * len(y)
        values, probabilities, wins = _one_stratum(x, y)
        keys = np.round(values / pairs * scale).astype(np.int64)
        combined: Dict[int, float] = {}
        for key, probability in total.items():
            for value, mass in zip(keys.tolist(), probabilities.tolist()):
                combined[key + value] = combined.get(key + value, 0.0) + probability * mass
        total = combined
        observed += int(round(wins / pairs * scale))
    keys = np.array(sorted(total))
    return keys.astype(float), np.array([total[key] for key in keys]), float(observed)


def stratified_p(strata: Sequence[Tuple[Sequence[float], Sequence[float]]], alternative: str = "greater") -> float:
    """The exact one-sided stratified permutation p-value of "x above y" over strata (envs): the
    statistic is the mean over strata of ``U / (n m)``, the labels permuted within each stratum.

    :param strata: per stratum, the two samples ``(x, y)``
    """
    return _tail(*_stratified(strata), alternative)


def holm(p_values: Sequence[float]) -> np.ndarray:
    """Holm's step-down adjusted p-values (in the given order): the i-th smallest p is multiplied by
    ``m - i`` (i from 0), made non-decreasing along that order, and capped at 1."""
    p = np.asarray(p_values, dtype=float)
    if p.size == 0:
        return p
    if np.any((p < 0) | (p > 1) | ~np.isfinite(p)):
        raise ValueError(f"p_values: expected values in [0, 1], got {p.tolist()}")
    order = np.argsort(p, kind="stable")
    scaled = np.maximum.accumulate(p[order] * (p.size - np.arange(p.size)))
    adjusted = np.empty_like(p)
    adjusted[order] = np.minimum(scaled, 1.0)
    return adjusted


def seeds_needed(n_claims: int, alpha: float = ALPHA) -> int:
    """The fewest seeds a side (equal sides) at which a claim could be decided on a page of
    ``n_claims`` claims: where even a complete separation, p = 1 / C(2n, n), passes Holm's first
    step (``p * n_claims < alpha``)."""
    if n_claims < 1:
        raise ValueError(f"n_claims: expected at least 1, got {n_claims}")
    n = 1
    while n_claims / math.comb(2 * n, n) >= alpha:
        n += 1
    return n


class Claim:
    """One comparison on a page: its two one-sided p-values, later adjusted over the page."""

    def __init__(self, p_greater: float, p_less: float) -> None:
        self.p_greater, self.p_less = p_greater, p_less
        self.adjusted_greater, self.adjusted_less = p_greater, p_less

    @property
    def verdict(self) -> str:
        """``holds`` (adjusted p of the claimed direction below :data:`ALPHA`), ``reversed`` (of the
        other direction) or ``not resolved``."""
        if self.adjusted_greater < ALPHA:
            return "holds"
        if self.adjusted_less < ALPHA:
            return "reversed"
        return "not resolved"

    def as_dict(self) -> Dict[str, float]:
        return {
            "p_greater": self.p_greater,
            "p_less": self.p_less,
            "holm_p_greater": self.adjusted_greater,
            "holm_p_less": self.adjusted_less,
        }


def _claim_from(distribution: Tuple[np.ndarray, np.ndarray, float]) -> Claim:
    """Both one-sided p-values from one null distribution and its observed statistic."""
    return Claim(_tail(*distribution, "greater"), _tail(*distribution, "less"))


def claim(x: Sequence[float], y: Sequence[float]) -> Claim:
    """The claim "x above y" on one env, with both exact one-sided p-values."""
    return _claim_from(_one_stratum(x, y))


def stratified_claim(strata: Sequence[Tuple[Sequence[float], Sequence[float]]]) -> Claim:
    """The claim "x above y" over strata (envs), with both exact one-sided p-values."""
    return _claim_from(_stratified(strata))


def paired_claim(
    a: np.ndarray,
    b: np.ndarray,
    statistic: Callable[[np.ndarray], np.ndarray],
    n_resamples: int = 100_000,
    seed: int = 0,
) -> Claim:
    """The claim "``statistic`` of ``a`` above that of ``b``" for units measured under both (the
    same episodes under two settings), with both one-sided p-values of the paired permutation test.

    Under the null each unit's two rows are exchangeable, so the test flips them, unit by unit. It
    is exact (all ``2**n`` flips) where ``2**n <= n_resamples``; otherwise it draws ``n_resamples``
    random flips from ``seed``, the same ones for both directions.

    :param a: ``(n, k)`` per unit, the ``k`` measured counts under the first setting (one column: a score)
    :param b: the same units under the second setting, same shape
    :param statistic: ``(..., n, k) -> (...)``, the pooled score of a batch of units (for example an
        F1 from summed counts); vectorised over the leading axes
    :param n_resamples: the most flips to evaluate
    :param seed: the seed of the random flips
    """
    first, second = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    first, second = (first[:, None] if first.ndim == 1 else first), (second[:, None] if second.ndim == 1 else second)
    if first.shape != second.shape or first.ndim != 2 or first.shape[0] == 0:
        raise ValueError(f"a, b: expected two (n, k) arrays of one shape, n >= 1, got {np.shape(a)} and {np.shape(b)}")
    if not (np.all(np.isfinite(first)) and np.all(np.isfinite(second))):
        raise ValueError("a, b: expected finite values")
    if n_resamples < 1:
        raise ValueError(f"n_resamples: expected at least 1, got {n_resamples}")
    n = first.shape[0]
    rows = np.concatenate([first, second])  # the permutation test moves indices into these rows

    def difference(x: np.ndarray, y: np.ndarray, axis: int) -> np.ndarray:
        x, y = np.moveaxis(x, axis, -1).astype(int), np.moveaxis(y, axis, -1).astype(int)
        return statistic(rows[x]) - statistic(rows[y])

    p_values = [
        stats.permutation_test(
            (np.arange(n), np.arange(n, 2 * n)),
            difference,
            permutation_type="samples",
            vectorized=True,
            n_resamples=n_resamples,
            alternative=alternative,
            random_state=np.random.default_rng(seed),
        ).pvalue
        for alternative in ("greater", "less")
    ]
    return Claim(float(p_values[0]), float(p_values[1]))


def correct(claims: List[Claim]) -> None:
    """Holm's correction over a page's claims, each direction its own family (in place)."""
    for adjusted, attribute in ((holm([c.p_greater for c in claims]), "greater"), (holm([c.p_less for c in claims]), "less")):
        for one, value in zip(claims, adjusted):
            setattr(one, f"adjusted_{attribute}", float(value))
