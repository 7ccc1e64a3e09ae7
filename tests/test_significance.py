"""Exact tests of a page's claims: p-values against brute-force enumeration, Holm against a hand computation."""

import itertools
import math

import numpy as np
import pytest
from scipy import stats

from sb3_secbad.experiments import significance
from sb3_secbad.experiments.significance import (
    claim,
    correct,
    holm,
    mann_whitney_p,
    paired_claim,
    pairwise_wins,
    seeds_needed,
    stratified_claim,
    stratified_p,
)


def brute_force_wins(x, y):
    """U by a double loop."""
    total = 0.0
    for a in x:
        for b in y:
            total += 1.0 if a > b else 0.5 if a == b else 0.0
    return total


def brute_force_p(x, y, alternative):
    """Every relabelling of the pooled scores, counted one at a time."""
    pooled, observed = list(x) + list(y), brute_force_wins(x, y)
    hits = total = 0
    for chosen in itertools.combinations(range(len(pooled)), len(x)):
        first = [pooled[i] for i in chosen]
        second = [pooled[i] for i in range(len(pooled)) if i not in chosen]
        value = brute_force_wins(first, second)
        hits += value >= observed if alternative == "greater" else value <= observed
        total += 1
    return hits / total


def brute_force_stratified_p(strata, alternative):
    """Every combination of one relabelling per stratum, the statistic recomputed for each."""
    observed = sum(brute_force_wins(x, y) / (len(x) * len(y)) for x, y in strata)
    per_stratum = []
    for x, y in strata:
        pooled = list(x) + list(y)
        splits = []
        for chosen in itertools.combinations(range(len(pooled)), len(x)):
            first = [pooled[i] for i in chosen]
            second = [pooled[i] for i in range(len(pooled)) if i not in chosen]
            splits.append(brute_force_wins(first, second) / (len(x) * len(y)))
        per_stratum.append(splits)
    hits = total = 0
    for combination in itertools.product(*per_stratum):
        value = sum(combination)
        hits += value >= observed - 1e-12 if alternative == "greater" else value <= observed + 1e-12
        total += 1
    return hits / total


def holm_by_hand(p_values):
    """Holm's adjusted p-values, step by step: sort, multiply the i-th smallest by m - i, carry the maximum."""
    m = len(p_values)
    order = sorted(range(m), key=lambda i: p_values[i])
    adjusted, running = [0.0] * m, 0.0
    for rank, index in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p_values[index]))
        adjusted[index] = running
    return adjusted


def test_complete_separation_has_the_textbook_p_values():
    assert mann_whitney_p([4, 5, 6], [1, 2, 3]) == pytest.approx(1 / 20)  # 3 against 3: 0.05
    assert mann_whitney_p([6, 7, 8, 9, 10], [1, 2, 3, 4, 5]) == pytest.approx(1 / 252)  # 5 against 5: 0.004
    assert mann_whitney_p([4, 5, 6], [1, 2, 3], "less") == 1.0
    assert mann_whitney_p([1.0], [0.0]) == 0.5  # one seed a side can never decide


@pytest.mark.parametrize("seed", range(6))
def test_p_values_equal_brute_force_enumeration_ties_included(seed):
    rng = np.random.default_rng(seed)
    n_x, n_y = rng.integers(1, 6, size=2)
    # few distinct values: ties within and across the samples
    x, y = rng.integers(0, 4, n_x).astype(float), rng.integers(0, 4, n_y).astype(float)
    assert pairwise_wins(x, y) == brute_force_wins(x, y)
    for alternative in ("greater", "less"):
        assert mann_whitney_p(x, y, alternative) == pytest.approx(brute_force_p(x, y, alternative))


def test_p_values_equal_scipys_exact_mann_whitney_without_ties():
    rng = np.random.default_rng(7)
    for n_x, n_y in ((3, 3), (4, 5), (7, 3)):
        x, y = rng.normal(0.5, 1, n_x), rng.normal(0, 1, n_y)
        for alternative in ("greater", "less"):
            expected = stats.mannwhitneyu(x, y, alternative=alternative, method="exact").pvalue
            assert mann_whitney_p(x, y, alternative) == pytest.approx(expected)


@pytest.mark.parametrize("seed", range(4))
def test_stratified_p_equals_brute_force_over_every_combination_of_relabellings(seed):
    rng = np.random.default_rng(seed)
    strata = []
    for _ in range(3):
        n_x, n_y = rng.integers(1, 4, size=2)  # unequal sides: the shares differ in denominator
        strata.append((rng.integers(0, 3, n_x).astype(float), rng.normal(0, 1, n_y).round(1)))
    for alternative in ("greater", "less"):
        assert stratified_p(strata, alternative) == pytest.approx(brute_force_stratified_p(strata, alternative))


def test_stratified_complete_separation_multiplies_over_envs():
    separated = ([4.0, 5.0, 6.0], [1.0, 2.0, 3.0])
    assert stratified_p([separated] * 4) == pytest.approx(0.05**4)
    assert stratified_p([separated]) == pytest.approx(mann_whitney_p(*separated))


def test_holm_against_a_hand_computation():
    # sorted: 0.005 x 4 = 0.02, 0.01 x 3 = 0.03, 0.03 x 2 = 0.06, 0.04 x 1 = 0.04 -> carried up to 0.06
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])  # capped at 1
    rng = np.random.default_rng(3)
    for _ in range(5):
        p = rng.uniform(0, 0.2, rng.integers(1, 9)).tolist()
        assert holm(p) == pytest.approx(holm_by_hand(p))
    assert holm([]).size == 0
    with pytest.raises(ValueError, match=r"p_values: expected values in \[0, 1\], got \[0.5, 1.5\]"):
        holm([0.5, 1.5])


def test_seeds_needed_is_the_first_n_whose_complete_separation_passes_holm():
    for n_claims in (1, 2, 5, 9, 30, 100):
        n = seeds_needed(n_claims)
        assert n_claims / math.comb(2 * n, n) < significance.ALPHA <= n_claims / math.comb(2 * (n - 1), n - 1)
    assert seeds_needed(1) == 4  # 3 against 3 (p = 0.05) never decides
    with pytest.raises(ValueError, match="n_claims: expected at least 1, got 0"):
        seeds_needed(0)


def test_verdicts_after_the_page_correction():
    separated = claim([6, 7, 8, 9, 10], [1, 2, 3, 4, 5])  # p = 1/252
    reversed_ = claim([1, 2, 3, 4, 5], [6, 7, 8, 9, 10])
    three = claim([4, 5, 6], [1, 2, 3])  # p = 0.05: not below 0.05 even alone
    over_envs = stratified_claim([([4, 5, 6], [1, 2, 3])] * 2)  # p = 0.0025
    page = [separated, reversed_, three, over_envs]
    correct(page)
    assert [c.verdict for c in page] == ["holds", "reversed", "not resolved", "holds"]
    # each direction its own family of four: 0.0025 x 4, 1/252 x 3 carried up to 0.01 in the greater one
    assert over_envs.adjusted_greater == pytest.approx(0.01)
    assert separated.adjusted_greater == pytest.approx(3 / 252)
    assert reversed_.adjusted_less == pytest.approx(4 / 252)
    assert set(separated.as_dict()) == {"p_greater", "p_less", "holm_p_greater", "holm_p_less"}
    # on a page of 13 claims 1/252 x 13 = 0.052: five seeds no longer decide
    crowded = [claim([6, 7, 8, 9, 10], [1, 2, 3, 4, 5]) for _ in range(13)]
    correct(crowded)
    assert {c.verdict for c in crowded} == {"not resolved"}


def ratio_of_sums(rows):
    """A pooled score of (..., n, 2) rows: sum of the first column over the sum of the second."""
    return rows[..., 0].sum(-1) / rows[..., 1].sum(-1)


def test_paired_claim_against_every_flip_enumerated():
    generator = np.random.default_rng(3)
    a = generator.integers(0, 6, (9, 2)) + np.array([0, 1])
    b = generator.integers(0, 6, (9, 2)) + np.array([0, 1])
    observed = ratio_of_sums(a) - ratio_of_sums(b)
    flipped = []
    for flips in itertools.product([False, True], repeat=9):
        swap = np.array(flips)[:, None]
        flipped.append(ratio_of_sums(np.where(swap, b, a)) - ratio_of_sums(np.where(swap, a, b)))
    flipped = np.array(flipped)
    tested = paired_claim(a, b, ratio_of_sums)  # 512 flips: enumerated
    assert tested.p_greater == pytest.approx(np.mean(flipped >= observed - 1e-12))
    assert tested.p_less == pytest.approx(np.mean(flipped <= observed + 1e-12))
    # one column of scores; every unit higher under a: only the identity is as extreme, p = 2**-12
    scores = np.arange(12.0)
    dominant = paired_claim(scores + 1, scores, lambda rows: rows[..., 0].mean(-1))
    assert (dominant.p_greater, dominant.p_less) == (pytest.approx(2.0**-12), 1.0)


def test_paired_claim_draws_seeded_flips_beyond_the_enumerable():
    scores = np.linspace(0.0, 1.0, 40)
    shifted = scores + np.where(np.arange(40) % 4 == 0, -0.5, 0.5)  # 30 units up by 0.5, 10 down
    mean = lambda rows: rows[..., 0].mean(-1)  # noqa: E731
    first = paired_claim(shifted, scores, mean, n_resamples=2000, seed=5)
    assert first.p_greater == paired_claim(shifted, scores, mean, n_resamples=2000, seed=5).p_greater
    # the sign-flip null of a mean shift of 0.25 with these +-0.5 differences: z = 0.25 / (0.5 / sqrt(40)) = 3.2
    assert first.p_greater < 0.01 < 0.99 < first.p_less
    assert first.p_greater >= 1 / 2001  # a drawn test never reports p = 0


def test_bad_samples_are_clear_errors():
    with pytest.raises(ValueError, match="x: expected at least one score, got none"):
        mann_whitney_p([], [1.0])
    with pytest.raises(ValueError, match=r"y: expected finite scores, got \[1.0, nan\]"):
        mann_whitney_p([1.0], [1.0, float("nan")])
    with pytest.raises(ValueError, match="alternative: expected 'greater' or 'less', got 'two-sided'"):
        mann_whitney_p([1.0], [0.0], "two-sided")
    with pytest.raises(ValueError, match="strata: expected at least one"):
        stratified_p([])
    with pytest.raises(ValueError, match="13 against 13 scores enumerates 10400600 splits, more than 3000000"):
        mann_whitney_p(np.arange(13.0), np.arange(13.0))
    with pytest.raises(ValueError, match=r"a, b: expected two \(n, k\) arrays of one shape, n >= 1, got \(3, 2\) and \(4"):
        paired_claim(np.ones((3, 2)), np.ones((4, 2)), ratio_of_sums)
    with pytest.raises(ValueError, match="a, b: expected finite values"):
        paired_claim(np.array([1.0, np.nan]), np.ones(2), ratio_of_sums)
    with pytest.raises(ValueError, match="n_resamples: expected at least 1, got 0"):
        paired_claim(np.ones((3, 2)), np.ones((3, 2)), ratio_of_sums, n_resamples=0)
