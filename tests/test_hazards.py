"""Segment-length priors: exact hazards against independent computations."""

import math

import numpy as np
import pytest

from sb3_secbad.inference import (
    SEGMENT_DISTRIBUTIONS,
    CallableHazard,
    ClippedNormalHazard,
    ConstantHazard,
    LengthDistributionHazard,
    as_hazard,
    hazard_from_sampler,
    hazard_from_samples,
    hazard_from_spec,
)


def clipped_normal_pmf(mean, std, min_length, max_length):
    """pmf of max(int(N(mean, std^2)), min_length) on 1..max_length, from math.erf."""

    def phi(z):
        return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))

    pmf = np.zeros(max_length)
    pmf[min_length - 1] = phi((min_length + 1 - mean) / std)
    for k in range(min_length + 1, max_length + 1):
        pmf[k - 1] = phi((k + 1 - mean) / std) - phi((k - mean) / std)
    return pmf


def test_clipped_normal_matches_direct_pmf_ratio():
    pmf = clipped_normal_pmf(80, 20, 10, 600)
    survival = np.cumsum(pmf[::-1])[::-1]
    k = np.arange(1, 151)
    expected = pmf[:150] / survival[:150]
    np.testing.assert_allclose(ClippedNormalHazard(80, 20, 10)(k), expected, atol=1e-10, rtol=1e-9)
    assert np.all(ClippedNormalHazard(80, 20, 10)(np.arange(1, 10)) == 0.0)


def test_clipped_normal_far_tail_is_finite_and_increasing():
    values = ClippedNormalHazard(80, 20, 10)(np.arange(11, 5000))
    assert np.all(np.isfinite(values)) and np.all((values > 0) & (values <= 1))
    assert np.all(np.diff(values) >= -1e-15)
    assert values[-1] > 0.999


def test_clipped_normal_matches_monte_carlo_of_reference_sampler():
    """The reference code draws max(int(N(80, 20)), 10); the Monte-Carlo hazard approaches the exact one."""

    def sampler(rng, size):
        return np.maximum(rng.normal(80, 20, size).astype(int), 10)

    estimate = hazard_from_sampler(sampler, n_samples=400_000, seed=1)
    exact = ClippedNormalHazard(80, 20, 10)
    k = np.arange(1, 101)
    np.testing.assert_allclose(estimate(k), exact(k), atol=5e-3)
    assert abs(estimate.mean_length() - exact.mean_length()) < 0.1
    assert abs(exact.mean_length() - 79.5) < 0.01  # floor of N(80, 20) has mean 79.5


def test_length_distribution_hazard_and_samples():
    hazard = LengthDistributionHazard(np.array([0.0, 0.5, 0.5]))
    np.testing.assert_allclose(hazard(np.arange(1, 6)), [0.0, 0.5, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(hazard_from_samples(np.array([2, 3, 2, 3]))(np.arange(1, 5)), [0.0, 0.5, 1.0, 1.0])
    assert hazard.mean_length() == 2.5


def test_specs():
    np.testing.assert_allclose(hazard_from_spec({"name": "fixed", "length": 3})(np.arange(1, 5)), [0, 0, 1, 1])
    assert hazard_from_spec({"name": "geometric", "rate": 0.25})(np.array([7]))[0] == 0.25
    spec = {"name": "clipped_normal", "mean": 80, "std": 20, "min_length": 10}
    np.testing.assert_array_equal(as_hazard(spec)(np.arange(1, 200)), ClippedNormalHazard()(np.arange(1, 200)))
    with pytest.raises(ValueError, match="'name' in \\['clipped_normal', 'fixed', 'geometric'\\]"):
        hazard_from_spec({"name": "poisson", "rate": 3})
    with pytest.raises(ValueError, match="'fixed' takes parameters \\['length'\\], got \\['mean'\\]"):
        hazard_from_spec({"name": "fixed", "mean": 3})
    assert set(SEGMENT_DISTRIBUTIONS) == {"clipped_normal", "geometric", "fixed"}


def test_as_hazard_kinds():
    assert isinstance(as_hazard(0.5), ConstantHazard)
    assert isinstance(as_hazard(lambda k: 0.5 + 0 * k), CallableHazard)
    hazard = ClippedNormalHazard()
    assert as_hazard(hazard) is hazard


@pytest.mark.parametrize("bad", [0.0, -0.1, 1.5, float("nan"), "0.1", True])
def test_constant_hazard_outside_unit_interval(bad):
    with pytest.raises(ValueError, match="expected a number in \\(0, 1\\], got"):
        as_hazard(bad)


@pytest.mark.parametrize(
    "function, message",
    [
        (lambda k: np.where(k > 3, 1.5, 0.5), "H\\(4\\) = 1.5"),
        (lambda k: np.zeros(k.shape), "H\\(1\\) = 0.0"),
        (lambda k: np.full(k.shape, np.nan), "H\\(1\\) = nan"),
    ],
)
def test_callable_hazard_values_are_checked(function, message):
    with pytest.raises(ValueError, match="hazard: expected H\\(k\\) in \\(0, 1\\], got " + message):
        CallableHazard(function).log_tables(10)


def test_bad_distribution_parameters():
    with pytest.raises(ValueError, match="std: expected a value > 0, got -1"):
        ClippedNormalHazard(80, -1, 10)
    with pytest.raises(ValueError, match="min_length: expected an integer >= 1, got 0"):
        ClippedNormalHazard(80, 20, 0)
    with pytest.raises(ValueError, match="pmf: expected non-negative weights"):
        LengthDistributionHazard(np.array([0.5, -0.1]))
    with pytest.raises(ValueError, match="k: expected integer segment lengths >= 1"):
        ConstantHazard(0.1)(np.array([0, 1]))


def test_mean_length_from_the_hazard_matches_each_closed_form():
    """The generic mean (a sum of survival probabilities) against the closed forms: 1 / rate, the
    clipped normal's pmf, a fixed length, and a pmf summed directly."""
    from sb3_secbad.inference import Hazard

    generic = Hazard.mean_length
    assert generic(ConstantHazard(1 / 80)) == pytest.approx(80.0, rel=1e-9)
    assert ConstantHazard(1 / 80).mean_length() == pytest.approx(80.0)
    clipped = ClippedNormalHazard(80, 20, 10)
    assert generic(clipped) == pytest.approx(clipped.mean_length(), rel=1e-9)
    assert generic(hazard_from_spec({"name": "fixed", "length": 50})) == pytest.approx(50.0)
    pmf = np.array([0.0, 0.2, 0.0, 0.5, 0.3])
    assert generic(LengthDistributionHazard(pmf)) == pytest.approx(float(np.sum(np.arange(1, 6) * pmf)))
    assert CallableHazard(lambda k: np.full(k.shape, 0.25)).mean_length() == pytest.approx(4.0)


def test_memoryless_hazard_keeps_the_mean_length():
    from sb3_secbad.inference import memoryless_hazard

    assert memoryless_hazard(ClippedNormalHazard(80, 20, 10)).rate == pytest.approx(1 / ClippedNormalHazard().mean_length())
    assert memoryless_hazard({"name": "fixed", "length": 40}).rate == pytest.approx(1 / 40)
    assert memoryless_hazard(0.1).rate == pytest.approx(0.1)


def test_effective_hazard_merges_segments_that_redraw_the_same_context():
    """Fixed segments of 5 steps whose context is +-1 with equal odds: an effective segment is 5 K
    steps with K ~ Geometric(1/2), so P(len = 5k) = 2^-k; with a continuous context every segment
    is effective; on a circle, 0.05 and 2 pi - 0.05 are the same direction."""
    from sb3_secbad.inference import effective_hazard

    hazard = effective_hazard(lambda rng: 5, lambda rng: rng.choice([-1.0, 1.0], size=1), threshold=0.25, n_segments=50_000)
    pmf = hazard.pmf
    assert np.flatnonzero(pmf[:40]).tolist() == [4, 9, 14, 19, 24, 29, 34, 39]  # only multiples of 5
    np.testing.assert_allclose(pmf[[4, 9, 14]], [0.5, 0.25, 0.125], atol=0.01)
    assert hazard.mean_length() == pytest.approx(10.0, rel=0.03)
    every = effective_hazard(lambda rng: 5, lambda rng: rng.uniform(0, 1, size=1), threshold=0.0, n_segments=1000)
    assert every.mean_length() == pytest.approx(5.0)
    around = effective_hazard(
        lambda rng: 5,
        lambda rng: rng.choice([0.05, 2 * np.pi - 0.05], size=1),
        threshold=0.2,
        period=2 * np.pi,
        n_segments=100,
    )
    assert around.pmf.shape[0] == 500  # one effective segment: the whole draw
    with pytest.raises(ValueError, match="n_segments: expected an integer >= 1, got 0"):
        effective_hazard(lambda rng: 5, lambda rng: np.zeros(1), n_segments=0)


def test_hazards_compare_by_value():
    assert ConstantHazard(0.1) == ConstantHazard(0.1) != ConstantHazard(0.2)
    assert ClippedNormalHazard(80, 20, 10) == ClippedNormalHazard(80.0, 20.0, 10) != ClippedNormalHazard(80, 20, 11)
    assert LengthDistributionHazard(np.array([1.0, 1.0])) == LengthDistributionHazard(np.array([2.0, 2.0]))
    assert LengthDistributionHazard(np.array([1.0, 1.0])) != LengthDistributionHazard(np.array([1.0, 2.0]))
    assert ConstantHazard(0.5) != ClippedNormalHazard() and len({ConstantHazard(0.1), ConstantHazard(0.1)}) == 1
