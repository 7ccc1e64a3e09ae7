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
