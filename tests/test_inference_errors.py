"""Bad input to the inference core raises ValueError naming the argument, the expected and the given value."""

import numpy as np
import pytest
import torch

from sb3_secbad.inference import ClippedNormalHazard, SegmentLengthFilter, gaussian_segment_posterior

X = np.linspace(0.0, 1.0, 10)


@pytest.mark.parametrize("value, shown", [(np.nan, "nan"), (np.inf, "inf"), (-np.inf, "-inf")])
def test_non_finite_x(value, shown):
    x = X.copy()
    x[4] = value
    with pytest.raises(ValueError, match=f"x: expected finite values, got {shown} at index \\(4,\\)"):
        gaussian_segment_posterior(x, 0.1, 0.0, 1.0, 1.0)


def test_x_shape():
    with pytest.raises(ValueError, match="x: expected 1 or 2 dimensions, got shape \\(2, 3, 4\\)"):
        gaussian_segment_posterior(np.zeros((2, 3, 4)), 0.1, 0.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="x: expected at least one observation"):
        gaussian_segment_posterior(np.zeros(0), 0.1, 0.0, 1.0, 1.0)


@pytest.mark.parametrize("hazard", [0.0, 1.01, -1.0])
def test_hazard_out_of_range(hazard):
    with pytest.raises(ValueError, match=f"hazard: expected a number in \\(0, 1\\], got {hazard}"):
        gaussian_segment_posterior(X, hazard, 0.0, 1.0, 1.0)


def test_callable_hazard_out_of_range():
    with pytest.raises(ValueError, match="hazard: expected H\\(k\\) in \\(0, 1\\], got H\\(1\\) = 2.0"):
        gaussian_segment_posterior(X, lambda k: 2.0 * np.ones(k.shape), 0.0, 1.0, 1.0)
    with pytest.raises(
        ValueError, match="hazard: expected H\\(k\\) of shape \\(64,\\) for k of shape \\(64,\\), got \\(3,\\)"
    ):
        gaussian_segment_posterior(X, lambda k: np.ones(3) * 0.1, 0.0, 1.0, 1.0)


@pytest.mark.parametrize("name", ["prior_std", "noise_std"])
@pytest.mark.parametrize("value", [0.0, -2.0])
def test_non_positive_std(name, value):
    kwargs = dict(prior_mean=0.0, prior_std=1.0, noise_std=1.0)
    kwargs[name] = value
    with pytest.raises(ValueError, match=f"{name}: expected values > 0, got {value}"):
        gaussian_segment_posterior(X, 0.1, **kwargs)


def test_per_dimension_shape_mismatch():
    x = np.zeros((10, 2))
    with pytest.raises(ValueError, match="prior_mean: expected a float or an array of shape \\(2,\\), got shape \\(3,\\)"):
        gaussian_segment_posterior(x, 0.1, np.zeros(3), 1.0, 1.0)
    with pytest.raises(ValueError, match="noise_std: expected a float or an array of shape \\(2,\\), got shape \\(1, 2\\)"):
        gaussian_segment_posterior(x, 0.1, 0.0, 1.0, np.ones((1, 2)))
    with pytest.raises(ValueError, match="prior_std: expected finite values, got nan"):
        gaussian_segment_posterior(x, 0.1, 0.0, np.array([1.0, np.nan]), 1.0)


@pytest.mark.parametrize("cap", [0, 2.5, -3, True])
def test_bad_max_segment_length(cap):
    with pytest.raises(ValueError, match="max_segment_length: expected an integer >= 1 or None, got"):
        gaussian_segment_posterior(X, 0.1, 0.0, 1.0, 1.0, max_segment_length=cap)


def test_cap_below_minimum_segment_length():
    with pytest.raises(ValueError, match="max_segment_length: expected a cap at which the hazard is > 0.*got 5"):
        gaussian_segment_posterior(X, ClippedNormalHazard(80, 20, 10), 0.0, 1.0, 1.0, max_segment_length=5)


def test_filter_arguments():
    with pytest.raises(ValueError, match="max_segment_length, top_k: expected at least one of them"):
        SegmentLengthFilter(2, 0.1)
    with pytest.raises(ValueError, match="n_envs: expected an integer >= 1, got 0"):
        SegmentLengthFilter(0, 0.1, top_k=4)
    with pytest.raises(ValueError, match="dtype: expected a floating torch dtype"):
        SegmentLengthFilter(1, 0.1, top_k=4, dtype=torch.int64)
    segment_filter = SegmentLengthFilter(2, 0.1, top_k=4)
    with pytest.raises(ValueError, match="log_likelihood: expected a tensor of shape \\(2, 5\\), got \\(2, 4\\)"):
        segment_filter.step(torch.zeros(2, 4))
    with pytest.raises(ValueError, match="episode_start: expected a bool tensor of shape \\(2,\\), got shape \\(3,\\)"):
        segment_filter.step(torch.zeros(2, 5), episode_start=torch.zeros(3, dtype=torch.bool))
