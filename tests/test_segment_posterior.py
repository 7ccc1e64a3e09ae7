"""The segment-length posterior against a brute-force enumeration of every segmentation."""

import itertools
import math

import numpy as np
import pytest
import torch

from sb3_secbad.inference import (
    ClippedNormalHazard,
    ConstantHazard,
    LengthDistributionHazard,
    SegmentLengthFilter,
    gaussian_filter_series,
    gaussian_segment_posterior,
)


def segment_log_marginal(x: np.ndarray, prior_mean, prior_std, noise_std) -> float:
    """log p(x_1..x_n) of one segment: per dimension a joint normal with covariance
    prior_std^2 * 1 1^T + noise_std^2 * I (the segment mean integrated out)."""
    n, dim = x.shape
    total = 0.0
    for d in range(dim):
        cov = prior_std[d] ** 2 * np.ones((n, n)) + noise_std[d] ** 2 * np.eye(n)
        residual = x[:, d] - prior_mean[d]
        _, logdet = np.linalg.slogdet(cov)
        total += -0.5 * (n * math.log(2 * math.pi) + logdet + residual @ np.linalg.solve(cov, residual))
    return total


def brute_force(x, hazard_fn, prior_mean, prior_std, noise_std, cap=None):
    """P[t-1, g-1] = p(G_t = g | x_1:t) and log evidence by enumerating all change-point sets."""
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    n_steps, dim = x.shape
    m0, s0, sn = (np.broadcast_to(np.asarray(v, dtype=np.float64), (dim,)) for v in (prior_mean, prior_std, noise_std))
    width = cap or n_steps
    posterior = np.zeros((n_steps, width))
    log_evidence = np.zeros(n_steps)
    for t in range(1, n_steps + 1):
        weights = {}
        for changes in itertools.product([False, True], repeat=t - 1):
            starts = [0] + [s + 1 for s, c in enumerate(changes) if c]
            log_prior, run, too_long = 0.0, 1, False
            for change in changes:
                h = hazard_fn(run)
                if change:
                    log_prior += math.log(h) if h > 0 else -math.inf
                    run = 1
                else:
                    log_prior += math.log1p(-h) if h < 1 else -math.inf
                    run += 1
                too_long |= cap is not None and run > cap
            if too_long or log_prior == -math.inf:
                continue
            bounds = starts + [t]
            log_lik = sum(segment_log_marginal(x[a:b], m0, s0, sn) for a, b in zip(bounds[:-1], bounds[1:]))
            g = t - starts[-1]
            weights.setdefault(g, []).append(log_prior + log_lik)
        log_mass = {g: np.logaddexp.reduce(v) for g, v in weights.items()}
        log_total = np.logaddexp.reduce(list(log_mass.values()))
        for g, value in log_mass.items():
            posterior[t - 1, g - 1] = math.exp(value - log_total)
        log_evidence[t - 1] = log_total
    return posterior, log_evidence


HAZARDS = {
    "constant": (0.2, lambda k: 0.2),
    "increasing": (lambda k: np.minimum(0.05 + 0.2 * k, 1.0), lambda k: min(0.05 + 0.2 * k, 1.0)),
    # segments are at least 2 long: H(1) = 0, then 0.3/1, 0.3/0.7, 0.2/0.4, 1
    "pmf_with_minimum": (
        LengthDistributionHazard(np.array([0.0, 0.3, 0.3, 0.2, 0.2])),
        lambda k: [0.0, 0.3, 0.3 / 0.7, 0.5, 1.0][k - 1] if k <= 5 else 1.0,
    ),
}


@pytest.mark.parametrize("hazard_name", sorted(HAZARDS))
@pytest.mark.parametrize("cap", [None, 3])
@pytest.mark.parametrize("dim", [1, 2])
def test_matches_brute_force(hazard_name, cap, dim):
    rng = np.random.default_rng(7)
    means = np.repeat(rng.normal(0, 1.5, (3, dim)), [3, 2, 3], axis=0)
    x = means + rng.normal(0, 0.5, means.shape)
    prior_mean, prior_std, noise_std = np.linspace(0.1, 0.3, dim), np.linspace(1.0, 1.5, dim), 0.5
    hazard, hazard_fn = HAZARDS[hazard_name]
    expected, expected_evidence = brute_force(x, hazard_fn, prior_mean, prior_std, noise_std, cap)
    got = gaussian_segment_posterior(x if dim > 1 else x[:, 0], hazard, prior_mean, prior_std, noise_std, cap)
    assert got.shape == (8, cap or 8)
    np.testing.assert_allclose(got, expected, atol=1e-10, rtol=0)
    _, evidence = gaussian_filter_series(
        torch.as_tensor(x).unsqueeze(1), hazard, prior_mean, prior_std, noise_std, max_segment_length=cap
    )
    np.testing.assert_allclose(evidence[:, 0].numpy(), expected_evidence, atol=1e-10, rtol=0)


def test_zero_where_segment_longer_than_time():
    rng = np.random.default_rng(0)
    posterior = gaussian_segment_posterior(rng.normal(size=12), 0.1, 0.0, 1.0, 1.0)
    assert np.all(np.triu(posterior, k=1) == 0)
    assert posterior[0, 0] == 1.0
    np.testing.assert_allclose(posterior.sum(axis=1), 1.0, atol=1e-12)


def test_new_segment_is_scored_under_the_prior_not_one_step_ahead():
    """Adams & MacKay's form would give p(G_t = 1) = H whatever the data; SeCBAD's filter sees the jump."""
    x = np.array([0.0, 0.05, -0.02, 0.01, 3.0, 3.02, 2.97])
    posterior = gaussian_segment_posterior(x, 0.05, 0.0, 2.0, 0.05)
    assert posterior[4, 0] > 0.999
    assert posterior[3, 0] < 0.01
    assert posterior[6].argmax() + 1 == 3


def test_long_series_with_huge_jumps_and_outlier_stays_finite():
    rng = np.random.default_rng(1)
    n_steps, noise = 2000, 1.0
    lengths = rng.integers(20, 200, size=40)
    means = np.repeat(1000.0 * noise * (np.arange(40) % 2), lengths)[:n_steps]
    x = means + rng.normal(0, noise, n_steps)
    x[1234] += 1e4 * noise
    posterior = gaussian_segment_posterior(x, ConstantHazard(1 / 80), 0.0, 1.0, noise)
    assert np.all(np.isfinite(posterior))
    np.testing.assert_allclose(posterior.sum(axis=1), 1.0, atol=1e-9)
    jumps = np.flatnonzero(np.diff(means) != 0) + 1
    assert np.all(posterior[jumps, 0] > 0.999)
    assert posterior[1234, 0] > 0.999


@pytest.mark.parametrize("cap", [None, 40])
def test_batched_torch_equals_per_env(cap):
    rng = np.random.default_rng(2)
    _n_steps, n_envs, dim = 120, 5, 2
    means = np.repeat(rng.normal(0, 2, (6, n_envs, dim)), 20, axis=0)
    x = means + rng.normal(0, 0.3, means.shape)
    hazard = ClippedNormalHazard(20, 5, 4)
    batched, _ = gaussian_filter_series(torch.as_tensor(x), hazard, 0.0, 2.0, 0.3, max_segment_length=cap)
    for env in range(n_envs):
        single = gaussian_segment_posterior(x[:, env], hazard, 0.0, 2.0, 0.3, cap)
        np.testing.assert_allclose(batched[:, env].numpy(), single, atol=1e-12, rtol=0)


@pytest.mark.parametrize("cap", [None, 30])
def test_top_k_at_least_t_equals_exact(cap):
    rng = np.random.default_rng(3)
    x = np.repeat(rng.normal(0, 2, 5), 12) + rng.normal(0, 0.4, 60)
    exact = gaussian_segment_posterior(x, 1 / 20, 0.0, 2.0, 0.4, cap)
    pruned, _ = gaussian_filter_series(
        torch.as_tensor(x).reshape(60, 1, 1), 1 / 20, 0.0, 2.0, 0.4, max_segment_length=cap, top_k=60
    )
    np.testing.assert_allclose(pruned[:, 0].numpy(), exact, atol=1e-12, rtol=0)


def test_small_top_k_keeps_k_candidates_and_finds_the_segments():
    rng = np.random.default_rng(4)
    true_means = np.repeat(np.array([0.0, 4.0, -3.0, 2.0]), [50, 70, 40, 40])
    x = true_means + rng.normal(0, 0.5, 200)
    exact = gaussian_segment_posterior(x, 1 / 60, 0.0, 3.0, 0.5)
    pruned, _ = gaussian_filter_series(torch.as_tensor(x).reshape(200, 1, 1), 1 / 60, 0.0, 3.0, 0.5, top_k=8)
    pruned = pruned[:, 0].numpy()
    assert np.all((pruned > 0).sum(axis=1) <= 8)
    np.testing.assert_allclose(pruned.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(pruned.argmax(axis=1), exact.argmax(axis=1))


def test_float32_agrees_with_float64():
    rng = np.random.default_rng(5)
    x = np.repeat(rng.normal(0, 1, (6, 2)), 50, axis=0) + rng.normal(0, 0.3, (300, 2))
    hazard = ClippedNormalHazard(50, 10, 10)
    exact = gaussian_segment_posterior(x, hazard, 0.0, 1.0, 0.3, max_segment_length=120)
    single, _ = gaussian_filter_series(
        torch.as_tensor(x, dtype=torch.float32).unsqueeze(1), hazard, 0.0, 1.0, 0.3, max_segment_length=120
    )
    assert single.dtype == torch.float32
    np.testing.assert_allclose(single[:, 0].double().numpy(), exact, atol=1e-4, rtol=0)


def test_mid_batch_reset_affects_only_its_env():
    rng = np.random.default_rng(6)
    n_steps, reset_at = 90, 37
    x = np.repeat(rng.normal(0, 2, (3, 3, 1)), 30, axis=0) + rng.normal(0, 0.3, (n_steps, 3, 1))
    starts = np.zeros((n_steps, 3), dtype=bool)
    starts[0] = True
    starts[reset_at, 1] = True
    posteriors, evidence = gaussian_filter_series(
        torch.as_tensor(x), 0.02, 0.0, 2.0, 0.3, max_segment_length=n_steps, episode_start=torch.as_tensor(starts)
    )
    for env in (0, 2):
        np.testing.assert_allclose(
            posteriors[:, env].numpy(), gaussian_segment_posterior(x[:, env], 0.02, 0.0, 2.0, 0.3, n_steps), atol=1e-12
        )
    fresh, fresh_evidence = gaussian_filter_series(
        torch.as_tensor(x[reset_at:, 1:2]), 0.02, 0.0, 2.0, 0.3, max_segment_length=n_steps
    )
    np.testing.assert_allclose(posteriors[reset_at:, 1].numpy(), fresh[:, 0].numpy(), atol=1e-12)
    np.testing.assert_allclose(evidence[reset_at:, 1].numpy(), fresh_evidence[:, 0].numpy(), atol=1e-9)


def test_reset_method_equals_episode_start_flag():
    rng = np.random.default_rng(8)
    log_lik = torch.as_tensor(rng.normal(size=(30, 2, 11)))
    flagged = SegmentLengthFilter(2, 0.1, max_segment_length=10, dtype=torch.float64)
    called = SegmentLengthFilter(2, 0.1, max_segment_length=10, dtype=torch.float64)
    for t in range(30):
        start = torch.tensor([t == 13, False])
        flagged.step(log_lik[t], episode_start=start)
        if t == 13:
            called.reset(start)
            assert called.map_length()[0] == 1
        called.step(log_lik[t])
        torch.testing.assert_close(flagged.log_posterior, called.log_posterior)
        torch.testing.assert_close(flagged.lengths, called.lengths)


def test_summaries_match_dense_posterior():
    rng = np.random.default_rng(9)
    segment_filter = SegmentLengthFilter(3, 0.1, top_k=6, dtype=torch.float64)
    for _ in range(25):
        segment_filter.step(torch.as_tensor(rng.normal(size=(3, 7))))
    dense = segment_filter.as_numpy(40)
    np.testing.assert_allclose(dense.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(segment_filter.map_length().numpy(), dense.argmax(axis=1) + 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        entropy = -np.nansum(np.where(dense > 0, dense * np.log(dense), 0.0), axis=1)
    np.testing.assert_allclose(segment_filter.entropy().numpy(), entropy, atol=1e-12)
    generator = torch.Generator().manual_seed(0)
    draws = torch.stack([segment_filter.sample_length(generator) for _ in range(4000)]).numpy()
    for env in range(3):
        frequencies = np.bincount(draws[:, env], minlength=41)[1:] / 4000
        np.testing.assert_allclose(frequencies, dense[env], atol=0.03)


@pytest.mark.parametrize("hazard", [0.5, {"name": "clipped_normal", "mean": 6.0, "std": 2.0, "min_length": 2}, 1.0])
def test_step_given_equals_the_general_step_with_a_one_hot_likelihood(hazard):
    """The known-segmentation step (oracle and episode sources) against the general step fed the
    likelihood those sources gave it before: 0 for the candidate the segmentation picks, -inf for
    the other; with pending restarts, episode starts and (hazard 1: every slot must end) the
    case where no candidate explains the observation."""
    rng = np.random.default_rng(3)
    general, given = (SegmentLengthFilter(5, hazard, max_segment_length=None, top_k=1) for _ in range(2))
    new_column = torch.arange(2) == 0
    for t in range(120):
        change = torch.as_tensor(rng.random(5) < 0.15)
        episode_start = torch.as_tensor(rng.random(5) < 0.05)
        if t % 37 == 5:
            mask = torch.as_tensor(rng.random(5) < 0.5)
            for segment_filter in (general, given):
                segment_filter.reset(mask, pending=bool(t % 2))
        # a restart pending from reset() is a change too (the segmentation a source gives has it)
        known = change | episode_start | general._pending_start
        likelihood = torch.where(known.unsqueeze(1) == new_column, 0.0, -torch.inf)
        kept = general.step(likelihood, episode_start)
        assert torch.equal(given.step_given(change, episode_start), kept)
        assert torch.equal(given.log_posterior, general.log_posterior)
        assert torch.equal(given.lengths, general.lengths)
        assert torch.equal(given.log_evidence, general.log_evidence)
        assert given.longest_possible == general.longest_possible
    assert int(given.lengths.max()) > 6 if hazard != 1.0 else int(given.lengths.max()) == 1
    with pytest.raises(ValueError, match="step_given: expected a one-slot filter \\(top_k=1\\), this one has 4 slots"):
        SegmentLengthFilter(2, 0.5, max_segment_length=4).step_given(torch.zeros(2, dtype=torch.bool))
